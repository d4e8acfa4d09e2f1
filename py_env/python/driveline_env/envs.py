"""Gymnasium ``Env`` and ``VectorEnv`` over the Rust batch engine.

``DrivelineVectorEnv`` is one Rust batch of ``num_envs`` instances; ``DrivelineEnv`` is a batch of
one. Both take the task's options as keyword arguments (see docs/tasks.md):

========================  =============================================================
option                    meaning (default)
========================  =============================================================
``params``                dict of plant parameters by the paper's symbols (paper table)
``randomize``             dict ``name: [low, high]`` of per-episode factors (robust tasks)
``noise``                 sensor-noise scale, or dict ``channel: std`` (robust: 1.0)
``delay_steps``           control periods of torque delay (robust: 1, else 0)
``lag_tau``               first-order actuator lag [s] (robust: 0.05, else 0)
``control_period``        [s] (0.01)
``episode_seconds``       [s] (TipIn 5, SpeedTracking 30)
``reward_weights``        dict with ``track``, ``jerk``, ``torque_rate``
``observe``               ``"default"`` or ``"full"`` (adds the true plant state)
``autoreset_mode``        vector env only: ``"next_step"`` (default), ``"same_step"``, ``"disabled"``
``substep``               integration substep [s] (0.001)
``compensator``           ``True``: actions command the inverse-simulation compensator (False)
``omega_b``               the compensator's filter break frequency [rad/s] (45; at most 1/lag_tau)
``scenario``              fixed scenario: TipIn ``{t0, t1, onset, zeta, omega_n}``, SpeedTracking
                          ``{"points": [[t, v], ...]}`` (None: random per episode)
========================  =============================================================
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from driveline_env.options import (
    close_batch,
    info_columns,
    info_selection,
    is_int,
    open_batch,
    task_name,
)

_AUTORESET = {
    "next_step": AutoresetMode.NEXT_STEP,
    "same_step": AutoresetMode.SAME_STEP,
    "disabled": AutoresetMode.DISABLED,
}


def spaces_from_spec(spec: dict[str, Any]) -> tuple[spaces.Box, spaces.Box]:
    """Single-instance observation and action spaces of a task specification."""
    obs = spec["observation"]
    act = spec["action"]
    observation_space = spaces.Box(
        low=np.asarray(obs["low"], dtype=np.float32),
        high=np.asarray(obs["high"], dtype=np.float32),
        dtype=np.float32,
    )
    action_space = spaces.Box(
        low=np.asarray(act["low"], dtype=np.float32),
        high=np.asarray(act["high"], dtype=np.float32),
        dtype=np.float32,
    )
    return observation_space, action_space


def as_actions(actions: Any, num_envs: int) -> np.ndarray:
    """Validates a batch of actions: shape (num_envs,) or (num_envs, 1), numbers. Non-finite
    values are the engine's to reject (the in-process batch and the server both raise before
    changing anything, with the same message)."""
    shapes = ((num_envs,), (num_envs, 1))
    # The common case, a policy's float32 array of the right shape: no copy, no conversion.
    if (
        type(actions) is np.ndarray
        and actions.dtype == np.float32
        and actions.shape in shapes
        and actions.flags.c_contiguous
    ):
        return actions.reshape(num_envs)
    try:
        a = np.asarray(actions, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"actions must be numbers, got {type(actions).__name__}: {e}") from None
    # The engine clips finite actions into [-1, 1]; clipping before the cast to float32 keeps a
    # finite value beyond float32's range (1e40) from becoming inf, an error. NaN and inf stay.
    a = np.where(np.isfinite(a), np.clip(a, -1.0, 1.0), a).astype(np.float32)
    if a.shape not in shapes and not (num_envs == 1 and a.shape in ((), (1,), (1, 1))):
        raise ValueError(f"actions must have shape ({num_envs}, 1) or ({num_envs},), got {a.shape}")
    return np.ascontiguousarray(a.reshape(num_envs))


def _seeds(seed: int | list[int] | None, num_envs: int) -> np.ndarray | None:
    """Gymnasium's seed argument as one uint64 seed per instance (an int ``s`` gives ``s + i``)."""
    if seed is None:
        return None
    if is_int(seed):
        if not 0 <= seed <= 2**64 - num_envs:
            raise ValueError(f"seed must be in [0, 2**64 - {num_envs}] (instance i gets seed + i), got {seed}")
        seeds = [int(seed) + i for i in range(num_envs)]
    elif isinstance(seed, (str, bytes, Mapping)) or not isinstance(seed, Iterable):
        raise TypeError(f"seed must be an int, a sequence of {num_envs} ints or None, got {type(seed).__name__}")
    else:
        seeds = list(seed)
        if len(seeds) != num_envs:
            raise ValueError(f"seed list must have {num_envs} entries, got {len(seeds)}")
    if not all(is_int(s) and 0 <= s < 2**64 for s in seeds):
        raise ValueError(f"seeds must be ints in [0, 2**64), got {seed!r}")
    return np.asarray(seeds, dtype=np.uint64)


def _indices(name: str, value: Any) -> np.ndarray:
    """Instance indices (an int or a 1-D sequence of ints >= 0) as uint64; their range is the
    engine's to check."""
    a = np.atleast_1d(np.asarray(value))
    if a.ndim != 1 or (a.size and not np.issubdtype(a.dtype, np.integer)):
        raise TypeError(f"{name} must be an int or a 1-D sequence of ints, got {value!r}")
    if a.size and a.min() < 0:
        raise ValueError(f"{name} must be instance indices >= 0, got {int(a.min())}")
    return np.ascontiguousarray(a, dtype=np.uint64)


def _snapshot_bytes(state: Any) -> bytes:
    if not isinstance(state, (bytes, bytearray, memoryview)):
        raise TypeError(f"state must be the bytes get_state() returned, got {type(state).__name__}")
    return bytes(state)


class DrivelineVectorEnv(VectorEnv):
    """``num_envs`` driveline instances of one task, stepped by the Rust engine in one call.

    Batch actions (num_envs, 1) → Rust ``BatchEnv.step`` (GIL released, split over threads) →
    observations (num_envs, obs_dim) float32, rewards float64, terminations, truncations and an
    info dict of arrays (every reward term and diagnostic, see ``info_names()``).

    ``reset(seed=s)`` seeds instance *i* with ``s + i`` (Gymnasium's convention), so row *i*
    equals a ``DrivelineEnv`` reset with ``seed=s + i``. ``options={"reset_mask": mask}`` resets
    only the masked instances (the others keep their state and observation).

    ``info_fields`` (names from ``info_names``; default all) are the fields of a step's info
    dict; on a ``grpc://`` backend the server sends only those columns (``()``: none, which
    saves over half of a TipIn step's response).

    ``pickle`` and ``copy.deepcopy`` make a new batch (on the same server, for ``grpc://``)
    restored from this one's snapshot: the copy continues bit-exactly and on its own.
    """

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        task: str = "TipIn-v0",
        num_envs: int = 1,
        *,
        render_mode: str | None = None,
        threads: int | None = None,
        backend: str | None = None,
        info_fields: Iterable[str] | None = None,
        **options: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError("DrivelineVectorEnv has no render modes; render a DrivelineEnv instead")
        info_fields = info_selection(info_fields)
        mode = options.get("autoreset_mode", "next_step")
        if isinstance(mode, AutoresetMode):
            options["autoreset_mode"] = {v: k for k, v in _AUTORESET.items()}[mode]
        self._batch = open_batch(task, num_envs, options, threads=threads, backend=backend, info_fields=info_fields)
        self.spec_dict: dict[str, Any] = json.loads(self._batch.spec)
        self.task = task_name(task)
        self.num_envs = self._batch.num_envs
        self.single_observation_space, self.single_action_space = spaces_from_spec(self.spec_dict)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {**self.metadata, "autoreset_mode": _AUTORESET[self.spec_dict["config"]["autoreset_mode"]]}
        self.render_mode = None
        self.observation_names: list[str] = self.spec_dict["observation"]["names"]
        self.info_names: list[str] = self.spec_dict["info_fields"]
        #: The fields of a step's info dict.
        self.info_fields: list[str] = self.info_names if info_fields is None else info_fields
        # Their columns in the batch's info (all of the spec's in-process, the selection remotely).
        self._info_cols = info_columns(self._batch, self.info_fields)
        self._mask_names = ["_" + name for name in self.info_fields]
        # Every step's info dict starts as a copy of this one: every instance has every field.
        self._all_infos: dict[str, Any] = dict.fromkeys(self._mask_names, np.ones(self.num_envs, dtype=bool))

    @property
    def config(self) -> dict[str, Any]:
        """The resolved configuration (every option, defaults filled in)."""
        return self.spec_dict["config"]

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        seeds = _seeds(seed, self.num_envs)
        # The wrapper's own np_random follows the first instance's seed.
        super().reset(seed=None if seeds is None else int(seeds[0]))
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}: only 'reset_mask' is accepted")
        if mask is not None:
            mask = np.asarray(mask)
            if mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
                raise ValueError(f"reset_mask must be a bool array of shape ({self.num_envs},)")
            mask = np.ascontiguousarray(mask)
        obs = self._batch.reset(seeds, mask)
        return obs, {}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        obs, reward, terminated, truncated, info, finals = self._batch.step(as_actions(actions, self.num_envs))
        infos = self._with_columns(self._all_infos.copy(), info)
        if finals is not None and finals[1].any():
            final_obs, final_mask = finals
            objs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(final_mask):
                objs[i] = final_obs[i]
            infos["final_obs"] = objs
            infos["_final_obs"] = final_mask
            infos["final_info"] = self._with_columns(dict.fromkeys(self._mask_names, final_mask), info)
            infos["_final_info"] = final_mask
        return obs, reward, terminated, truncated, infos

    def _with_columns(self, masks: dict[str, Any], info: np.ndarray) -> dict[str, Any]:
        # The step's info columns as views, added to a fresh dict of the masks (a copy of the
        # all-true one each step: half the time of building it anew with a strict zip, 2.6 → 1.3 µs
        # for 12 fields). The engine writes one column per name of the spec
        # (`test_make_vec_with_vector_entry_point`).
        columns = info.T if self._info_cols is None else info[:, self._info_cols].T
        masks.update(zip(self.info_fields, columns, strict=False))
        return masks

    def get_state(self) -> bytes:
        """The complete state of every instance (plant, RNG, episode clock, scenario, actuator and
        compensator memory, last observation) as an opaque snapshot.

        ``set_state`` on an env of the same task, options and ``num_envs`` (in this process or
        another, in-process or over gRPC) continues bit-exactly: the same actions give the same
        observations, rewards and flags as without the interruption. Picklable bytes: store them
        with a checkpoint.
        """
        return self._batch.get_state()

    def set_state(self, state: bytes) -> None:
        """Restores a ``get_state`` snapshot. One of another task, configuration or size, or a
        corrupt one, raises ``ValueError`` and leaves the env unchanged."""
        self._batch.set_state(_snapshot_bytes(state))

    def fork(self, index: Any, into: Any = None, *, source: DrivelineVectorEnv | None = None) -> np.ndarray:
        """Copies the complete state of instance ``index`` of ``source`` (this env if None) into the
        instances ``into`` of this env (all if None), in memory; returns every instance's
        observation, as ``reset`` does.

        A copy continues bit-exactly as its source would under the same actions: the plant, the
        actuator's lag and delay line, the compensator's memory, the scenario and its future, the
        episode clock and the RNG (so the sensor noise ahead, and the next episodes) are the
        source's. That makes the env its own exact model for a sampling planner: fork an instance
        into many lanes, roll out one action sequence per lane, keep the best
        (``driveline_agents.bound``). ``index`` is an int, or one index per target; all sources are
        read before any target is written. ``source`` must be an env of the same task and resolved
        configuration on the same backend (in-process, or the same server). An index out of range,
        another configuration, or an env not reset yet raise ``ValueError`` / ``RuntimeError``
        and change nothing.
        """
        targets = _indices("into", np.arange(self.num_envs) if into is None else into)
        sources = _indices("index", index)
        if targets.size == 0 or sources.size == 0:
            raise ValueError("index and into must name at least one instance each")
        if source is None or source is self:
            other = None
        elif not isinstance(source, DrivelineVectorEnv):
            raise TypeError(f"source must be a DrivelineVectorEnv, got {type(source).__name__}")
        else:
            other = source._batch
            if type(other) is not type(self._batch):
                raise ValueError("source must be on the same backend as this env (both in-process, or one server)")
        return self._batch.fork(sources, targets, other)

    def plant_state(self) -> np.ndarray:
        """True plant state (num_envs, 7): three twists [rad], four speeds [rad/s]."""
        return self._batch.plant_state()

    def close_extras(self, **kwargs: Any) -> None:
        self._batch = close_batch(getattr(self, "_batch", None), "DrivelineVectorEnv")


class DrivelineEnv(gym.Env):
    """One driveline instance of a task (a Rust batch of one); see docs/tasks.md for each task's
    action and observation tables, reward, starting state and episode end.

    Episodes end by truncation at ``episode_seconds``; termination happens only if the state
    becomes non-finite (``info["diverged"] == 1``). Stepping after the episode has ended raises
    ``RuntimeError`` until ``reset()`` is called.

    ``info_fields`` (names from ``info_names``; default all) are the fields of a step's info dict.
    ``pickle`` and ``copy.deepcopy`` copy the instance into a new batch that continues bit-exactly
    on its own (see ``DrivelineVectorEnv``).
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(
        self,
        task: str = "TipIn-v0",
        *,
        render_mode: str | None = None,
        backend: str | None = None,
        info_fields: Iterable[str] | None = None,
        **options: Any,
    ) -> None:
        info_fields = info_selection(info_fields)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if "autoreset_mode" in options:
            raise ValueError("autoreset_mode is an option of the vector environments only")
        self._batch = open_batch(task, 1, {**options, "autoreset_mode": "disabled"}, threads=1, backend=backend)
        self.spec_dict: dict[str, Any] = json.loads(self._batch.spec)
        self.task = task_name(task)
        self.observation_space, self.action_space = spaces_from_spec(self.spec_dict)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.spec_dict["control_period"])}
        self.observation_names: list[str] = self.spec_dict["observation"]["names"]
        self.info_names: list[str] = self.spec_dict["info_fields"]
        #: The fields of a step's info dict. The batch returns them all (one instance's are few
        #: bytes, and rendering reads some), and the dict takes these.
        self.info_fields: list[str] = self.info_names if info_fields is None else info_fields
        self._info_cols = [self.info_names.index(f) for f in self.info_fields]
        self._render_cols = [self.info_names.index(f) for f in ("accel", "reference", "engine_torque", "vehicle_speed")]
        self._history: list[tuple[float, ...]] = []
        self._t = 0.0
        self._period: float = self.spec_dict["control_period"]

    @property
    def config(self) -> dict[str, Any]:
        """The resolved configuration (every option, defaults filled in)."""
        return self.spec_dict["config"]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        seeds = _seeds(seed, 1)
        super().reset(seed=seed)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}: DrivelineEnv.reset takes none")
        obs = self._batch.reset(seeds, None)[0]
        self._t = 0.0
        self._history = []
        return obs, {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, float]]:
        # The common action (a float32 array of one element) skips the general validation; the
        # engine rejects a non-finite value either way.
        if type(action) is np.ndarray and action.dtype == np.float32 and action.size == 1 and action.ndim <= 2:
            a = float(action.flat[0])
        else:
            a = float(as_actions(action, 1)[0])
        obs, reward, terminated, truncated, info = self._batch.step1(a)
        if len(self._info_cols) == len(self.info_names):
            out = dict(zip(self.info_names, info, strict=True))
        else:
            out = {f: info[c] for f, c in zip(self.info_fields, self._info_cols, strict=True)}
        self._t += self._period
        if self.render_mode is not None:
            self._history.append((self._t, *(info[c] for c in self._render_cols)))
        return obs, reward, terminated, truncated, out

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        from driveline_env.render import draw_episode

        return draw_episode(self.spec_dict, self._history)

    def get_state(self) -> bytes:
        """The instance's complete state as an opaque snapshot (see
        ``DrivelineVectorEnv.get_state``)."""
        return self._batch.get_state()

    def set_state(self, state: bytes) -> None:
        """Restores a ``get_state`` snapshot bit-exactly (``ValueError`` if it does not fit; the
        env is then unchanged). The render history restarts at the restored instant."""
        self._batch.set_state(_snapshot_bytes(state))
        self._t = 0.0
        self._history = []

    def plant_state(self) -> np.ndarray:
        """True plant state (7,): three twists [rad], four speeds [rad/s]."""
        return self._batch.plant_state()[0]

    def close(self) -> None:
        self._batch = close_batch(getattr(self, "_batch", None), "DrivelineEnv")
        super().close()
