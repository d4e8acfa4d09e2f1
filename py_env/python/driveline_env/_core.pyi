"""Native module of driveline_env (Rust, PyO3). Use the classes of ``driveline_env`` instead."""

from typing import Any, TypeAlias

import numpy as np
import numpy.typing as npt

STATE_NAMES: list[str]
"""Names of the plant state returned by ``BatchEnv.plant_state``."""
COLUMNS: list[str]
"""Columns returned by ``simulate``."""
OPTION_NAMES: list[str]
"""Options every task accepts."""

StepResult: TypeAlias = tuple[
    npt.NDArray[np.float32],
    npt.NDArray[np.float64],
    npt.NDArray[np.bool_],
    npt.NDArray[np.bool_],
    npt.NDArray[np.float64],
    tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]] | None,
]
"""(obs, reward, terminated, truncated, info, (final_obs, final_mask) or None) of a batch step: the
final observations in same-step autoreset mode on a step in which an instance ended, else None."""

class RpcError(Exception):
    """A gRPC status from the server or the transport; ``args`` are (code name as in
    ``grpc.StatusCode``, message). ``remote.py`` maps it onto the in-process backend's exceptions."""

class StepStream:
    """The gRPC backend's hot path: a lock-step ``StepStream`` to one batch on a ``driveline serve``
    server, driven by the extension's tonic client (GIL released during the round trip)."""

    def __init__(
        self,
        address: str,
        batch_id: str,
        num_envs: int,
        obs_dim: int,
        timeout: float,
        tls: bool = False,
        ca_pem: bytes | None = None,
        token: str | None = None,
        info_fields: list[str] | None = None,
    ) -> None:
        """Connects to ``address`` (HOST:PORT); over TLS trusting ``ca_pem`` or the system's roots;
        ``token`` is sent as a bearer token; ``timeout`` [s] bounds each step's wait;
        ``info_fields`` are the info columns each step's response carries (``None``: all).

        :raises ValueError: bad address, timeout or token.
        :raises RpcError: the connection fails (``UNAVAILABLE``).
        """
    def step(self, actions: npt.NDArray[np.float32]) -> StepResult:
        """One step of the batch, the ``BatchEnv.step`` tuple. A failed step ends the stream; the
        next one opens a new stream.

        :raises RpcError: the server's status (``INVALID_ARGUMENT``, ``NOT_FOUND``, ...), or
            ``DEADLINE_EXCEEDED`` after ``timeout``, or ``UNAVAILABLE`` once closed.
        """
    def close(self) -> None:
        """Ends the stream and the connection (idempotent)."""

class BatchEnv:
    """A batch of driveline environments of one task, stepped in one call (GIL released).

    Calls on one batch cannot overlap: any call, reads included, made while another thread's
    call runs raises ``RuntimeError`` saying so (give each thread its own batch).
    """

    def __init__(
        self, task: str, num_envs: int, seed: int | None = None, config: str = "{}", threads: int | None = None
    ) -> None:
        """Creates ``num_envs`` instances of ``task``; ``config`` is a JSON object of options.

        :raises ValueError: unknown task, unknown or invalid option (named in the message).
        """
    def reset(
        self, seeds: npt.NDArray[np.uint64] | None = None, mask: npt.NDArray[np.bool_] | None = None
    ) -> npt.NDArray[np.float32]:
        """Resets the masked instances (all if None), reseeding them from ``seeds``; returns
        every instance's observation, shape (num_envs, obs_dim)."""
    def step(self, actions: npt.NDArray[np.float32]) -> StepResult:
        """Steps with one action per instance; returns (obs, reward, terminated, truncated, info,
        (final_obs, final_mask) or None).

        :raises ValueError: wrong number of actions, non-finite action.
        :raises RuntimeError: step before reset; an ended instance with autoreset disabled.
        """
    def step1(self, action: float) -> tuple[npt.NDArray[np.float32], float, bool, bool, list[float]]:
        """Steps a batch of one instance; returns (obs, reward, terminated, truncated, info list).

        :raises ValueError: not a batch of one, non-finite action.
        :raises RuntimeError: step before reset; the episode has ended (autoreset disabled).
        """
    def get_state(self) -> bytes:
        """The batch's complete state as an opaque snapshot."""
    def set_state(self, state: bytes) -> None:
        """Restores a ``get_state`` snapshot bit-exactly.

        :raises ValueError: a snapshot of another task, configuration or size; a corrupt one.
        """
    def fork(
        self, sources: npt.NDArray[np.uint64], into: npt.NDArray[np.uint64], source: BatchEnv | None = None
    ) -> npt.NDArray[np.float32]:
        """Copies instance ``sources[k]`` of ``source`` (this batch if None) into instance
        ``into[k]`` (one source: into every target), bit-exactly and in memory; returns every
        instance's observation, shape (num_envs, obs_dim).

        :raises ValueError: an index out of range, a source of another task or configuration.
        :raises RuntimeError: a batch not reset yet.
        """
    def plant_state(self) -> npt.NDArray[np.float64]:
        """True plant state, shape (num_envs, 7)."""
    def __reduce__(self) -> tuple[Any, tuple[str, int, str, int | None, bytes]]:
        """Pickling and ``copy.deepcopy``: a new batch of the same task, options, size and
        threads, restored from this one's snapshot (it continues bit-exactly, on its own)."""
    @classmethod
    def _from_state(cls, task: str, num_envs: int, config: str, threads: int | None, state: bytes) -> BatchEnv:
        """The batch ``__reduce__`` describes.

        :raises ValueError: ``state`` does not fit the batch the other arguments name.
        """
    @property
    def num_envs(self) -> int: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def threads(self) -> int: ...
    @property
    def task(self) -> str: ...
    @property
    def config(self) -> str:
        """Resolved configuration, JSON."""
    @property
    def spec(self) -> str:
        """Task specification (spaces, info fields, configuration), JSON."""
    @property
    def info_fields(self) -> list[str]:
        """Names of the info columns ``step`` returns (all of the spec's, in its order)."""

def tasks() -> list[str]:
    """Names of the registered tasks."""

def task_spec(task: str, config: str = "{}") -> str:
    """Specification of ``task`` under the JSON options ``config``, as JSON."""

def config_proto(task: str, config: str) -> bytes:
    """The JSON options ``config`` of ``task``, validated by the engine's parser (``ValueError``
    naming a bad one), as an encoded ``driveline.v1.BatchConfig``."""

def info_columns(names: list[str]) -> list[int]:
    """The columns of the info fields ``names`` (``ValueError``: one unknown, or selected twice)."""

def info_names() -> list[str]:
    """Names of the info columns of ``BatchEnv.step``."""

def params(overrides: str = "{}") -> dict[str, float]:
    """Effective plant parameters (paper preset plus JSON ``overrides``), validated."""

def simulate(
    input: str,
    duration: float = ...,
    rate: float = ...,
    linear: bool = False,
    params: str = "{}",
    scheme: str = "exact",
    substep: float | None = None,
    compensator: bool = False,
    omega_b: float | None = None,
    torque_limits: tuple[float, float] | None = None,
) -> dict[str, npt.NDArray[np.float64]]:
    """Open-loop simulation from rest; ``input`` is a JSON object describing the torque profile."""

def frf(
    u: npt.NDArray[np.float64],
    y: npt.NDArray[np.float64],
    fs: float,
    omegas: npt.NDArray[np.float64],
    nfft: int = ...,
    method: str = "difference",
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Frequency response Y/U at ``omegas`` [rad/s]; returns (real, imaginary) parts."""

def template_metrics(
    re: npt.NDArray[np.float64], im: npt.NDArray[np.float64], plane: str = "complex"
) -> tuple[float, float, float, float]:
    """(convex-hull area, minimum covering radius, centre x, centre y) of a template in ``plane``."""

def parametric_frf(
    omegas: npt.NDArray[np.float64],
    ranges: str = "{}",
    levels: int = 3,
    params: str = "{}",
    output: str = "wheel_speed",
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Exact linear-twin FRFs over a parameter-factor grid; (real, imaginary), shape (plants, frequencies)."""

def paper_inputs(levels: int = 3) -> list[tuple[float, float, float]]:
    """The paper's input grid: ``levels**3`` tuples (amplitude [N·m], ζ, ωn [rad/s])."""

def identified_frf(
    omegas: npt.NDArray[np.float64],
    inputs: list[tuple[float, float, float]],
    linear: bool = False,
    compensator: bool = False,
    omega_b: float | None = None,
    params: str = "{}",
    output: str = "wheel_speed",
    fs: float = ...,
    samples: int = ...,
    nfft: int = ...,
    method: str = "difference",
    torque_limits: tuple[float, float] | None = None,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Identified responses command → output per input, as (real, imaginary) parts."""

DEFAULT_OMEGA_B: float
"""The compensator's default filter break frequency [rad/s]."""
DEFAULT_DURATION: float
"""``simulate``'s default simulated time [s]."""
DEFAULT_RATE: float
"""``simulate``'s default output samples per second [Hz]."""
DEFAULT_NFFT: int
"""The DFT length of the paper's identification recipe (``method="paper_hann"``)."""
DEFAULT_FS: float
"""The paper's identification sampling rate [Hz]."""
DEFAULT_SAMPLES: int
"""The paper's samples per identification record."""
TORQUE_LIMITS: tuple[float, float]
"""Engine torque limits [N·m] of the tasks and the compensator."""

def linear_model(params: str = "{}") -> dict[str, Any]:
    """The linearised twin at rest: ``A`` (7×7), ``b`` (7), ``c_accel`` (7), ``rigid``
    (inertia, damping, drag), ``tr``, ``rw``, ``state_names``."""

def info_dicts(info: npt.NDArray[np.float64], names: list[str]) -> list[dict[str, float]]:
    """One dict per row of ``info`` keyed by ``names`` (the SB3 ``VecEnv``'s infos)."""
