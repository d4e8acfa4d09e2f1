"""driveline_agents.controllers: every controller on every task, with and without the compensator,
in-process and over gRPC; the anti-jerk controllers beat PassThrough on the default TipIn task."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from driveline_agents.controllers import CONTROLLERS, DiscreteSISO, LoopController, PassThrough
from driveline_agents.evaluate import evaluate, rollout
from driveline_agents.qft import Design
from driveline_env import DrivelineVectorEnv

ROOT = Path(__file__).resolve().parents[1]
DESIGNS = {n: Design.load(ROOT / "agents" / "designs" / f"{n}.json") for n in ("qft_tipin", "qft_tipin_comp")}


def factories() -> dict:
    out = {name: cls.for_env for name, cls in CONTROLLERS.items()}
    for d in DESIGNS.values():
        out[d.name] = lambda v, d=d: LoopController.from_design(v, d)
    return out


def test_tustin_matches_the_continuous_response() -> None:
    # A first-order lag at 10 rad/s driven by a unit step: the discrete response at t = 0.5 s.
    f = DiscreteSISO.tustin([10.0], [1.0, 10.0], 0.01, 1)
    y = [f.step(np.ones(1))[0] for _ in range(51)]
    assert y[50] == pytest.approx(1 - np.exp(-5.0), abs=2e-3)
    with pytest.raises(ValueError, match="improper"):
        DiscreteSISO.tustin([1.0, 0.0], [1.0], 0.01, 1)


@pytest.mark.parametrize("task", ["TipIn-v0", "TipInRobust-v0", "SpeedTracking-v1", "SpeedTrackingRobust-v1"])
@pytest.mark.parametrize("compensator", [False, True])
def test_every_controller_runs_whole_episodes(task: str, compensator: bool) -> None:
    for name, make in factories().items():
        venv = DrivelineVectorEnv(task, 16, compensator=compensator, episode_seconds=1.0)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no numerical warnings from any controller
            rew, jerk, track, finite = rollout(make(venv), venv, seed=1)
        assert finite and np.all(np.isfinite(rew)) and np.all(np.isfinite(jerk)), (name, task, compensator)
        venv.close()


def test_controllers_run_over_grpc_with_the_same_results(server: str) -> None:
    for name, make in factories().items():
        scores = [
            evaluate(make, "TipIn-v0", 8, seed=2, episode_seconds=0.5, compensator=True, backend=b)
            for b in (None, f"grpc://{server}")
        ]
        assert scores[0] == scores[1], name


def test_anti_jerk_controllers_beat_pass_through_on_tip_in() -> None:
    base = evaluate(PassThrough.for_env, "TipIn-v0", 64)
    for name, make in factories().items():
        if name == "PassThrough" or name == "QFT+comp":
            continue
        s = evaluate(make, "TipIn-v0", 64)
        assert s.reward > base.reward and s.rms_jerk < base.rms_jerk and s.tracking_rmse < base.tracking_rmse, (name, s)
    # The compensated design, on the compensated plant.
    base = evaluate(PassThrough.for_env, "TipIn-v0", 64, compensator=True)
    s = evaluate(lambda v: LoopController.from_design(v, DESIGNS["qft_tipin_comp"]), "TipIn-v0", 64, compensator=True)
    assert s.reward > base.reward and s.rms_jerk < base.rms_jerk and s.tracking_rmse < base.tracking_rmse, s


def test_bad_observations_are_errors() -> None:
    venv = DrivelineVectorEnv("TipIn-v0", 4)
    ctrl = PassThrough.for_env(venv)
    with pytest.raises(ValueError, match="shape"):
        ctrl.act(np.zeros((3, 7)))
    venv.close()


def test_compensator_under_actuator_lag_keeps_feedback_stable() -> None:
    # Robust task: 50 ms lag, so the compensator's ωb is capped at 20 rad/s; without the cap the LQG
    # and surge damper on top of it go unstable (rewards below -1000).
    base = evaluate(PassThrough.for_env, "TipInRobust-v0", 32, compensator=True)
    for name in ("LQG", "SurgeDamping"):
        s = evaluate(CONTROLLERS[name].for_env, "TipInRobust-v0", 32, compensator=True)
        assert s.finite and s.reward > base.reward, (name, s, base)
