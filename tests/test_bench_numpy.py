"""The NumPy baselines of the performance figures (``py_env/benchmarks``) are faithful peers of the
engine: the env-step peer (``numpy_tipin.py``) gives the engine's per-step rewards, info terms and
observations on TipIn-v0, so that `make bench-perf`'s ratio against it compares the same work.
Correctness only: nothing here times anything.

Exact agreement is impossible: the peer integrates the plant by classic RK4 at 0.2 ms (its
largest stable step), the engine propagates each spring mode exactly and locates the mode
switches. Away from switches the two agree to rounding; where random actions cross the lash, the
jerk at the 1 kHz samples after a contact differs by up to about 15 % (the contact stiffness
M2bl = 10 000 N·m/rad turns a twist difference of 1e-6 rad into about 0.3 m/s³), a period's
squared RMS jerk by up to about 20 %, and the reward by up to about 6 % (6e-5 over the
episodes; half the steps within 1e-7). With a 16 times smaller RK4 step the same rollout agrees
to 1e-6 in the reward: the difference is the integrator's, not the task's.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import driveline_env

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "py_env" / "benchmarks"))
from numpy_driveline import NumpyDriveline, accel  # noqa: E402
from numpy_tipin import NumpyTipIn  # noqa: E402

SCENARIO = {"t0": 20.0, "t1": 250.0, "onset": 0.1, "zeta": 0.7, "omega_n": 10.0}
N = 8
INFO = ("track_error_sq", "jerk_rms_sq", "torque_rate_sq", "jerk_peak")


def rollout(h: float, steps: int) -> dict[str, np.ndarray]:
    """The engine and the peer side by side on the fixed scenario, 0.5 s episodes (so the
    rollout crosses next-step autoresets), instance 0 holding its command, the others random."""
    engine = driveline_env.DrivelineVectorEnv("TipIn-v0", N, scenario=SCENARIO, episode_seconds=0.5)
    peer = NumpyTipIn(N, scenario=SCENARIO, h=h, episode_seconds=0.5)
    acts = np.random.default_rng(1).uniform(-1, 1, (steps, N, 1)).astype(np.float32)
    acts[:, 0] = 0.2
    out: dict[str, list] = {k: [] for k in ("obs_e", "obs_n", "rew_e", "rew_n", "trunc_e", "trunc_n")}
    out.update({f"{k}_{s}": [] for k in INFO for s in "en"})
    obs_e, _ = engine.reset(seed=0)
    out["obs_e"].append(obs_e)
    out["obs_n"].append(peer.reset())
    for a in acts:
        obs_e, rew_e, term_e, trunc_e, info_e = engine.step(a)
        obs_n, rew_n, term_n, trunc_n, info_n = peer.step(a)
        assert not term_e.any() and not term_n.any()
        for key, e, n in (("obs", obs_e, obs_n), ("rew", rew_e, rew_n), ("trunc", trunc_e, trunc_n)):
            out[f"{key}_e"].append(e)
            out[f"{key}_n"].append(n)
        for k in INFO:
            # The engine's info is zero on an autoreset step, the peer's the step it discarded.
            out[f"{k}_e"].append(np.where(rew_e == 0.0, 0.0, info_e[k]))
            out[f"{k}_n"].append(np.where(rew_n == 0.0, 0.0, info_n[k]))
    engine.close()
    return {k: np.array(v) for k, v in out.items()}


def rel(a: np.ndarray, b: np.ndarray, floor: float) -> np.ndarray:
    return np.abs(a - b) / np.maximum(np.abs(a), floor)


@pytest.fixture(scope="module")
def bench_step() -> dict[str, np.ndarray]:
    return rollout(2e-4, 120)


def test_the_rollout_covers_the_task(bench_step) -> None:
    # What the comparisons below must exercise: the pedal moving, lash crossings, autoresets.
    r = bench_step
    obs = r["obs_e"]
    assert np.ptp(obs[:, :, 4]) > 100, "the demand never moved"
    assert (r["trunc_e"].sum(axis=0) == 2).all() and (r["rew_e"][[50, 101]] == 0).all()
    assert r["jerk_peak_e"][:, 1:].max() > 20, "the random actions crossed no lash"


def test_the_env_step_peer_agrees_with_the_engine(bench_step) -> None:
    r = bench_step
    assert (r["trunc_e"] == r["trunc_n"]).all()
    assert (r["rew_e"] == 0).sum() == (r["rew_n"] == 0).sum() == 2 * N
    oe, on = r["obs_e"], r["obs_n"]
    # The task's own channels (demand, rigid reference, last command) agree to float32 rounding.
    np.testing.assert_allclose(on[:, :, 4:], oe[:, :, 4:], rtol=1e-6, atol=1e-6)
    # The plant's channels: speeds to 1e-6, acceleration to 1e-4 (of max(|value|, 1)), jerk to
    # 0.25 (see the module's doc).
    for ch, tol in ((0, 1e-6), (1, 1e-6), (2, 1e-4), (3, 0.25)):
        worst = rel(oe[:, :, ch], on[:, :, ch], 1.0).max()
        assert worst < tol, (ch, worst)
    # The instance holding its command crosses no lash after its first steps: there the reward
    # and jerk agree to rounding.
    assert rel(r["rew_e"][:, 0], r["rew_n"][:, 0], 1e-3).max() < 1e-5
    assert rel(oe[:, 0, 3], on[:, 0, 3], 1.0).max() < 1e-4
    # Rewards and their terms: within 10 % each step, within 1e-5 for half of them and the
    # episode sums within 1e-3.
    rr = rel(r["rew_e"], r["rew_n"], 1e-2)
    assert rr.max() < 0.1 and np.median(rr) < 1e-5, (rr.max(), np.median(rr))
    np.testing.assert_allclose(r["rew_n"].sum(axis=0), r["rew_e"].sum(axis=0), rtol=1e-3)
    for k in ("track_error_sq", "torque_rate_sq"):
        np.testing.assert_allclose(r[f"{k}_n"], r[f"{k}_e"], rtol=1e-3, atol=1e-6, err_msg=k)
    for k, tol in (("jerk_rms_sq", 0.4), ("jerk_peak", 0.25)):
        assert rel(r[f"{k}_e"], r[f"{k}_n"], 1.0).max() < tol, k
    # Same orders of magnitude: the engine's rewards are about -1 to -10 a step here.
    assert 0.1 < np.median(-r["rew_e"][r["rew_e"] != 0]) < 100


def test_a_finer_rk4_step_converges_on_the_engine() -> None:
    # 12.5 µs: the difference above is the integrator's.
    r = rollout(2e-4 / 16, 40)
    assert rel(r["rew_e"], r["rew_n"], 1e-2).max() < 1e-5
    assert rel(r["obs_e"][:, :, 3], r["obs_n"][:, :, 3], 1.0).max() < 1e-4


def test_the_plant_only_baseline_agrees_with_the_simulation() -> None:
    # The plant-only figure's baseline (numpy_driveline.py), as bench_env.py checks it.
    sim = driveline_env.simulate(100.0, duration=1.0, rate=100.0)
    base = NumpyDriveline(1)
    got = [accel(base.x)[0]] + [accel(base.step(np.array([100.0])))[0] for _ in range(100)]
    ref = np.asarray(sim["accel"])
    assert np.max(np.abs(np.array(got) - ref)) < 1e-5 * np.max(np.abs(ref))


def test_random_scenarios_are_drawn_from_the_tasks_ranges() -> None:
    peer = NumpyTipIn(2000, seed=3)
    obs = peer.reset()
    assert ((peer.t0 >= 0) & (peer.t0 < 150) & (peer.t1 >= -80) & (peer.t1 < 400)).all()
    assert ((peer.onset >= 0.2) & (peer.onset < 1.0) & (peer.wn >= 2.6667) & (peer.wn < 20)).all()
    assert 0.28 < (peer.wn > 3.3832).mean() < 0.38
    assert obs.shape == (2000, 7) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:, 6], peer.t0, rtol=1e-6)
    out = peer.step(np.zeros(2000))
    assert np.isfinite(out[1]).all() and (out[1] < 0).all()
