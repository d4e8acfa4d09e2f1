"""Gymnasium and stable-baselines3 environments for anti-jerk control of an automotive driveline.

The physics runs in Rust (``driveline_env._core``); this package adds the Gymnasium ``Env`` and
``VectorEnv`` classes, the stable-baselines3 ``VecEnv`` (``driveline_env.sb3``) and the open-loop
``simulate`` function. Importing it registers the tasks::

    import gymnasium as gym
    import driveline_env

    env = gym.make("driveline_env/TipIn-v0")
    venv = gym.make_vec("driveline_env/TipIn-v0", num_envs=1024, vectorization_mode="vector_entry_point")
"""

from __future__ import annotations

import gymnasium

from driveline_env._core import STATE_NAMES, BatchEnv, info_names, tasks
from driveline_env.envs import DrivelineEnv, DrivelineVectorEnv
from driveline_env.options import linear_model, params, task_name, task_spec, task_spec_dict
from driveline_env.sim import simulate

__all__ = [
    "STATE_NAMES",
    "BatchEnv",
    "DrivelineEnv",
    "DrivelineVectorEnv",
    "TASK_IDS",
    "info_names",
    "linear_model",
    "params",
    "simulate",
    "task_name",
    "task_spec",
    "task_spec_dict",
    "tasks",
]

#: Gymnasium ids of the registered tasks.
TASK_IDS = tuple(f"driveline_env/{name}" for name in tasks())

for _name, _id in zip(tasks(), TASK_IDS, strict=True):
    if _id not in gymnasium.registry:
        gymnasium.register(
            id=_id,
            entry_point="driveline_env.envs:DrivelineEnv",
            vector_entry_point="driveline_env.envs:DrivelineVectorEnv",
            kwargs={"task": _name},
        )
