"""The residual action parameterisation: an agent's action in [−1, 1] read as a correction of up
to ``scale`` N·m on the driver's demand, so that action 0 is the pass-through baseline (which the
off-policy learners' random exploration otherwise never finds, and from which PPO starts).

``residual_torque`` maps a batch; ``ResidualAction`` wraps one Gymnasium ``DrivelineEnv`` (what
the RL Zoo's ``env_wrapper`` key builds); ``residual_env`` wraps an SB3 ``DrivelineVecEnv``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


def residual_torque(obs: np.ndarray, actions: np.ndarray, spec: dict[str, Any], scale: float) -> np.ndarray:
    """The environment actions (shape ``(n, 1)``) for agent actions ``actions`` on observations
    ``obs`` (shape ``(n, obs_dim)``) of a task with spec ``spec``."""
    names = list(spec["observation"]["names"])
    lo, hi = (float(v) for v in spec["action"]["torque_limits"])
    demand = np.asarray(obs, dtype=float)[:, names.index("demand")]
    te = demand + scale * np.clip(np.asarray(actions, dtype=float).reshape(len(demand)), -1.0, 1.0)
    return np.clip(2.0 * (te - lo) / (hi - lo) - 1.0, -1.0, 1.0).astype(np.float32).reshape(-1, 1)


class ResidualAction(gym.Wrapper):
    """A ``driveline_env`` Gymnasium env whose action corrects the driver's demand by up to
    ``scale`` N·m (``gym.make("driveline_env/TipIn-v0")`` wrapped: what the hyper-parameter files'
    ``env_wrapper`` entry means)."""

    def __init__(self, env: gym.Env, scale: float = 100.0) -> None:
        super().__init__(env)
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be a positive number of N·m, got {scale!r}")
        self.scale = float(scale)
        self._spec = env.unwrapped.spec_dict
        self._obs: np.ndarray | None = None

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset before step")
        a = residual_torque(self._obs[None, :], np.asarray(action).reshape(1, -1), self._spec, self.scale)[0]
        obs, r, term, trunc, info = self.env.step(a)
        self._obs = obs
        return obs, r, term, trunc, info


def residual_env(venv: Any, scale: float) -> Any:
    """``venv`` (a ``DrivelineVecEnv``) with residual actions."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class ResidualVecAction(VecEnvWrapper):
        def reset(self) -> np.ndarray:
            self._obs = self.venv.reset()
            return self._obs

        def step_async(self, actions: np.ndarray) -> None:
            self.venv.step_async(residual_torque(self._obs, actions, self.venv.spec_dict, scale))

        def step_wait(self) -> Any:
            obs, rew, done, infos = self.venv.step_wait()
            self._obs = obs
            return obs, rew, done, infos

    return ResidualVecAction(venv)
