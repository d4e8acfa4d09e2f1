"""Turning Python keyword options into the JSON object the Rust engine parses (one parser for
every front end), and opening a batch on a backend."""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from driveline_env import _core

#: Options every task accepts (the engine's list); see docs/tasks.md.
OPTION_NAMES: tuple[str, ...] = tuple(_core.OPTION_NAMES)


def is_int(value: Any) -> bool:
    """A Python or NumPy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _plain(value: Any) -> Any:
    """NumPy scalars and arrays, tuples and enums as plain JSON values."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if hasattr(value, "value") and not isinstance(value, (int, float, str, bool)):
        return value.value  # enums such as gymnasium.vector.AutoresetMode
    return value


def json_arg(name: str, value: Any) -> str:
    """``value`` as the JSON an engine call reads. JSON has no NaN or infinity, so one of those is
    a ``ValueError`` naming the argument here (the engine would only see malformed JSON)."""
    try:
        return json.dumps(_plain(value), allow_nan=False)
    except ValueError:
        raise ValueError(f"{name}: numbers must be finite, got {value!r}") from None


def count_arg(name: str, value: Any, minimum: int = 1) -> int:
    """An integer argument of at least ``minimum`` (``TypeError``/``ValueError`` otherwise; a
    negative one would be an ``OverflowError`` from the binding's unsigned type)."""
    if not is_int(value):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if value < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {value}")
    return int(value)


def config_json(options: Mapping[str, Any]) -> str:
    """The options as the JSON object `BatchEnv` reads; unknown names are reported by the engine."""
    plain = {k: _plain(v) for k, v in options.items() if v is not None}
    for key, value in plain.items():
        try:
            json.dumps(value, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise ValueError(f"option `{key}`: {value!r} is not a finite number or JSON value ({e})") from None
    return json.dumps(plain)


def params(overrides: Mapping[str, float] | str | None = None) -> dict[str, float]:
    """The effective plant parameters: the paper's preset with ``overrides`` (by the paper's
    symbols, a dict or its JSON), validated (``ValueError`` naming a bad one)."""
    text = overrides if isinstance(overrides, str) else json_arg("params", dict(overrides or {}))
    return _core.params(text)


def linear_model(overrides: Mapping[str, float] | None = None) -> dict[str, Any]:
    """The linear twin of the plant (the paper's parameters with ``overrides``): ``A``, ``b``,
    ``c_accel``, the rigid model and the ratios, from the Rust core (``ValueError`` naming a bad
    parameter)."""
    return _core.linear_model(json_arg("params", dict(overrides or {})))


def task_spec(task: str, config: Mapping[str, Any] | str | None = None) -> str:
    """The specification of ``task`` under the options ``config`` (a dict or its JSON), as JSON."""
    text = config if isinstance(config, str) else config_json(config or {})
    return _core.task_spec(task_name(task), text)


def task_spec_dict(task: str, options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The spec of ``task`` under ``options`` (a Gymnasium id or a task name), as a dict."""
    return json.loads(task_spec(task, options))


def task_name(task: str) -> str:
    """``driveline_env/TipIn-v0`` or ``TipIn-v0`` → ``TipIn-v0``."""
    return task.removeprefix("driveline_env/")


def close_batch(batch: Any, owner: str) -> ClosedBatch:
    """Frees a batch (its server's resources, or its memory in-process) and returns what stands
    in for it in ``owner``, the env class that held it."""
    close = getattr(batch, "close", None)
    if close is not None:
        close()
    return batch if isinstance(batch, ClosedBatch) else ClosedBatch(owner)


class ClosedBatch:
    """A closed env's batch: any use is Gymnasium's ``ClosedEnvironmentError`` on every backend
    (in-process the batch went on working, remotely each call failed its own way), and closing
    again does nothing."""

    def __init__(self, owner: str) -> None:
        self._owner = owner

    def close(self) -> None:
        pass

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name == "_owner":
            # What pickle and copy probe for (a closed env pickles into a closed env), and the
            # owner before a copy has it: absent, not closed.
            raise AttributeError(name)
        from gymnasium.error import ClosedEnvironmentError

        raise ClosedEnvironmentError(f"this {self._owner} is closed (close() was called): create a new one")


def info_selection(fields: Iterable[str] | None) -> list[str] | None:
    """``fields`` (names of info columns) as a list, ``None`` for all of them, validated by the
    engine (``ValueError``: a name unknown or selected twice). It is read once, so an iterator
    serves as well as a sequence; ``TypeError`` if it is not names, ``ValueError`` for a lone
    string (a name where a sequence of them belongs)."""
    if fields is None:
        return None
    if isinstance(fields, str):
        raise ValueError(f"info_fields must be a sequence of names, not the string {fields!r}")
    try:
        names = list(fields)
    except TypeError:
        raise TypeError(f"info_fields must be a sequence of names, got {type(fields).__name__}") from None
    odd = [f for f in names if not isinstance(f, str)]
    if odd:
        raise TypeError(f"info_fields must be names (str), got {odd[0]!r} ({type(odd[0]).__name__})")
    _core.info_columns(names)
    return names


def info_columns(batch: Any, fields: Sequence[str]) -> list[int] | None:
    """Where ``fields`` are among the info columns ``batch.step`` returns (``batch.info_fields``):
    ``None`` when they are all of them, in order, so the info array serves as it is."""
    returned: list[str] = batch.info_fields
    cols = [returned.index(f) for f in fields]
    return None if cols == list(range(len(returned))) else cols


def open_batch(
    task: str,
    num_envs: int,
    options: Mapping[str, Any],
    *,
    seed: int | None = None,
    threads: int | None = None,
    backend: str | None = None,
    info_fields: Iterable[str] | None = None,
) -> Any:
    """A batch of `num_envs` instances of `task` on `backend`: ``None`` or ``"inprocess"`` (this
    process, no server needed), or ``"grpc://HOST:PORT"`` (a ``driveline serve`` server; see
    ``driveline_env.remote``). ``info_fields`` (names) are the info columns a remote batch's
    responses carry, ``None`` for all; an in-process batch returns them all, which costs nothing
    extra. Either way the batch's ``info_fields`` name the columns its ``step`` returns.
    ``threads`` step an in-process batch; a remote one is stepped by the server's threads."""
    if not is_int(num_envs):
        raise TypeError(f"num_envs must be an int, got {type(num_envs).__name__}")
    if seed is not None and not (is_int(seed) and 0 <= seed < 2**64):
        raise ValueError(f"seed must be an int in [0, 2**64), got {seed!r}")
    if threads is not None and not is_int(threads):
        raise TypeError(f"threads must be an int or None, got {type(threads).__name__}")
    info_fields = info_selection(info_fields)
    if backend in (None, "inprocess"):
        return _core.BatchEnv(task_name(task), int(num_envs), seed, config_json(options), threads)
    if isinstance(backend, str) and backend.startswith(("grpc://", "grpcs://")):
        from driveline_env.remote import RemoteBatch, parse_backend

        address, stream, tls = parse_backend(backend)
        if not 1 <= num_envs < 2**32:  # the proto's uint32 (the server states its own limit)
            raise ValueError(f"num_envs must be in 1..={2**32 - 1} over gRPC, got {num_envs}")
        if threads is not None and threads < 1:  # the server's threads step it, but a bad count is bad
            raise ValueError(f"threads must be at least 1 (None: one per core), got {threads}")
        return RemoteBatch(
            address, task_name(task), int(num_envs), options, seed=seed, stream=stream, tls=tls, info_fields=info_fields
        )
    raise ValueError(
        f"unsupported backend {backend!r}: use None, 'inprocess', 'grpc://HOST:PORT' or 'grpcs://HOST:PORT'"
    )
