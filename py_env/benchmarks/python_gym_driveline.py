"""Baseline for the benchmarks only: TipIn written the way most control gyms are, one Python
``gymnasium.Env`` per instance around the NumPy plant of ``numpy_driveline.py`` (RK4 at 0.2 ms),
with the task's pedal, rigid reference and reward. Run N of them in ``SyncVectorEnv`` to compare
with ``DrivelineVectorEnv``; the package itself never uses it.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from numpy_driveline import NumpyDriveline, P, accel

LIMITS = (-100.0, 400.0)
#: Rigid driveline: inertia and damping reflected to the wheel (as in the Rust core).
INERTIA = P["Jeq"] + P["Jco"] + (P["Je"] + P["Jt"]) * P["tr"] ** 2
DAMPING = (P["be"] + P["bt"]) * P["tr"] ** 2 + P["bco"] + P["beq"]
DRAG = 0.5 * P["Cd"] * P["rho"] * P["A"] * P["rw"] ** 3


def pedal(t: float, t0: float, t1: float, onset: float, zeta: float, wn: float) -> float:
    if t < onset:
        return t0
    wt = wn * (t - onset)
    if zeta < 1.0:
        r = math.sqrt(1.0 - zeta * zeta)
        y = 1.0 - math.exp(-zeta * wt) * (math.cos(r * wt) + zeta / r * math.sin(r * wt))
    else:
        y = 1.0 - math.exp(-wt) * (1.0 + wt)
    return t0 + (t1 - t0) * y


class PyTipInEnv(gym.Env):
    """One TipIn instance in pure Python + NumPy: observation (engine speed, wheel speed, accel,
    demand, reference), action in [−1, 1] onto the torque limits, reward −(tracking² + jerk²)."""

    def __init__(self, episode_seconds: float = 5.0) -> None:
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (5,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.steps = int(round(episode_seconds / 0.01))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        r = self.np_random
        self.scn = (r.uniform(0, 150), r.uniform(-80, 400), r.uniform(0.2, 1.0), r.uniform(0.5912, 1.2), 3.0)
        self.plant = NumpyDriveline(1)
        self.t, self.k, self.w_rigid, self.prev_accel = 0.0, 0, 0.0, 0.0
        return self._obs(0.0), {}

    def _obs(self, a: float) -> np.ndarray:
        x = self.plant.x[:, 0]
        d = pedal(self.t, *self.scn)
        ref = P["rw"] * (P["tr"] * d - DAMPING * self.w_rigid - DRAG * self.w_rigid * abs(self.w_rigid)) / INERTIA
        self.ref = ref
        return np.array([x[3], x[6], a, d, ref], dtype=np.float32)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        lo, hi = LIMITS
        te = lo + (float(np.clip(action[0], -1, 1)) + 1.0) * 0.5 * (hi - lo)
        self.plant.step(np.array([te]))
        d = pedal(self.t + 0.005, *self.scn)
        acc_w = (P["tr"] * d - DAMPING * self.w_rigid - DRAG * self.w_rigid * abs(self.w_rigid)) / INERTIA
        self.w_rigid += 0.01 * acc_w
        self.t += 0.01
        self.k += 1
        a = float(accel(self.plant.x)[0])
        jerk = (a - self.prev_accel) / 0.01
        self.prev_accel = a
        obs = self._obs(a)
        reward = -((a - self.ref) ** 2) - 0.01 * jerk**2
        return obs, reward, False, self.k >= self.steps, {}
