"""A native stable-baselines3 ``VecEnv`` over the Rust batch engine (extra ``[sb3]``).

Follows ``stable_baselines3.common.vec_env.base_vec_env.VecEnv``: ``reset()`` returns the
observations only; episodes are reset in the step that ends them (same-step autoreset) with the
last observation in ``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]``
set for time-limit ends; seeds given by ``seed()`` and options by ``set_options()`` apply at the
next ``reset()``.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from driveline_env import _core
from driveline_env.envs import _seeds, _snapshot_bytes, as_actions, spaces_from_spec
from driveline_env.options import close_batch, info_columns, info_selection, open_batch, task_name


class DrivelineVecEnv(VecEnv):
    """``n_envs`` instances of a driveline task as one SB3 ``VecEnv``, e.g.
    ``PPO("MlpPolicy", DrivelineVecEnv("driveline_env/TipIn-v0", n_envs=64))``.

    :param env_id: task id, with or without the ``driveline_env/`` prefix.
    :param n_envs: number of instances.
    :param seed: base seed (instance *i* gets ``seed + i``); ``None`` draws one.
    :param threads: threads that step the batch, the calling one included (default: all cores).
    :param info_fields: which per-step info fields go into each instance's info dict (default:
        all of ``info_names``). SB3's learners read none of them; ``info_fields=()`` saves the
        dicts' cost (about 1 µs per instance and step, the largest part of the wrapper's), and on
        a ``grpc://`` backend the server sends only these columns (a TipIn step's response shrinks
        by over half with none).
    :param options: the task's options (see ``driveline_env.envs``); ``autoreset_mode`` is fixed
        to same-step, as SB3 expects.
    """

    def __init__(
        self,
        env_id: str = "driveline_env/TipIn-v0",
        n_envs: int = 1,
        *,
        seed: int | None = None,
        threads: int | None = None,
        backend: str | None = None,
        info_fields: Iterable[str] | None = None,
        **options: Any,
    ) -> None:
        if "autoreset_mode" in options:
            raise ValueError("DrivelineVecEnv always uses same-step autoreset; do not pass autoreset_mode")
        info_fields = info_selection(info_fields)
        # A remote batch's responses carry only these columns (`None`: all).
        self._batch = open_batch(
            env_id,
            n_envs,
            {**options, "autoreset_mode": "same_step"},
            seed=seed,
            threads=threads,
            backend=backend,
            info_fields=info_fields,
        )
        self.spec_dict: dict[str, Any] = json.loads(self._batch.spec)
        self.task = task_name(env_id)
        observation_space, action_space = spaces_from_spec(self.spec_dict)
        self._attrs: dict[str, Any] = {"render_mode": None, "task": self.task, "spec": None}
        super().__init__(self._batch.num_envs, observation_space, action_space)
        self.info_names: list[str] = self.spec_dict["info_fields"]
        fields = self.info_names if info_fields is None else info_fields
        # The columns of the batch's info (all of them in-process, the selection remotely).
        self._info_cols = info_columns(self._batch, fields)
        self._info_fields = fields
        self._actions: np.ndarray | None = None

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """SB3's ``seed``: instance *i* gets ``seed + i`` at the next ``reset``. A seed the batch
        cannot take is an error here, not at that reset, and the seeds set before stay."""
        if seed is not None:
            _seeds(seed, self.num_envs)
        return super().seed(seed)

    def reset(self) -> VecEnvObs:
        for opts in self._options:
            if opts:
                raise ValueError(f"unknown reset option(s) {sorted(opts)}: DrivelineVecEnv takes none")
        seeds = None
        if any(s is not None for s in self._seeds):
            if any(s is None for s in self._seeds):
                raise ValueError("seed either every env or none")
            seeds = _seeds(list(self._seeds), self.num_envs)
        obs = self._batch.reset(seeds, None)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = as_actions(actions, self.num_envs)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        obs, reward, terminated, truncated, info, finals = self._batch.step(self._actions)
        self._actions = None
        dones = terminated | truncated
        if self._info_fields:
            cols = info if self._info_cols is None else info[:, self._info_cols]
            infos: list[dict[str, Any]] = _core.info_dicts(np.ascontiguousarray(cols), self._info_fields)
        else:
            infos = [{} for _ in range(self.num_envs)]
        if finals is not None and dones.any():
            final_obs, _ = finals
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = final_obs[i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, reward.astype(np.float32), dones, infos

    def get_state(self) -> bytes:
        """Snapshot of every instance's complete state (see ``DrivelineVectorEnv.get_state``):
        save it with a checkpoint to resume training on exactly the same episodes."""
        return self._batch.get_state()

    def set_state(self, state: bytes) -> None:
        """Restores a ``get_state`` snapshot bit-exactly (``ValueError`` if it does not fit)."""
        self._batch.set_state(_snapshot_bytes(state))

    def close(self) -> None:
        self._batch = close_batch(getattr(self, "_batch", None), "DrivelineVecEnv")

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        if attr_name not in self._attrs:
            raise AttributeError(f"DrivelineVecEnv instances have no attribute {attr_name!r}")
        return [self._attrs[attr_name] for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(
            f"cannot set {attr_name!r}: the instances are one Rust batch; pass options to the constructor"
        )

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **kwargs: Any) -> list:
        raise AttributeError(f"DrivelineVecEnv instances have no method {method_name!r} (they are one Rust batch)")

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]
