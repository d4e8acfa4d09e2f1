"""The linearised driveline as a control-design model: state space from the Rust core (never
re-derived here), its exact zero-order-hold discretisation, transfer functions and frequency
responses, and the rigid driveline the anti-jerk references are built on."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg

from driveline_env import STATE_NAMES as _STATE_NAMES
from driveline_env import linear_model

#: State order of the model (twists, then speeds), as in the Rust core.
STATE_NAMES = tuple(_STATE_NAMES)
CLUTCH_TWIST, BACKLASH_TWIST, SHAFT_TWIST, ENGINE_SPEED, TRANS_SPEED, COUPLING_SPEED, WHEEL_SPEED = range(7)


@dataclass(frozen=True)
class RigidModel:
    """``J ω̇w = tr·te − b ωw − c ωw|ωw|``: the driveline without compliance or lash."""

    inertia: float
    damping: float
    drag: float
    tr: float
    rw: float

    def accel(self, omega_w: np.ndarray, te: np.ndarray) -> np.ndarray:
        """Vehicle acceleration [m/s²]."""
        return self.rw * (self.tr * te - self.damping * omega_w - self.drag * omega_w * np.abs(omega_w)) / self.inertia

    def advance(self, omega_w: np.ndarray, te: np.ndarray, dt: float, substeps: int = 2) -> np.ndarray:
        """Wheel speed after ``dt`` under held ``te`` (RK4; the model's time constant is ~1 s)."""
        h = dt / substeps
        f = lambda w: (self.tr * te - self.damping * w - self.drag * w * np.abs(w)) / self.inertia  # noqa: E731
        w = np.asarray(omega_w, dtype=float)
        for _ in range(substeps):
            k1 = f(w)
            k2 = f(w + 0.5 * h * k1)
            k3 = f(w + 0.5 * h * k2)
            k4 = f(w + h * k3)
            w = w + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return w


@dataclass(frozen=True)
class LinearPlant:
    """``dx/dt = A x + b·te`` of the linear twin at rest (drag linearised at zero speed)."""

    A: np.ndarray
    b: np.ndarray
    c_accel: np.ndarray
    rigid: RigidModel
    params: dict[str, float] = field(default_factory=dict)

    @classmethod
    def nominal(cls, params: dict[str, float] | None = None) -> LinearPlant:
        """The model of the plant with the paper's parameters (or ``params`` overrides)."""
        d: dict[str, Any] = linear_model(params)
        r = d["rigid"]
        rigid = RigidModel(r["inertia"], r["damping"], r["drag"], d["tr"], d["rw"])
        return cls(np.asarray(d["A"]), np.asarray(d["b"]), np.asarray(d["c_accel"]), rigid, dict(params or {}))

    @property
    def tr(self) -> float:
        return self.rigid.tr

    @property
    def rw(self) -> float:
        return self.rigid.rw

    def output_row(self, name: str) -> np.ndarray:
        """Row ``c`` of a measured signal: ``engine_speed``, ``wheel_speed``, ``vehicle_speed`` or
        ``accel`` (all independent of the input)."""
        c = np.zeros(7)
        if name == "engine_speed":
            c[ENGINE_SPEED] = 1.0
        elif name == "wheel_speed":
            c[WHEEL_SPEED] = 1.0
        elif name == "vehicle_speed":
            c[WHEEL_SPEED] = self.rw
        elif name == "accel":
            c = self.c_accel.copy()
        else:
            raise ValueError(f"unknown output {name!r}: engine_speed, wheel_speed, vehicle_speed or accel")
        return c

    def discretize(self, period: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact zero-order-hold ``(Ad, bd)`` for a torque held over ``period`` seconds."""
        n = len(self.b)
        m = np.zeros((n + 1, n + 1))
        m[:n, :n] = self.A * period
        m[:n, n] = self.b * period
        e = scipy.linalg.expm(m)
        return e[:n, :n], e[:n, n]

    def steady_state(self, te: np.ndarray | float) -> np.ndarray:
        """Equilibrium ``x = −A⁻¹ b te`` (rows: instances)."""
        x1 = -np.linalg.solve(self.A, self.b)
        return np.multiply.outer(np.asarray(te, dtype=float), x1)

    def frequency_response(self, omegas: np.ndarray, output: str = "wheel_speed") -> np.ndarray:
        """``c (jωI − A)⁻¹ b`` at each of ``omegas`` [rad/s]."""
        c = self.output_row(output)
        eye = np.eye(len(self.b))
        return np.array([c @ np.linalg.solve(1j * w * eye - self.A, self.b) for w in np.atleast_1d(omegas)])

    def transfer_function(self, output: str = "wheel_speed") -> tuple[np.ndarray, np.ndarray]:
        """``(num, den)`` polynomial coefficients (highest power first) of torque → ``output``:
        for a single input and output, ``c adj(sI − A) b = det(sI − A + b c) − det(sI − A)``."""
        c = self.output_row(output)
        den = np.poly(self.A)
        num = np.poly(self.A - np.outer(self.b, c)) - den
        num = np.trim_zeros(np.where(np.abs(num) < 1e-9 * np.abs(num).max(), 0.0, num), "f")
        return num, den
