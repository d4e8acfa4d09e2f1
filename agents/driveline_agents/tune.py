"""How the classical controllers' gains were chosen: a grid search on the nominal task (no
randomisation, no noise), maximising the mean episode reward over seeded episodes, among the gains
that also beat ``PassThrough`` on the robust variant of the task (randomised plant, sensor noise,
delay and lag): a high-gain derivative tuned on the nominal plant alone goes unstable there.

``python -m driveline_agents.tune [--task TipIn-v0] [--envs 32]`` prints the best gains of each
controller; the constants in ``driveline_agents.controllers`` are its output for each family (for
SpeedTracking on ``SpeedTracking-v1``, the latest driver).
"""

from __future__ import annotations

import argparse
import itertools
import warnings
from typing import Any

from driveline_agents import cli
from driveline_agents.controllers import LQG, PID, PassThrough, SurgeDamping
from driveline_agents.evaluate import evaluate

#: The grids searched, per controller.
GRIDS: dict[str, dict[str, list[tuple[float, ...]]]] = {
    "PID": {
        # Every term non-zero (a PID, not a pure D): the I term removes slow drift.
        "TipIn": [
            (kp, ki, kd, tau) for kp, ki, kd, tau in itertools.product([1, 5, 10], [1, 5], [5, 8, 12, 20], [0.02, 0.05])
        ],
        # The driver's demand already closes a slow speed loop through its pedal; the correction
        # acts on the engine directly, so its P gain may be negative as well as positive.
        "SpeedTracking": [
            (kp, ki, kd, 0.05) for kp, ki, kd in itertools.product([-20, -5, 5, 20], [0.3, 1, 5], [-5, -2, 2, 5])
        ],
    },
    "SurgeDamping": {
        f: [(k, wh) for k in (1.0, 2.0, 3.0, 4.0) for wh in (0.1, 0.2, 0.5)] for f in ("TipIn", "SpeedTracking")
    },
    "LQG": {f: [(w, 30.0) for w in (1e3, 2e3, 3e3, 5e3, 1e4)] for f in ("TipIn", "SpeedTracking")},
}

_CLASSES: dict[str, Any] = {"PID": PID, "SurgeDamping": SurgeDamping, "LQG": LQG}


def search(name: str, task: str, envs: int = 32, seed: int = 0) -> list[tuple[float, tuple[float, ...]]]:
    """(mean nominal reward, gains) for the grid points of controller ``name`` on ``task`` that beat
    ``PassThrough`` on the robust variant, best first."""
    family = "TipIn" if task.startswith("TipIn") else "SpeedTracking"
    robust = task.replace(f"{family}-", f"{family}Robust-")
    floor = evaluate(PassThrough.for_env, robust, envs, seed).reward
    cls = _CLASSES[name]
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for gains in GRIDS[name][family]:
            make = lambda v, g=gains: cls.for_env(v, gains=g)  # noqa: E731
            if evaluate(make, robust, envs, seed).reward <= floor:
                continue
            out.append((evaluate(make, task, envs, seed).reward, gains))
    return sorted(out, key=lambda r: -r[0])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m driveline_agents.tune", description=__doc__)
    ap.add_argument("--task", default="TipIn-v0")
    ap.add_argument("--envs", type=cli.count(1), default=32)
    args = ap.parse_args(argv)
    for name in _CLASSES:
        ranked = search(name, args.task, args.envs)
        if not ranked:
            print(f"{name}: no gains of the grid beat PassThrough on the robust variant")
            continue
        print(f"{name}: best {ranked[0][1]} (reward {ranked[0][0]:.2f}) of {len(ranked)} admissible")
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "python -m driveline_agents.tune"))
