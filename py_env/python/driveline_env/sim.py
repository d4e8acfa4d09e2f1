"""Open-loop simulation from rest: the CLI's ``driveline simulate`` as a function returning arrays."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from driveline_env import _core
from driveline_env.options import json_arg


def simulate(
    step: float | None = None,
    *,
    input: str | os.PathLike[str] | Any = None,
    onset: float = 0.0,
    filter: tuple[float, float] | None = None,
    ramp: float | None = None,
    duration: float = _core.DEFAULT_DURATION,
    rate: float = _core.DEFAULT_RATE,
    linear: bool = False,
    params: dict[str, float] | None = None,
    scheme: str = "exact",
    substep: float | None = None,
    compensator: bool = False,
    omega_b: float | None = None,
    torque_limits: tuple[float, float] | None = None,
) -> dict[str, np.ndarray]:
    """Simulate an engine-torque input from rest and sample every output.

    :param step: final torque [N·m] of a step from 0 at ``onset`` [s].
    :param input: instead of ``step``: a CSV path (header ``t,te``) or an array of rows
        ``(t [s], te [N·m])``, held from each row's time to the next (zero-order hold).
    :param filter: ``(zeta, omega_n [rad/s])``: pass the step through ωn²/(s²+2ζωn s+ωn²).
    :param ramp: turn the step into a ramp lasting this many seconds.
    :param duration: simulated time [s].
    :param rate: output samples per second [Hz].
    :param linear: simulate the linearised twin.
    :param params: parameter overrides by the paper's symbols.
    :param compensator: drive the plant through the inverse-simulation compensator; the input is
        its command, ``te`` is then the torque it applied (default limits -100..400 N·m).
    :param omega_b: the compensator's filter break frequency [rad/s] (``None``:
        ``DEFAULT_OMEGA_B``).
    :param torque_limits: ``(min, max)`` engine torque [N·m]: the input (and the compensator's
        output) is clipped into them.
    :returns: ``{column: float64 array}`` with the columns of ``driveline simulate``
        (``t, te, engine_speed, ..., accel, jerk, ..., accel_rigid, command``).
    """
    if (step is None) == (input is None):
        raise ValueError("give exactly one of step= or input=")
    if step is not None:
        if filter is not None and ramp is not None:
            raise ValueError("filter= and ramp= cannot be combined")
        spec: dict[str, Any] = {"kind": "step", "to": _number("step", step), "onset": _number("onset", onset)}
        if filter is not None:
            if isinstance(filter, (str, bytes)) or not hasattr(filter, "__len__") or len(filter) != 2:
                raise ValueError(f"filter must be (zeta, omega_n), got {filter!r}")
            zeta, omega_n = _number("filter zeta", filter[0]), _number("filter omega_n", filter[1])
            spec.update(kind="filtered", zeta=zeta, omega_n=omega_n)
        elif ramp is not None:
            spec.update(kind="ramp", duration=_number("ramp", ramp))
    elif isinstance(input, (str, os.PathLike)):
        spec = {"kind": "csv", "path": os.fspath(input)}
    else:
        rows = np.asarray(input, dtype=float)
        if rows.ndim != 2 or rows.shape[1] != 2:
            raise ValueError(f"input rows must have shape (M, 2) = (t, te), got {rows.shape}")
        bad = np.flatnonzero(~np.isfinite(rows).all(axis=1))
        if bad.size:
            raise ValueError(f"input: row {bad[0] + 1} (t, te) = {tuple(rows[bad[0]].tolist())} is not finite")
        spec = {"kind": "table", "rows": rows.tolist()}
    return _core.simulate(
        json_arg("input", spec),
        duration=float(duration),
        rate=float(rate),
        linear=bool(linear),
        params=json_arg("params", params or {}),
        scheme=scheme,
        substep=substep,
        compensator=bool(compensator),
        omega_b=None if omega_b is None else float(omega_b),
        torque_limits=None if torque_limits is None else (float(torque_limits[0]), float(torque_limits[1])),
    )


def _number(name: str, value: Any) -> float:
    """A finite float argument (JSON, the engine's input, has no NaN or infinity)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}") from None
    if not np.isfinite(x):
        raise ValueError(f"{name} must be finite, got {x}")
    return x
