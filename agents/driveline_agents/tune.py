"""How the classical controllers' gains were chosen: a grid search on the nominal task (no
randomisation, no noise), maximising the mean episode reward over seeded episodes.

``python -m driveline_agents.tune [--task TipIn-v0] [--envs 32]`` prints the best gains of each
controller; the constants in ``driveline_agents.controllers`` are its output for each family.
"""

from __future__ import annotations

import argparse
import itertools
import warnings
from typing import Any

from driveline_agents.controllers import LQG, PID, SurgeDamping
from driveline_agents.evaluate import evaluate

#: The grids searched, per controller.
GRIDS: dict[str, dict[str, list[tuple[float, ...]]]] = {
    "PID": {
        # Every term kept positive (a PID, not a pure D): the I term removes slow drift.
        "TipIn": [(kp, ki, kd, 0.02) for kp, ki, kd in itertools.product([5, 10, 20], [5, 10, 20], [8, 12, 20, 30])],
        "SpeedTracking": [(kp, ki, kd, 0.02) for kp, ki, kd in itertools.product([1, 3, 10], [1, 5, 20], [10, 20, 40])],
    },
    "SurgeDamping": {
        f: [(k, wh) for k in (1.0, 2.0, 3.0, 4.0) for wh in (0.1, 0.2, 0.5)] for f in ("TipIn", "SpeedTracking")
    },
    "LQG": {f: [(w, 30.0) for w in (1e3, 2e3, 3e3, 5e3, 1e4)] for f in ("TipIn", "SpeedTracking")},
}

_CLASSES: dict[str, Any] = {"PID": PID, "SurgeDamping": SurgeDamping, "LQG": LQG}


def search(name: str, task: str, envs: int = 32, seed: int = 0) -> list[tuple[float, tuple[float, ...]]]:
    """(mean reward, gains) for every grid point of controller ``name`` on ``task``, best first."""
    family = "TipIn" if task.startswith("TipIn") else "SpeedTracking"
    cls = _CLASSES[name]
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Tustin of a PID without an integral term: a harmless leading zero
        for gains in GRIDS[name][family]:
            s = evaluate(lambda v, g=gains: cls.for_env(v, gains=g), task, envs, seed)
            out.append((s.reward, gains))
    return sorted(out, key=lambda r: -r[0])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m driveline_agents.tune", description=__doc__)
    ap.add_argument("--task", default="TipIn-v0")
    ap.add_argument("--envs", type=int, default=32)
    args = ap.parse_args(argv)
    for name in _CLASSES:
        ranked = search(name, args.task, args.envs)
        print(f"{name}: best {ranked[0][1]} (reward {ranked[0][0]:.2f}); next {ranked[1][1]} ({ranked[1][0]:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
