"""Classical anti-jerk controllers behind one batched policy interface.

Every controller is built for an environment (``Controller.for_env(env)``: a ``DrivelineVectorEnv``,
a ``DrivelineEnv`` or a spec dict plus ``num_envs``) and then::

    ctrl.reset(obs)                 # start of the episodes (rows of ``mask`` only, if given)
    actions = ctrl.act(obs)         # (N, D) observations -> (N, 1) float32 actions in [-1, 1]

Observations are read by channel name, so one controller works on every task family, with or
without the compensator (it keeps the meaning of an engine torque), in-process or over gRPC.
Dynamic parts are discretised at the environment's control period with the Tustin transform.
Every controller adds a correction to the driver's ``demand`` (the ``PassThrough`` baseline):

- ``PID``: on the acceleration error ``accel_ref - accel`` (TipIn) or the speed error
  ``speed_ref - vehicle_speed`` (SpeedTracking).
- ``SurgeDamping``: a production-style active surge damper: the engine speed of a rigid driveline
  under the demand as the reference, and a counter-phase torque on the (washed-out) difference
  between measured and reference engine speed.
- ``LoopController``: a designed ``C(s)`` (and prefilter ``F(s)``) on the wheel-speed error against
  the rigid reference model: how QFT designs run (``driveline_agents.qft``); the wheel speed is the
  measured one or (``Measurement("blend")``) its complementary blend with the acceleration.
- ``LQG``: an LQ regulator of the linearised driveline's relative motion with a steady-state Kalman
  observer from engine speed, wheel speed and acceleration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from driveline_agents.plant import WHEEL_SPEED, LinearPlant

#: Engine-speed, transmission, coupling and wheel indices of the speed differences an anti-jerk
#: regulator damps (relative motion: zero when the driveline moves rigidly).
_RELATIVE = ((3, 4), (4, 5), (5, 6))


class Controller:
    """Base class: observation layout, torque ↔ action mapping, per-instance episode state."""

    name = "controller"

    def __init__(self, spec: dict[str, Any], num_envs: int, params: dict[str, float] | None = None) -> None:
        self.spec = spec
        self.num_envs = int(num_envs)
        self.names: list[str] = list(spec["observation"]["names"])
        self.family = "TipIn" if "accel_ref" in self.names else "SpeedTracking"
        self.period = float(spec["control_period"])
        self.limits = tuple(float(v) for v in spec["action"]["torque_limits"])
        cfg_params = dict(spec.get("config", {}).get("params", {}))
        self.plant = LinearPlant.nominal(params if params is not None else cfg_params or None)

    @classmethod
    def for_env(cls, env: Any, **kwargs: Any) -> Controller:
        """A controller for ``env`` (its spec and number of instances)."""
        spec = env.spec_dict if hasattr(env, "spec_dict") else env.unwrapped.spec_dict
        return cls(spec, getattr(env, "num_envs", 1), **kwargs)

    def col(self, obs: np.ndarray, name: str) -> np.ndarray:
        return np.asarray(obs, dtype=float)[:, self.names.index(name)]

    def to_action(self, te: np.ndarray) -> np.ndarray:
        lo, hi = self.limits
        a = 2.0 * (np.asarray(te, dtype=float) - lo) / (hi - lo) - 1.0
        return np.clip(a, -1.0, 1.0).astype(np.float32).reshape(-1, 1)

    def _rows(self, mask: np.ndarray | None) -> np.ndarray:
        return np.ones(self.num_envs, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)

    def reset(self, obs: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Starts the episodes of the rows of ``mask`` (all if ``None``) at observations ``obs``."""

    def torque(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions for a batch of observations (N, D) → (N, 1) float32."""
        obs = np.asarray(obs, dtype=float)
        if obs.ndim == 1:
            obs = obs[None, :]
        if obs.shape != (self.num_envs, len(self.names)):
            raise ValueError(f"obs must have shape {(self.num_envs, len(self.names))}, got {obs.shape}")
        return self.to_action(self.torque(obs))


class PassThrough(Controller):
    """Engine torque = driver demand (the do-nothing baseline)."""

    name = "PassThrough"

    def torque(self, obs: np.ndarray) -> np.ndarray:
        return self.col(obs, "demand")


@dataclass
class DiscreteSISO:
    """A continuous ``num(s)/den(s)`` discretised by Tustin at ``period`` and run on N instances
    (transposed direct form II, one state row per instance)."""

    b: np.ndarray
    a: np.ndarray
    state: np.ndarray

    @classmethod
    def tustin(cls, num: Any, den: Any, period: float, n: int) -> DiscreteSISO:
        """Substitutes ``s = (2/T)(z − 1)/(z + 1)`` into ``num/den`` (proper: deg num ≤ deg den)."""
        num = np.trim_zeros(np.atleast_1d(np.asarray(num, dtype=float)), "f")
        den = np.trim_zeros(np.atleast_1d(np.asarray(den, dtype=float)), "f")
        if len(num) > len(den):
            raise ValueError("improper transfer function: the numerator's degree exceeds the denominator's")
        order = len(den) - 1
        k = 2.0 / period

        def to_z(p: np.ndarray) -> np.ndarray:
            # Σ c_i s^i with i counted from the highest power of the padded order.
            p = np.r_[np.zeros(order + 1 - len(p)), p]
            out = np.zeros(order + 1)
            for i, c in enumerate(p):
                power = order - i
                # c·kᵖ·(z − 1)ᵖ·(z + 1)^(order − p)
                term = np.polymul(np.array([c * k**power]), np.poly([1.0] * power))
                term = np.polymul(term, np.poly([-1.0] * (order - power)))
                out = np.polyadd(out, term)
            return out

        bd, ad = to_z(num), to_z(den)
        return cls(bd / ad[0], ad / ad[0], np.zeros((n, order)))

    def dc_gain(self) -> float:
        return float(self.b.sum() / self.a.sum())

    def reset(self, mask: np.ndarray, u0: np.ndarray | float = 0.0) -> None:
        """Puts the rows of ``mask`` at the steady state for a constant input ``u0``."""
        order = self.state.shape[1]
        if order == 0:
            return
        u0 = np.broadcast_to(np.asarray(u0, dtype=float), (self.state.shape[0],))[mask]
        # Steady state of the transposed direct form II for constant input u and output y = g u.
        g = self.dc_gain() if abs(self.a.sum()) > 1e-12 else 0.0
        y = g * u0
        s = np.zeros((len(u0), order))
        for i in range(order - 1, -1, -1):
            nxt = s[:, i + 1] if i + 1 < order else 0.0
            s[:, i] = self.b[i + 1] * u0 - self.a[i + 1] * y + nxt
        self.state[mask] = s

    def step(self, u: np.ndarray) -> np.ndarray:
        y = self.b[0] * u + (self.state[:, 0] if self.state.shape[1] else 0.0)
        order = self.state.shape[1]
        for i in range(order):
            nxt = self.state[:, i + 1] if i + 1 < order else 0.0
            self.state[:, i] = self.b[i + 1] * u - self.a[i + 1] * y + nxt
        return y


class PID(Controller):
    """``demand + (Kp + Ki/s + Kd s/(τ s + 1)) e`` with ``e`` the acceleration error (TipIn,
    [m/s²]) or the speed error (SpeedTracking, [m/s]); gains tuned on the nominal plant among those
    that stay better than ``PassThrough`` on the robust variant (``python -m driveline_agents.tune``;
    SpeedTracking on ``SpeedTracking-v1``, whose demand already closes a slow speed loop through the
    driver's pedal)."""

    name = "PID"
    #: Tuned gains per family: (Kp, Ki, Kd, τ).
    GAINS = {"TipIn": (1.0, 1.0, 12.0, 0.02), "SpeedTracking": (5.0, 0.3, 2.0, 0.05)}

    def __init__(self, spec: dict[str, Any], num_envs: int, gains: tuple[float, ...] | None = None, **kw: Any) -> None:
        super().__init__(spec, num_envs, **kw)
        kp, ki, kd, tau = gains if gains is not None else self.GAINS[self.family]
        self.gains = (kp, ki, kd, tau)
        # Kp + Ki/s + Kd s/(τs+1) = ((Kp τ + Kd) s² + (Kp + Ki τ) s + Ki) / (τ s² + s)
        num = [kp * tau + kd, kp + ki * tau, ki]
        den = [tau, 1.0, 0.0]
        self.c = DiscreteSISO.tustin(num, den, self.period, self.num_envs)

    def error(self, obs: np.ndarray) -> np.ndarray:
        if self.family == "TipIn":
            return self.col(obs, "accel_ref") - self.col(obs, "accel")
        return self.col(obs, "speed_ref") - self.col(obs, "vehicle_speed")

    def reset(self, obs: np.ndarray, mask: np.ndarray | None = None) -> None:
        self.c.state[self._rows(mask)] = 0.0

    def torque(self, obs: np.ndarray) -> np.ndarray:
        return self.col(obs, "demand") + self.c.step(self.error(obs))


class _Reference:
    """Per-instance reference wheel speed: the rigid driveline's under the demand. ``kind="task"``:
    from the task's channels, TipIn the trapezoidal integral of ``accel_ref`` (the rigid response,
    which the task computes from the demand at every substep), SpeedTracking ``speed_ref / rw``;
    ``kind="rigid"``: the rigid model (``LinearPlant.rigid``) advanced under the demand held over
    each period, in either family (in SpeedTracking the driver's reference speed has corners and
    leads the vehicle, so a loop on ``speed_ref`` acts on more than the driveline's shuffle)."""

    KINDS = ("task", "rigid")

    def __init__(self, ctrl: Controller, kind: str = "task") -> None:
        if kind not in self.KINDS:
            raise ValueError(f"reference must be one of {self.KINDS}, got {kind!r}")
        self.ctrl, self.kind = ctrl, kind
        n = ctrl.num_envs
        self.omega, self.accel, self.demand = np.zeros(n), np.zeros(n), np.zeros(n)

    def reset(self, mask: np.ndarray, obs: np.ndarray) -> None:
        self.omega[mask] = self.ctrl.col(obs, "wheel_speed")[mask]
        if self.kind == "rigid":
            self.demand[mask] = self.ctrl.col(obs, "demand")[mask]
        elif self.ctrl.family == "TipIn":
            self.accel[mask] = self.ctrl.col(obs, "accel_ref")[mask]

    def step(self, obs: np.ndarray) -> np.ndarray:
        """The reference now [rad/s]."""
        c = self.ctrl
        if self.kind == "rigid":
            self.omega = c.plant.rigid.advance(self.omega, self.demand, c.period)
            self.demand = c.col(obs, "demand")
            return self.omega
        if c.family != "TipIn":
            return c.col(obs, "speed_ref") / c.plant.rw
        a = c.col(obs, "accel_ref")
        self.omega = self.omega + 0.5 * c.period * (self.accel + a) / c.plant.rw
        self.accel = a
        return self.omega


class SurgeDamping(Controller):
    """Active surge damping as in engine ECUs: the engine-speed reference of a rigid driveline under
    the demand (``tr·ω_ref``), and ``-K · washout(ωe − tr·ω_ref)`` added to the demand (the washout
    ``s/(s + ωh)`` drops slow drift between the reference and the vehicle)."""

    name = "SurgeDamping"
    #: Tuned (K [N·m per rad/s], ωh [rad/s]) per family.
    GAINS = {"TipIn": (3.0, 0.1), "SpeedTracking": (2.0, 0.5)}

    def __init__(
        self, spec: dict[str, Any], num_envs: int, gains: tuple[float, float] | None = None, **kw: Any
    ) -> None:
        super().__init__(spec, num_envs, **kw)
        self.gain, wh = gains if gains is not None else self.GAINS[self.family]
        self.gains = (self.gain, wh)
        self.ref = _Reference(self)
        self.washout = DiscreteSISO.tustin([1.0, 0.0], [1.0, wh], self.period, self.num_envs)

    def reset(self, obs: np.ndarray, mask: np.ndarray | None = None) -> None:
        m = self._rows(mask)
        self.ref.reset(m, obs)
        self.washout.state[m] = 0.0

    def torque(self, obs: np.ndarray) -> np.ndarray:
        demand = self.col(obs, "demand")
        w_ref = self.ref.step(obs)
        diff = self.col(obs, "engine_speed") - self.plant.tr * w_ref
        return demand - self.gain * self.washout.step(diff)


@dataclass(frozen=True)
class Measurement:
    """How a loop measures the wheel speed: ``"wheel_speed"`` (the channel as it is), or ``"blend"``,
    the complementary filter ``ω̂ = ωc/(s + ωc)·ωw + 1/(rw (s + ωc))·a`` of the wheel speed and the
    acceleration ``a = rw ω̇w``. The two weights sum to one on the true signal, so the loop sees ``ωw``
    without lag, while the noise is the wheel speed's below ``ωc`` and the integrated acceleration's
    above: on the robust tasks (0.05 rad/s, 0.05 m/s² per sample) the blend's noise at 30 rad/s is
    about 0.007 rad/s against 0.05, and the torque rate of a loop falls with it."""

    kind: str = "wheel_speed"
    #: Crossover ωc of the blend [rad/s] (default 3).
    omega_c: float = 3.0

    def __post_init__(self) -> None:
        if self.kind not in ("wheel_speed", "blend"):
            raise ValueError(f'measurement kind must be "wheel_speed" or "blend", got {self.kind!r}')
        if not (np.isfinite(self.omega_c) and self.omega_c > 0):
            raise ValueError(f"omega_c must be a finite frequency > 0 rad/s, got {self.omega_c!r}")

    def filters(self, rw: float) -> dict[str, tuple[list[float], list[float]]]:
        """``channel: (num, den)`` in s whose outputs sum to the measured wheel speed."""
        if self.kind == "wheel_speed":
            return {"wheel_speed": ([1.0], [1.0])}
        wc = self.omega_c
        return {"wheel_speed": ([wc], [1.0, wc]), "accel": ([1.0 / rw], [1.0, wc])}

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "omega_c": self.omega_c}

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> Measurement:
        d = d or {}
        unknown = set(d) - {"kind", "omega_c"}
        if unknown:
            raise TypeError(f"unknown measurement fields {sorted(unknown)}")
        return cls(str(d.get("kind", "wheel_speed")), float(d.get("omega_c", 3.0)))


class _Blend:
    """The ``Measurement("blend")`` filter on N instances: ``ẋ = −ωc x + ωc ωw + a/rw`` by the
    trapezoidal rule (Tustin of both weights), started at the measured speed so that no transient
    follows a reset, even mid-acceleration."""

    def __init__(self, omega_c: float, rw: float, period: float, n: int) -> None:
        h = 0.5 * omega_c * period
        self.alpha, self.beta = (1.0 - h) / (1.0 + h), 0.5 * period / (1.0 + h)
        self.omega_c, self.rw = omega_c, rw
        self.x, self.prev = np.zeros(n), np.zeros(n)

    def _input(self, w: np.ndarray, a: np.ndarray) -> np.ndarray:
        return self.omega_c * w + a / self.rw

    def reset(self, mask: np.ndarray, w: np.ndarray, a: np.ndarray) -> None:
        self.x[mask] = w[mask]
        self.prev[mask] = self._input(w, a)[mask]

    def step(self, w: np.ndarray, a: np.ndarray) -> np.ndarray:
        f = self._input(w, a)
        self.x = self.alpha * self.x + self.beta * (self.prev + f)
        self.prev = f
        return self.x


class LoopController(Controller):
    """``demand + C(s)·(F(s)·ω_ref − ω̂w)``: a designed loop on the wheel speed, ``ω_ref`` the rigid
    driveline's wheel speed under the demand (``reference``: ``"task"`` or ``"rigid"``, see
    ``_Reference``), ``ω̂w`` the ``measurement`` (default: the wheel-speed channel). ``C`` and ``F``
    are ``(num, den)`` in s."""

    name = "Loop"

    def __init__(
        self,
        spec: dict[str, Any],
        num_envs: int,
        c: tuple[Any, Any] = ([1.0], [1.0]),
        f: tuple[Any, Any] = ([1.0], [1.0]),
        name: str | None = None,
        measurement: Measurement | dict[str, Any] | None = None,
        reference: str = "task",
        **kw: Any,
    ) -> None:
        super().__init__(spec, num_envs, **kw)
        if name:
            self.name = name
        self.measurement = measurement if isinstance(measurement, Measurement) else Measurement.from_dict(measurement)
        self.c = DiscreteSISO.tustin(*c, self.period, self.num_envs)
        self.f = DiscreteSISO.tustin(*f, self.period, self.num_envs)
        self.ref = _Reference(self, reference)
        m = self.measurement
        self.blend = _Blend(m.omega_c, self.plant.rw, self.period, self.num_envs) if m.kind == "blend" else None

    @classmethod
    def from_design(cls, env: Any, design: Any, **kw: Any) -> LoopController:
        """A QFT design (``driveline_agents.qft.Design`` or its JSON dict) run in ``env``."""
        d = design if isinstance(design, dict) else design.to_dict()
        c = (d["controller"]["num"], d["controller"]["den"])
        f = (d["prefilter"]["num"], d["prefilter"]["den"])
        kw.setdefault("measurement", d.get("measurement"))
        kw.setdefault("reference", d.get("reference", "task"))
        return cls.for_env(env, c=c, f=f, name=d.get("name", "QFT"), **kw)  # type: ignore[return-value]

    def measured_speed(self, obs: np.ndarray) -> np.ndarray:
        """The wheel speed the loop closes on [rad/s]."""
        w = self.col(obs, "wheel_speed")
        return w if self.blend is None else self.blend.step(w, self.col(obs, "accel"))

    def reset(self, obs: np.ndarray, mask: np.ndarray | None = None) -> None:
        m = self._rows(mask)
        self.ref.reset(m, obs)
        task_speed = self.family != "TipIn" and self.ref.kind == "task"
        self.f.reset(m, self.ref.step(obs) if task_speed else self.col(obs, "wheel_speed"))
        self.c.state[m] = 0.0
        if self.blend is not None:
            self.blend.reset(m, self.col(obs, "wheel_speed"), self.col(obs, "accel"))

    def torque(self, obs: np.ndarray) -> np.ndarray:
        demand = self.col(obs, "demand")
        target = self.f.step(self.ref.step(obs))
        return demand + self.c.step(target - self.measured_speed(obs))


def _dare(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    return scipy.linalg.solve_discrete_are(a, b, q, r)


class LQG(Controller):
    """LQ regulation of the linearised driveline about the equilibrium of the demand, with a
    steady-state Kalman observer.

    The regulator acts on ``e = x̂ − x_ss(demand)`` with input ``v = te − demand`` and penalises the
    relative motion of the inertias (engine − transmission, transmission − coupling, coupling −
    wheel speed differences, reflected to the wheel), which is zero when the driveline moves
    rigidly, so it damps the shuffle without fighting the demanded acceleration. The observer
    (plant model driven by the applied torque) uses engine speed, wheel speed and acceleration.
    """

    name = "LQG"
    #: Tuned (weight on relative motion [(N·m)² per (rad/s)²], process noise std [N·m]) per family.
    GAINS = {"TipIn": (5.0e3, 30.0), "SpeedTracking": (1.0e3, 30.0)}

    def __init__(
        self, spec: dict[str, Any], num_envs: int, gains: tuple[float, float] | None = None, **kw: Any
    ) -> None:
        super().__init__(spec, num_envs, **kw)
        w_rel, sigma_t = gains if gains is not None else self.GAINS[self.family]
        self.gains = (w_rel, sigma_t)
        p = self.plant
        self.ad, self.bd = p.discretize(self.period)
        tr = p.tr
        rows = []
        for i, j in _RELATIVE:
            c = np.zeros(7)
            # Speeds on the engine side are reflected to the wheel side through the gear ratio.
            c[i] = 1.0 / tr if i <= 4 else 1.0
            c[j] = -(1.0 / tr if j <= 4 else 1.0)
            rows.append(c)
        crel = np.array(rows)
        q = w_rel * crel.T @ crel + 1e-6 * np.eye(7)
        pr = _dare(self.ad, self.bd[:, None], q, np.array([[1.0]]))
        bd = self.bd[:, None]
        self.k = np.linalg.solve(np.array([[1.0]]) + bd.T @ pr @ bd, bd.T @ pr @ self.ad)[0]
        # Kalman: torque disturbance through b, measurement noise of the robust tasks (floored).
        self.meas = ["engine_speed", "wheel_speed", "accel"]
        self.cm = np.array([p.output_row(m) for m in self.meas])
        qn = sigma_t**2 * np.outer(self.bd, self.bd) + 1e-8 * np.eye(7)
        rn = np.diag([1.0, 0.05, 0.05]) ** 2
        pk = _dare(self.ad.T, self.cm.T, qn, rn)
        s = self.cm @ pk @ self.cm.T + rn
        self.l = pk @ self.cm.T @ np.linalg.inv(s)  # current-estimate gain
        self.x = np.zeros((self.num_envs, 7))
        self.u_prev = np.zeros(self.num_envs)
        self.x1 = p.steady_state(1.0)

    def reset(self, obs: np.ndarray, mask: np.ndarray | None = None) -> None:
        m = self._rows(mask)
        d = self.col(obs, "demand")
        self.x[m] = self.plant.steady_state(d[m])
        # Start from the measured speeds (the linear model's equilibrium ignores drag).
        self.x[m, 3] = self.x[m, 4] = self.col(obs, "engine_speed")[m]
        self.x[m, 5] = self.x[m, WHEEL_SPEED] = self.col(obs, "wheel_speed")[m]
        self.u_prev[m] = d[m]

    def torque(self, obs: np.ndarray) -> np.ndarray:
        y = np.stack([self.col(obs, m) for m in self.meas], axis=1)
        # Predict with the torque applied last period, then correct with the measurement.
        self.x = self.x @ self.ad.T + np.outer(self.u_prev, self.bd)
        self.x += (y - self.x @ self.cm.T) @ self.l.T
        d = self.col(obs, "demand")
        e = self.x - np.outer(d, self.x1)
        te = np.clip(d - e @ self.k, *self.limits)
        self.u_prev = te
        return te


#: Every controller class by name.
CONTROLLERS: dict[str, type[Controller]] = {c.name: c for c in (PassThrough, PID, SurgeDamping, LQG)}
