"""The gRPC backend: a batch held by a ``driveline serve`` process, with the interface of the
in-process ``_core.BatchEnv`` so that every environment class works on either (extra ``[grpc]``).

``backend="grpc://HOST:PORT"`` steps over the ``StepStream`` RPC (one persistent stream, lowest
latency), driven by the extension's native (tonic) client, ``_core.StepStream``; the other calls and
``grpc://HOST:PORT?stream=0`` (one unary ``Step`` call per step) go through grpcio; ``grpcs://`` connects
over TLS (servers started with ``--tls-cert``/``--tls-key``), trusting the CA file named by
``DRIVELINE_TLS_CA`` or else the system's roots. ``DRIVELINE_AUTH_TOKEN`` sends a bearer token. Either gives
bit-identical observations, rewards and flags to the in-process backend for the same task, options
and seeds. Status codes become the exceptions the in-process backend raises: INVALID_ARGUMENT →
``ValueError``, FAILED_PRECONDITION → ``RuntimeError``, NOT_FOUND → ``LookupError``,
RESOURCE_EXHAUSTED → ``ResourceExhaustedError``, UNAVAILABLE / DEADLINE_EXCEEDED → ``ConnectionError``.
A connection does not survive ``fork()``: a forked child's copy raises ``RuntimeError``.
"""

from __future__ import annotations

import collections
import json
import os
import threading
from collections.abc import Iterable, Mapping
from typing import Any
from urllib.parse import parse_qs, urlsplit

import numpy as np

try:
    import grpc

    from driveline_env._proto import driveline_pb2 as pb
    from driveline_env._proto import driveline_pb2_grpc as pb_grpc
except ImportError as e:  # pragma: no cover - depends on the installed extras
    raise ImportError('the gRPC backend needs grpcio and protobuf: pip install "driveline_env[grpc]"') from e

from driveline_env import _core
from driveline_env.options import config_json, info_selection

_AUTORESET_NAME = {
    pb.AUTORESET_MODE_NEXT_STEP: "next_step",
    pb.AUTORESET_MODE_SAME_STEP: "same_step",
    pb.AUTORESET_MODE_DISABLED: "disabled",
}
_OBSERVE_NAME = {pb.OBSERVE_DEFAULT: "default", pb.OBSERVE_FULL: "full"}


class ResourceExhaustedError(RuntimeError):
    """The server's env limit or message-size limit would be exceeded."""


def _error(e: grpc.RpcError | _core.RpcError) -> Exception:
    """The exception of the in-process backend for a status from grpcio or the native stream."""
    if isinstance(e, _core.RpcError):
        code, details = e.args
    else:
        code, details = e.code().name, e.details() or str(e)
    if code in ("INVALID_ARGUMENT", "OUT_OF_RANGE"):
        return ValueError(details)
    if code == "FAILED_PRECONDITION":
        return RuntimeError(details)
    if code == "NOT_FOUND":
        return LookupError(details)
    if code == "RESOURCE_EXHAUSTED":
        return ResourceExhaustedError(details)
    if code == "UNAUTHENTICATED":
        return PermissionError(f"driveline server: {details} (set DRIVELINE_AUTH_TOKEN)")
    if code in ("UNAVAILABLE", "DEADLINE_EXCEEDED", "CANCELLED"):
        return ConnectionError(f"driveline server: {code}: {details}")
    return RuntimeError(f"driveline server: {code}: {details}")


def config_proto(task: str, options: Mapping[str, Any]) -> pb.BatchConfig:
    """Keyword options as a ``BatchConfig``, validated first by the engine's own parser (the
    in-process backend's errors, before a request is sent); the server validates them again."""
    return pb.BatchConfig.FromString(_core.config_proto(task, config_json(options)))


def config_dict(cfg: pb.BatchConfig) -> dict[str, Any]:
    """A resolved ``BatchConfig`` in the form of the in-process ``BatchEnv.config``."""
    return {
        "params": dict(sorted(cfg.params.items())),
        "randomize": {k: [v.low, v.high] for k, v in sorted(cfg.randomize.factors.items())},
        "noise": dict(cfg.noise.std.std),
        "delay_steps": cfg.delay_steps,
        "lag_tau": cfg.lag_tau,
        "control_period": cfg.control_period,
        "episode_seconds": cfg.episode_seconds,
        "reward_weights": {
            "track": cfg.reward_weights.track,
            "jerk": cfg.reward_weights.jerk,
            "torque_rate": cfg.reward_weights.torque_rate,
        },
        "observe": _OBSERVE_NAME.get(cfg.observe, "default"),
        "autoreset_mode": _AUTORESET_NAME.get(cfg.autoreset_mode, "next_step"),
        "substep": cfg.substep,
        "compensator": cfg.compensator,
        "omega_b": cfg.omega_b,
        "scenario": _scenario_dict(cfg),
        "noop_model": cfg.noop_model,
    }


def _scenario_dict(cfg: pb.BatchConfig) -> dict[str, Any] | None:
    kind = cfg.scenario.WhichOneof("kind") if cfg.HasField("scenario") else None
    if kind == "tip_in":
        t = cfg.scenario.tip_in
        return {"t0": t.t0, "t1": t.t1, "onset": t.onset, "zeta": t.zeta, "omega_n": t.omega_n}
    if kind == "speed":
        return {"points": [[p.t, p.v] for p in cfg.scenario.speed.points]}
    return None


def _space(s: pb.SpaceSpec) -> dict[str, Any]:
    return {
        "shape": list(s.shape),
        "dtype": s.dtype,
        "names": [c.name for c in s.channels],
        "units": [c.unit for c in s.channels],
        "low": [c.low for c in s.channels],
        "high": [c.high for c in s.channels],
        "docs": [c.doc for c in s.channels],
    }


def _driver(spec: pb.EnvSpec) -> dict[str, Any] | None:
    if not spec.HasField("driver"):
        return None
    d = spec.driver
    pedal = {"zeta": d.pedal.zeta, "omega_n": d.pedal.omega_n} if d.HasField("pedal") else None
    return {"gain": d.gain, "pedal": pedal, "preview": d.preview}


def spec_dict(spec: pb.EnvSpec) -> dict[str, Any]:
    """An ``EnvSpec`` in the form of the in-process ``BatchEnv.spec`` JSON."""
    action = _space(spec.action)
    action["torque_limits"] = [spec.action_mapping.torque_min, spec.action_mapping.torque_max]
    return {
        "task": spec.task,
        "tasks": list(spec.tasks),
        "observation": _space(spec.observation),
        "action": action,
        "info_fields": list(spec.info_fields),
        "info_docs": list(spec.info_docs),
        "driver": _driver(spec),
        "episode_steps": spec.episode_steps,
        "control_period": spec.control_period,
        "config": config_dict(spec.config),
    }


def _values(data, raw: bytes, dtype: type) -> np.ndarray:
    """Values in either wire form (``raw``: little-endian bytes; ``data``: one field each)."""
    if raw:
        if len(data):
            raise ConnectionError("malformed response from the server: both data and raw are set")
        wire = np.dtype(dtype).newbyteorder("<")
        if len(raw) % wire.itemsize:
            raise ConnectionError(f"malformed response from the server: {len(raw)} raw bytes")
        # A native-order, writable copy (as the in-process arrays are).
        return np.frombuffer(raw, dtype=wire).astype(dtype)
    return np.asarray(data, dtype=dtype)


def _array(t: pb.Tensor | pb.DoubleTensor, dtype: type) -> np.ndarray:
    """A tensor's values in either wire form, in its shape."""
    return _values(t.data, t.raw, dtype).reshape(tuple(t.shape))


def _flags(resp: pb.StepResponse, has_finals: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A step's terminated, truncated and final-mask flags, from ``flags_raw`` (one byte per
    instance: bits 0, 1, 2) or from their fields."""
    if not resp.flags_raw:
        return tuple(np.asarray(f, dtype=bool) for f in (resp.terminated, resp.truncated, resp.final_mask))
    bits = np.frombuffer(resp.flags_raw, dtype=np.uint8)
    unknown = ~np.uint8(7 if has_finals else 3)
    if len(resp.terminated) or len(resp.truncated) or len(resp.final_mask) or np.any(bits & unknown):
        raise ConnectionError("malformed step response from the server: bad flags_raw")
    return (bits & 1) != 0, (bits & 2) != 0, ((bits & 4) != 0) if has_finals else np.zeros(0, bool)


def parse_backend(backend: str) -> tuple[str, bool, bool]:
    """``grpc[s]://HOST:PORT[?stream=0|1]`` → (address, stream, tls). Anything else in the URL (no
    port, a path, credentials, an unknown query option) is a ``ValueError``, not ignored."""
    url = urlsplit(backend)
    if url.scheme not in ("grpc", "grpcs") or not url.hostname:
        raise ValueError(f"backend must look like grpc://HOST:PORT or grpcs://HOST:PORT, got {backend!r}")
    try:
        port = url.port
    except ValueError:
        port = 0
    if not port:
        raise ValueError(f"backend {backend!r}: give the server's port, 1 to 65535 (grpc://HOST:PORT)")
    if url.username is not None or url.password is not None:
        raise ValueError(f"backend {backend!r}: no credentials in the URL (set DRIVELINE_AUTH_TOKEN for a token)")
    if url.path not in ("", "/") or url.fragment:
        raise ValueError(f"backend {backend!r}: nothing may follow HOST:PORT but ?stream=0|1")
    query = parse_qs(url.query, keep_blank_values=True)
    unknown = sorted(set(query) - {"stream"})
    if unknown:
        raise ValueError(f"backend {backend!r}: unknown option(s) {unknown}; known: stream")
    stream = query.get("stream", ["1"])
    if len(stream) != 1 or stream[0] not in ("0", "1"):
        raise ValueError(f"backend {backend!r}: stream must be 0 or 1")
    return url.netloc, stream[0] == "1", url.scheme == "grpcs"


def _tls_ca() -> bytes | None:
    """The PEM CA certificate named by ``DRIVELINE_TLS_CA`` (a private CA or a self-signed server
    certificate), or None: trust the system's roots."""
    path = os.environ.get("DRIVELINE_TLS_CA", "").strip()
    if not path:
        return None
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError as e:
        raise ValueError(f"DRIVELINE_TLS_CA={path}: {e}") from None


class _CallDetails(
    collections.namedtuple("_CallDetails", "method timeout metadata credentials wait_for_ready compression"),
    grpc.ClientCallDetails,
):
    pass


class _BearerToken(grpc.UnaryUnaryClientInterceptor, grpc.StreamStreamClientInterceptor):
    """Adds ``authorization: Bearer TOKEN`` to every call (servers started with
    ``--auth-token-file``)."""

    def __init__(self, token: str) -> None:
        self._header = ("authorization", f"Bearer {token}")

    def _details(self, d: Any) -> Any:
        metadata = [*(d.metadata or ()), self._header]
        return _CallDetails(
            d.method,
            d.timeout,
            metadata,
            d.credentials,
            getattr(d, "wait_for_ready", None),
            getattr(d, "compression", None),
        )

    def intercept_unary_unary(self, continuation: Any, details: Any, request: Any) -> Any:
        return continuation(self._details(details), request)

    def intercept_stream_stream(self, continuation: Any, details: Any, request_iterator: Any) -> Any:
        return continuation(self._details(details), request_iterator)


class RemoteBatch:
    """A batch on a ``driveline serve`` server, with the ``_core.BatchEnv`` interface."""

    def __init__(
        self,
        address: str,
        task: str,
        num_envs: int,
        options: Mapping[str, Any],
        *,
        seed: int | None = None,
        stream: bool = True,
        tls: bool = False,
        timeout: float = 30.0,
        info_fields: Iterable[str] | None = None,
    ) -> None:
        """``info_fields``: the info columns each step's response carries, and ``step`` returns
        (``None``: all of them); a learner that reads none saves over half of each response."""
        info_fields = info_selection(info_fields)  # validated before a batch exists
        # What `__reduce__` reconnects with (the token is read again from the environment).
        self._args = (address, task, int(num_envs), dict(options))
        self._kwargs = {"stream": stream, "tls": tls, "timeout": timeout, "info_fields": info_fields}
        self.address = address
        self.timeout = timeout
        self._pid = os.getpid()
        limits = [("grpc.max_receive_message_length", 64 << 20), ("grpc.max_send_message_length", 64 << 20)]
        ca = _tls_ca() if tls else None
        if tls:
            self._channel = grpc.secure_channel(address, grpc.ssl_channel_credentials(ca), options=limits)
        else:
            self._channel = grpc.insecure_channel(address, options=limits)
        token = os.environ.get("DRIVELINE_AUTH_TOKEN", "").strip()
        if token:
            self._channel = grpc.intercept_channel(self._channel, _BearerToken(token))
        self._stub = pb_grpc.DrivelineEnvStub(self._channel)
        request = pb.CreateBatchRequest(task=task, num_envs=int(num_envs), config=config_proto(task, options))
        if seed is not None:
            request.seed = int(seed)
        resp = self._call(self._stub.CreateBatch, request)
        self.batch_id: str = resp.batch_id
        self._spec = spec_dict(resp.spec)
        self.spec = json.dumps(self._spec)
        self.config = json.dumps(self._spec["config"])
        self.task: str = resp.spec.task
        self.num_envs = int(num_envs)
        self.obs_dim = len(self._spec["observation"]["names"])
        self.threads = None
        self._lock = threading.Lock()
        self._native: _core.StepStream | None = None
        known: list[str] = self._spec["info_fields"]
        self._info: list[str] | None = info_fields
        #: The names of the info columns ``step`` returns.
        self.info_fields: list[str] = known if self._info is None else self._info
        if stream:
            try:
                self._native = _core.StepStream(
                    address,
                    self.batch_id,
                    self.num_envs,
                    self.obs_dim,
                    timeout,
                    tls=tls,
                    ca_pem=ca,
                    token=token or None,
                    info_fields=self._info,
                )
            except _core.RpcError as e:
                self.close()  # the batch exists already: free it
                raise _error(e) from None
            except BaseException:
                self.close()
                raise

    def _call(self, method: Any, request: Any) -> Any:
        self._same_process()
        try:
            return method(request, timeout=self.timeout)
        except grpc.RpcError as e:
            raise _error(e) from None

    def reset(self, seeds: np.ndarray | None = None, mask: np.ndarray | None = None) -> np.ndarray:
        req = pb.ResetRequest(batch_id=self.batch_id)
        if seeds is not None:
            req.seeds.extend(int(s) for s in seeds)
        if mask is not None:
            req.reset_mask.extend(bool(m) for m in mask)
        return _array(self._call(self._stub.Reset, req).observations, np.float32)

    def fork(self, sources: np.ndarray, into: np.ndarray, source: RemoteBatch | None = None) -> np.ndarray:
        """``Fork``: the in-process ``fork`` on the server (``source``: a batch on the same one)."""
        if source is not None and source is not self and source.address != self.address:
            raise ValueError(f"the source batch is on another server ({source.address}, this one {self.address})")
        req = pb.ForkRequest(batch_id=self.batch_id, sources=[int(i) for i in sources], into=[int(j) for j in into])
        if source is not None and source is not self:
            req.source_batch_id = source.batch_id
        if len(into) == 0:
            raise ValueError("into must name at least one instance (an empty list means all of them on the wire)")
        with self._lock:
            return _array(self._call(self._stub.Fork, req).observations, np.float32)

    def step1(self, action: float) -> tuple:
        """``step`` for a batch of one, in the in-process ``step1`` form."""
        obs, reward, terminated, truncated, info, _ = self.step(np.array([action], dtype=np.float32))
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), info[0].tolist()

    def _same_process(self) -> None:
        # Neither grpcio's channel nor the native client's threads survive a fork.
        if os.getpid() != self._pid:
            raise RuntimeError(
                f"this gRPC backend was connected by process {self._pid} and does not survive a fork: "
                "create the environment in this process"
            )

    def step(self, actions: np.ndarray) -> tuple:
        if self._native is not None:
            flat = np.ascontiguousarray(actions, dtype=np.float32).reshape(-1)
            try:
                return self._native.step(flat)
            except _core.RpcError as e:
                raise _error(e) from None
        # Raw tensors both ways: one bytes copy instead of a protobuf field per value.
        raw = np.ascontiguousarray(actions, dtype="<f4").tobytes()
        req = pb.StepRequest(
            batch_id=self.batch_id, actions=pb.Tensor(shape=[len(actions), 1], raw=raw), raw_tensors=True
        )
        if self._info is not None:
            req.info.SetInParent()  # present, also with no fields (none of them)
            req.info.fields.extend(self._info)
        with self._lock:
            resp = self._call(self._stub.Step, req)
        has_finals = resp.HasField("final_observations")
        terminated, truncated, final_mask = _flags(resp, has_finals)
        return (
            _array(resp.observations, np.float32),
            _values(resp.rewards, resp.rewards_raw, np.float64),
            terminated,
            truncated,
            _array(resp.info, np.float64),
            (_array(resp.final_observations, np.float32), final_mask) if has_finals else None,
        )

    def get_state(self) -> bytes:
        """The batch's snapshot (``SaveBatch``): the same bytes as the in-process ``get_state``."""
        self._same_process()
        with self._lock:
            try:
                chunks = self._stub.SaveBatch(pb.SaveBatchRequest(batch_id=self.batch_id), timeout=self.timeout)
                return b"".join(c.data for c in chunks)
            except grpc.RpcError as e:
                raise _error(e) from None

    def set_state(self, state: bytes) -> None:
        """Restores a snapshot (``RestoreBatch``, in 1 MiB chunks)."""
        self._same_process()
        data = bytes(state)
        chunk = 1 << 20
        msgs = [
            pb.RestoreBatchRequest(batch_id=self.batch_id if k == 0 else "", data=data[k : k + chunk])
            for k in range(0, max(len(data), 1), chunk)
        ]
        with self._lock:
            self._call(self._stub.RestoreBatch, iter(msgs))

    def __reduce__(self) -> tuple:
        """Pickling and ``copy.deepcopy``: a new batch on the same server (connected again where
        it is unpickled), restored from this one's snapshot, so it continues bit-exactly and on its
        own, as an in-process batch's copy does."""
        return _restored, (self._args, self._kwargs, self.get_state())

    def plant_state(self) -> np.ndarray:
        raise RuntimeError("plant_state is not served over gRPC: create the env with observe='full'")

    def close(self) -> None:
        """Frees the batch on the server and closes the connection (idempotent)."""
        if os.getpid() != self._pid:
            return  # a forked child's copy: the batch and the connection are the parent's
        if self._native is not None:
            self._native.close()
        if self._channel is None:
            return
        try:
            self._stub.CloseBatch(pb.CloseBatchRequest(batch_id=self.batch_id), timeout=self.timeout)
        except grpc.RpcError:
            pass  # already gone (expired, or the server stopped)
        self._channel.close()
        self._channel = None  # type: ignore[assignment]

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - never raise from a finaliser
            pass


def _restored(args: tuple, kwargs: dict[str, Any], state: bytes) -> RemoteBatch:
    """The batch `RemoteBatch.__reduce__` describes (freed again if the snapshot does not fit)."""
    batch = RemoteBatch(*args, **kwargs)
    try:
        batch.set_state(state)
    except BaseException:
        batch.close()
        raise
    return batch
