"""Run a controller for whole episodes on a ``DrivelineVectorEnv`` and score it.

Scores per instance (one episode each, the batch seeded ``seed, seed + 1, ...``): the episode
reward, the RMS jerk and the tracking RMSE (from the environment's per-period ``jerk_rms_sq`` and
``track_error_sq``), averaged over the instances.
"""

from __future__ import annotations

import argparse
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from driveline_agents import cli
from driveline_env import DrivelineVectorEnv


@dataclass(frozen=True)
class Score:
    reward: float
    rms_jerk: float
    tracking_rmse: float
    episodes: int
    finite: bool

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in ("reward", "rms_jerk", "tracking_rmse", "episodes", "finite")}


def rollout(ctrl: Any, venv: DrivelineVectorEnv, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """One episode per instance: (reward sums, mean jerk_rms_sq, mean track_error_sq, all finite)."""
    n = venv.num_envs
    obs, _ = venv.reset(seed=seed)
    ctrl.reset(obs)
    rew, jerk, track, steps = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    done = np.zeros(n, dtype=bool)
    finite = bool(np.all(np.isfinite(obs)))
    while not done.all():
        obs, r, term, trunc, info = venv.step(ctrl.act(obs))
        finite &= bool(np.all(np.isfinite(obs)))
        live = ~done
        rew[live] += r[live]
        jerk[live] += info["jerk_rms_sq"][live]
        track[live] += info["track_error_sq"][live]
        steps[live] += 1
        done |= term | trunc
    return rew, jerk / steps, track / steps, finite


def evaluate(
    make: Callable[[DrivelineVectorEnv], Any],
    task: str,
    num_envs: int = 64,
    seed: int = 0,
    **env_kwargs: Any,
) -> Score:
    """Scores ``make(venv)`` (a controller for the env) on ``num_envs`` episodes of ``task``."""
    venv = DrivelineVectorEnv(task, num_envs, **env_kwargs)
    try:
        ctrl = make(venv)
        rew, jerk, track, finite = rollout(ctrl, venv, seed)
    finally:
        venv.close()
    return Score(float(rew.mean()), float(np.sqrt(jerk).mean()), float(np.sqrt(track).mean()), num_envs, finite)


def controller_factories(designs: str = "agents/designs") -> dict[str, Callable[[DrivelineVectorEnv], Any]]:
    """Every controller of ``driveline_agents.controllers``, the MPCs of ``driveline_agents.mpc``
    (imported here: ``mpc`` builds on ``controllers``) and the QFT designs in ``designs``."""
    from pathlib import Path

    from driveline_agents.controllers import CONTROLLERS, LoopController
    from driveline_agents.mpc import MPC_CONTROLLERS
    from driveline_agents.qft import Design

    out: dict[str, Callable[[DrivelineVectorEnv], Any]] = {n: c.for_env for n, c in CONTROLLERS.items()}
    out.update({n: c.for_env for n, c in MPC_CONTROLLERS.items()})
    for path in sorted(Path(designs).glob("*.json")):
        d = Design.load(path)
        out[d.name] = lambda v, d=d: LoopController.from_design(v, d)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m driveline_agents.evaluate", description="Score every controller.")
    ap.add_argument("--task", default="TipIn-v0")
    ap.add_argument("--envs", type=cli.count(1), default=64, help="episodes (one per instance, seeds 0..envs-1)")
    ap.add_argument("--designs", default="agents/designs")
    ap.add_argument("--backend", default=None, help="grpc://HOST:PORT to run on a server")
    args = ap.parse_args(argv)
    print(f"{args.task}, {args.envs} episodes, seeds 0..{args.envs - 1}\n")
    print("| controller | compensator | episode reward | RMS jerk [m/s³] | tracking RMSE |")
    print("|---|---|---|---|---|")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for comp in (False, True):
            for name, make in controller_factories(args.designs).items():
                s = evaluate(make, args.task, args.envs, compensator=comp, backend=args.backend)
                row = f"{s.reward:.2f} | {s.rms_jerk:.3f} | {s.tracking_rmse:.4f}"
                print(f"| {name} | {'on' if comp else 'off'} | {row} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "python -m driveline_agents.evaluate"))
