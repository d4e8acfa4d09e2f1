"""Quantitative feedback theory (Horowitz) for the driveline: plant sets, specifications, bounds on the
Nichols chart, automatic loop shaping, a prefilter, validation, plots and JSON designs.

Conventions. A plant set holds, per design frequency ω, the complex responses of every plant (the
template) and of the nominal plant. For a controller ``C`` the nominal loop is ``L0 = P0 C``; a plant
``Pi`` gives ``Li = L0 · Pi/P0``. A *bound* at ω is the set of nominal-loop values ``L0(jω)`` (phase
[deg] × magnitude [dB] on the Nichols chart) for which some specification fails for some plant.
Specifications (magnitudes, not dB, as functions of ω [rad/s]):

- ``RobustStability(mu)``: ``|Li/(1+Li)| ≤ mu`` (mu = 1.3: about 46° phase and 4.4 dB gain margin);
- ``Tracking(upper, lower)``: ``max_i |Ti| / min_i |Ti| ≤ upper(ω)/lower(ω)`` (the template's spread
  through the loop fits in the band; the prefilter places the nominal inside it);
- ``OutputDisturbance(bound)``: ``|1/(1+Li)| ≤ bound(ω)``;
- ``InputDisturbance(bound)``: ``|Pi/(1+Li)| ≤ bound(ω)``;
- ``ControlEffort(bound)``: ``|C/(1+Li)| ≤ bound(ω)``;
- ``NoiseRate(noise, budget)``: ``|C/(1+Li)|·N(ω)·2 sin(ωT/2)/T ≤ budget``: the torque rate that the
  sensor noise ``N(ω)`` (per-sample std through the loop's measurement filter) causes, at every
  frequency up to Nyquist, so that its RMS (the mean of the square over 0…π/T) stays within the budget.

``python -m driveline_agents.qft design --task TipIn-v0 [--compensator]`` designs the driveline loop
(engine torque → wheel speed, on the wheel-speed error against the rigid reference model, see
``controllers.LoopController``) and writes the design JSON and Nichols/closed-loop PNGs. A robust task
(``TipInRobust-v0``, ...) designs over its own uncertainty family (``PlantSet.robust``: parameter
factors, delay, actuator lag, compensator cap) with the noise specification, and validates against
PassThrough and PID. ``python -m driveline_agents.qft binding --out results`` compares the plant and
plant + compensator designs at the tightest shuffle-damping bound the plant alone still meets.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize

from driveline_agents import cli
from driveline_agents.controllers import Measurement
from driveline_agents.plant import LinearPlant

Bound = Callable[[float], float]


class DesignError(ValueError):
    """No design meets the specifications asked for."""


#: Defaults of the robust designs (issue 43), quoted by the docstrings below.
#: RMS torque rate [N·m/s] the sensor noise may cause (PassThrough's own is ~96 on the robust tasks).
NOISE_RATE_BUDGET = 150.0
#: Randomised parameter sets of the robust family's identified templates (plus the nominal one).
ROBUST_SAMPLES = 12
#: Shuffle-damping bound γ of the robust designs, ``|Pi/(1+Li)| ≤ γ |P_rigid|``, per (task family,
#: compensator): about the tightest each template set admits (``python -m driveline_agents.qft
#: binding``: 4.5 without, 3.5 with the compensator). SpeedTracking's pedal-filtered driver excites
#: the shuffle less and its PassThrough's torque rate is 36 N·m/s: behind the compensator, 3.5 gave
#: the reward of 4.5 (−15.1 against −15.3 on SpeedTrackingRobust-v1) at 111 N·m/s against 60.
ROBUST_DAMPING = {
    ("TipIn", False): 4.5,
    ("TipIn", True): 3.5,
    ("SpeedTracking", False): 4.5,
    ("SpeedTracking", True): 4.5,
}
#: The robust designs' measurement: the wheel speed blended with the acceleration above 3 rad/s.
ROBUST_MEASUREMENT = Measurement("blend", 3.0)
#: The robust designs' reference per family: TipIn's rigid response from the task (``accel_ref``);
#: in SpeedTracking the rigid model under the demand, not the driver's ``speed_ref``, whose corners
#: a loop with this much gain at the shuffle band turns into torque rate (SpeedTrackingRobust-v1:
#: 152 N·m/s on ``speed_ref`` against 82 on the rigid reference; PassThrough 36).
ROBUST_REFERENCE = {"TipIn": "task", "SpeedTracking": "rigid"}
#: Identification inputs of the robust family, (amplitude [N·m], ζ, ωn [rad/s]): the tasks' pedal
#: transitions, ζ ∈ [0.5912, 1.2], ωn ∈ [2.6667, 3.3832] (the paper's) and, for a third of them, up to 20.
ROBUST_INPUTS = tuple(
    (a, z, wn) for a in (100.0, 250.0, 400.0) for z in (0.5912, 1.2) for wn in (2.6667, 3.3832, 10.0, 20.0)
)
#: Design frequencies [rad/s] of the robust family: the paper's, and more across the band over which
#: the family's shuffle frequency moves (about 8.5–13 rad/s) and up to the lag's corner and beyond.
ROBUST_FREQUENCIES = (0.5, 1.0, 2.0, 3.5, 5.0, 7.0, 8.5, 10.0, 11.0, 12.0, 13.5, 15.0, 18.0, 20.0, 25.0, 30.0)
#: An input identifies the plant at ω where its pedal filter's gain is at least this (−20 dB).
EXCITATION_FLOOR = 0.1
#: Highest frequency [rad/s] at which identified templates describe the loop: the top of the family's
#: shuffle band. Above it a transition's identified "response" is the skirt of the ringing that
#: the lash crossing starts (5–16 dB above every linear plant of the family, at any phase), while
#: the loop's own signals there meet the plant in contact (its linear twin) or in the gap (nothing).
IDENTIFIED_TOP = 13.5
#: Frequency [rad/s] at which the controller's gain counts as its high-frequency gain.
HF_GAIN_FREQ = 100.0
#: Frequencies [rad/s] beyond the templates at which robust stability is checked on the nominal loop.
HF_FREQS = (30.0, 50.0, 100.0, 200.0)


def _const(v: float) -> Bound:
    return lambda w: v


def tustin_warp(omegas: Any, period: float) -> np.ndarray:
    """The continuous frequency ``(2/T) tan(ωT/2)`` at which a Tustin-discretised filter responds as
    its continuous original does at ``ω`` (capped just below the Nyquist frequency)."""
    w = np.minimum(np.asarray(omegas, dtype=float), 0.9999 * np.pi / period)
    return 2.0 / period * np.tan(0.5 * w * period)


#: Linear-twin parameters that stand for the nonlinear plant's in contact: a factor on the plant's
#: second-stage clutch or lash stiffness (M2cl, M2bl) is one on the twin's (Kcl, Kbl).
TWIN_PARAMETERS = {"M2cl": "Kcl", "M2bl": "Kbl"}


def _with_twin(factors: dict[str, Any]) -> dict[str, Any]:
    """Parameter factors (or ranges) with their linear-twin counterparts added."""
    return {**factors, **{TWIN_PARAMETERS[k]: v for k, v in factors.items() if k in TWIN_PARAMETERS}}


def is_robust(task: str) -> bool:
    """Whether ``task`` randomises the plant or adds delay, lag or sensor noise (a robust variant)."""
    from driveline_env import task_spec_dict

    cfg = task_spec_dict(task)["config"]
    noise = cfg.get("noise", {})
    return bool(cfg["randomize"]) or cfg["delay_steps"] > 0 or cfg["lag_tau"] > 0 or any(v > 0 for v in noise.values())


def _run_open_loop(opts: dict[str, Any], actions: np.ndarray, field: str) -> np.ndarray:
    """Steps a TipIn batch (its scenario holds the demand at zero, from rest; whatever the task's
    family, the plant is the same) with ``actions`` (instances × steps) and returns the info
    ``field`` after every step, the value at rest first."""
    import warnings

    from driveline_env import DrivelineVectorEnv

    n, steps = actions.shape
    venv = DrivelineVectorEnv("TipIn-v0", n, threads=1, info_fields=[field], **opts)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            venv.reset(seed=0)
            out = np.zeros((n, steps + 1))
            for k in range(steps):
                out[:, k + 1] = venv.step(actions[:, k : k + 1])[4][field]
    finally:
        venv.close()
    return out


def environment_templates(
    task: str,
    freqs: Sequence[float],
    inputs: Sequence[tuple[float, float, float]],
    factors: Sequence[dict[str, float]],
    compensator: bool = False,
    fs: float = 50.0,
    samples: int = 1000,
    period: float = 0.001,
) -> np.ndarray:
    """Identified responses command → wheel speed of ``task``'s plant for every parameter-factor set
    of ``factors``, with or without ``task``'s own compensator, in the environment: open loop from
    rest without delay, lag or noise, for every input ``(amplitude, ζ, ωn)`` of
    ``ident.paper_inputs``'s kind (the profile from ``driveline_env.simulate``, held for each
    ``period`` [s]). The compensator is a series element that sees only its command: it runs once,
    configured as in the task (ωb capped at 1/lag_tau, the gap it inverts chosen by the task from
    its ranges), and the torque it applies drives each randomised plant. Command and true wheel
    speed are sampled at ``fs`` for ``samples`` samples (20 s: the responses have settled, and they
    agree with ``ident``'s 50 s records to 0.3 %); the response is ``ident.frf``'s (the half-period
    hold removed). Rows: factor sets (slowest), then inputs."""
    import driveline_env
    from driveline_env import ident, task_spec_dict

    cfg = task_spec_dict(task)["config"]
    every = round(1.0 / (fs * period))
    steps = (samples - 1) * every
    duration = steps * period
    profiles = np.array(
        [
            driveline_env.simulate(a, filter=(zeta, wn), duration=duration, rate=1.0 / period)["command"]
            for a, zeta, wn in inputs
        ]
    )[:, : steps + 1]
    lo, hi = ident.TORQUE_LIMITS
    to_action = lambda te: (2.0 * (np.clip(te, lo, hi) - lo) / (hi - lo) - 1.0).astype(np.float32)  # noqa: E731
    actions = to_action(profiles)[:, :steps]
    base = {
        "params": cfg["params"],
        "control_period": period,
        "substep": period,
        "episode_seconds": duration + 1.0,
        "noise": 0.0,
        "delay_steps": 0,
        "lag_tau": 0.0,
        "scenario": {"t0": 0.0, "t1": 0.0, "onset": 0.0, "zeta": 1.0, "omega_n": 1.0},
    }
    drive = actions
    if compensator:
        wb = min(cfg["omega_b"], 1.0 / cfg["lag_tau"]) if cfg["lag_tau"] > 0 else cfg["omega_b"]
        opts = {**base, "compensator": True, "omega_b": wb, "randomize": cfg["randomize"]}
        # The torque applied over period k is the one acting at its end (one substep per period).
        drive = to_action(_run_open_loop(opts, actions, "engine_torque")[:, 1:])
    u = lo + (actions.astype(float) + 1.0) * 0.5 * (hi - lo)
    u = np.c_[u, u[:, -1:]]
    rw = float(cfg["params"]["rw"])
    w = np.asarray(freqs, dtype=float)
    hold = np.exp(0.5j * w * period)
    out = []
    for f in factors:
        opts = {**base, "randomize": {k: [v, v] for k, v in f.items()}}
        y = _run_open_loop(opts, drive, "vehicle_speed") / rw
        out += [ident.frf(u[i, ::every], y[i, ::every], fs, w) * hold for i in range(len(inputs))]
    return np.array(out)


# ---------------------------------------------------------------------------------------------
# Plant sets


@dataclass
class PlantSet:
    """Template points ``points[i, k]`` of plant ``i`` at ``freqs[k]``, the nominal responses and, for
    stability and high-frequency checks, the nominal transfer function ``(num, den)``."""

    freqs: np.ndarray
    points: np.ndarray
    nominal: np.ndarray
    nominal_tf: tuple[np.ndarray, np.ndarray]
    label: str = ""
    #: Loop delay [s] included in every response (digital control: computation plus hold).
    delay: float = 0.0
    #: Control period [s] of a digital loop, or None (continuous): with a period the checks run the
    #: Tustin-discretised controller, as ``LoopController`` does, up to the Nyquist frequency.
    period: float | None = None
    #: How the set was built (``PlantSet.robust``'s arguments), so that a design can rebuild it.
    recipe: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.freqs = np.asarray(self.freqs, dtype=float)
        self.points = np.atleast_2d(np.asarray(self.points, dtype=complex))
        self.nominal = np.asarray(self.nominal, dtype=complex)
        if self.points.shape[1] != len(self.freqs) or self.nominal.shape != self.freqs.shape:
            raise ValueError("points must be (plants, freqs) and nominal (freqs,)")

    @classmethod
    def from_transfer_functions(
        cls, tfs: Sequence[tuple[Any, Any]], freqs: Sequence[float], nominal: int = 0, label: str = ""
    ) -> PlantSet:
        """A set of rational plants ``(num, den)``; plant ``nominal`` is the nominal one."""
        w = np.asarray(freqs, dtype=float)
        pts = np.array([np.polyval(n, 1j * w) / np.polyval(d, 1j * w) for n, d in tfs])
        num, den = (np.atleast_1d(np.asarray(x, dtype=float)) for x in tfs[nominal])
        return cls(w, pts, pts[nominal], (num, den), label)

    @classmethod
    def driveline(
        cls,
        compensator: bool = False,
        freqs: Sequence[float] | None = None,
        source: str = "both",
        levels: int = 3,
        params: dict[str, float] | None = None,
        period: float = 0.01,
    ) -> PlantSet:
        """Engine torque → wheel speed of the driveline: the identified templates of the nonlinear
        plant (behind the compensator if asked) over the paper's inputs, the parametric templates of
        the linear twin over the robust ranges, or both; nominal: the linear twin. The loop runs at
        the control ``period`` and acts one period after it measures, so every response carries a
        delay of 1.5 periods (the measurement-to-action period plus half a hold)."""
        from driveline_env import ident

        w = np.asarray(ident.DESIGN_FREQUENCIES if freqs is None else freqs, dtype=float)
        plant = LinearPlant.nominal(params)
        t = ident.templates(w, source=source, params=params, levels=levels)
        pts = t.compensated if compensator else t.plant
        label = f"driveline {'plant + compensator' if compensator else 'plant'} ({source})"
        tau = 1.5 * period
        lag = np.exp(-1j * w * tau)
        return cls(w, pts * lag, plant.frequency_response(w) * lag, plant.transfer_function("wheel_speed"), label, tau)

    @classmethod
    def robust(
        cls,
        task: str = "TipInRobust-v0",
        compensator: bool = False,
        freqs: Sequence[float] | None = None,
        samples: int = ROBUST_SAMPLES,
        levels: int = 3,
        seed: int = 0,
    ) -> PlantSet:
        """Engine torque → wheel speed over a robust task's own uncertainty family, read from the
        task's configuration (so that the design holds where it is scored):

        - parametric templates of the linear twin over the task's ``randomize`` factor ranges,
          ``levels`` per factor (the twin has no lash: alpha_bl leaves it unchanged, duplicates are
          dropped; M2cl moves its clutch stiffness Kcl, ``TWIN_PARAMETERS``);
        - identified templates of the nonlinear plant for the nominal and ``samples`` parameter sets
          of uniform random factors (``seed``), alpha_bl and M2cl included, over ``ROBUST_INPUTS``
          (the tasks' pedal transitions, slow and fast). At a frequency that an input does not
          excite (its pedal filter below ``EXCITATION_FLOOR`` there) the "response" is the lash's
          ringing under slower content, not a transfer property (a slow input puts the paper
          set's points at 18 rad/s 14–29 dB above the linear twin, at any phase; an ωn = 20 rad/s
          input 2–9 dB), and above ``IDENTIFIED_TOP`` (the top of the shuffle band) it is the
          ringing's skirt: there the point is that parameter set's linear twin instead. Behind the
          compensator they are identified in the task's environment, where the nominal inverse
          (ωb capped at 1/lag_tau) drives the randomised plant as in the task
          (``ident.identified_templates`` would match the inverse to each plant);
        - in every response the loop delay, ``delay_steps + 1.5`` periods (the 1.5 of the sampled
          loop, as in ``driveline``, plus the task's delay; measured in the environment, a command
          acts ``delay_steps + 0.5`` periods after the measurement it answers, so one period is
          margin), and the lag ``1/(lag_tau s + 1)``.

        The nominal: the linear twin with the same delay and lag."""
        from driveline_env import ident, task_spec_dict

        cfg = task_spec_dict(task)["config"]
        ranges = {k: (float(lo), float(hi)) for k, (lo, hi) in cfg["randomize"].items()}
        w = np.asarray(ROBUST_FREQUENCIES if freqs is None else freqs, dtype=float)
        rng = np.random.default_rng(seed)
        factors = [{}] + [{k: float(rng.uniform(lo, hi)) for k, (lo, hi) in ranges.items()} for _ in range(samples)]
        base = dict(cfg["params"])
        sets = [{**base, **{k: base[k] * v for k, v in _with_twin(f).items()}} for f in factors]
        inputs = list(ROBUST_INPUTS)
        excited = np.array([[second_order(wn, z)(x) >= EXCITATION_FLOOR for x in w] for _, z, wn in inputs])
        excited &= w[None, :] <= IDENTIFIED_TOP
        if compensator:
            found = environment_templates(task, w, inputs, factors, compensator=True).reshape(
                len(sets), len(inputs), -1
            )
        else:
            found = np.array([ident.identified_templates(w, inputs, params=p) for p in sets])
        twins = np.array([LinearPlant.nominal(p).frequency_response(w) for p in sets])
        ident_pts = np.where(excited[None], found, twins[:, None, :]).reshape(-1, len(w))
        par = ident.parametric_templates(w, _with_twin(ranges), levels, base)
        par = par[np.unique(np.round(par.view(float), 12), axis=0, return_index=True)[1]]
        period, lag_tau = float(cfg["control_period"]), float(cfg["lag_tau"])
        tau = (int(cfg["delay_steps"]) + 1.5) * period
        lag = np.exp(-1j * w * tau) / (1j * w * lag_tau + 1.0)
        plant = LinearPlant.nominal(base)
        num, den = plant.transfer_function("wheel_speed")
        recipe = {
            "task": task,
            "compensator": compensator,
            "samples": samples,
            "levels": levels,
            "seed": seed,
            "freqs": [float(x) for x in w],
            "ranges": {k: list(v) for k, v in _with_twin(ranges).items()},
            "lag_tau": lag_tau,
            "identified": len(sets) * len(inputs),
        }
        label = f"{task} family: {'plant + compensator' if compensator else 'plant'} ({len(sets)} identified sets)"
        pts = np.vstack([ident_pts, par]) * lag
        nominal = plant.frequency_response(w) * lag
        return cls(w, pts, nominal, (num, np.polymul(den, [lag_tau, 1.0])), label, tau, period, recipe)

    def controller_at(self, ctrl: LoopShape, omegas: Any) -> np.ndarray:
        """The controller's response as the loop runs it: ``C(jω)``, or for a digital loop its Tustin
        discretisation, ``C(j (2/T) tan(ωT/2))``."""
        w = np.asarray(omegas, dtype=float)
        return ctrl.at(w if self.period is None else tustin_warp(w, self.period))

    def nichols(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Template ``k`` on the Nichols chart: (phase [deg] unwrapped around the template's circular
        mean and put in (−360°, 0°], magnitude [dB])."""
        p = self.points[:, k]
        mean = np.angle(np.mean(p / np.abs(p)), deg=True)
        mean = mean - 360.0 if mean > 0 else mean
        ph = np.angle(p, deg=True)
        ph -= 360.0 * np.round((ph - mean) / 360.0)
        return ph, 20 * np.log10(np.abs(p))

    def nominal_at(self, omegas: np.ndarray) -> np.ndarray:
        """The nominal response (with the loop delay) at any frequencies."""
        num, den = self.nominal_tf
        w = np.asarray(omegas, dtype=float)
        return np.polyval(num, 1j * w) / np.polyval(den, 1j * w) * np.exp(-1j * w * self.delay)

    def nominal_rational(self) -> tuple[np.ndarray, np.ndarray]:
        """The nominal transfer function with the delay as a second-order Padé approximant."""
        num, den = self.nominal_tf
        if self.delay <= 0:
            return num, den
        t = self.delay
        pn, pd = np.array([t * t / 12, -t / 2, 1.0]), np.array([t * t / 12, t / 2, 1.0])
        return np.polymul(num, pn), np.polymul(den, pd)


# ---------------------------------------------------------------------------------------------
# Specifications


def worst(kind: str, loop: np.ndarray, plant: np.ndarray, ctrl: Any, axis: int = 0) -> np.ndarray:
    """The worst closed-loop magnitude of a specification ``kind`` over the plants along ``axis``
    (loops ``L``, plants ``P`` and controller ``C`` broadcast together)."""
    one = 1.0 + loop
    if kind == "robust_stability":
        return np.max(np.abs(loop / one), axis=axis)
    if kind == "output_disturbance":
        return np.max(np.abs(1.0 / one), axis=axis)
    if kind == "input_disturbance":
        return np.max(np.abs(plant / one), axis=axis)
    if kind in ("control_effort", "noise_rate"):
        return np.max(np.abs(ctrl / one), axis=axis)
    if kind == "tracking":
        t = np.abs(loop / one)
        return np.max(t, axis=axis) / np.min(t, axis=axis)
    raise ValueError(f"unknown specification {kind!r}")


@dataclass
class Spec:
    """One QFT specification; ``value(L, P, C)`` is the worst closed-loop magnitude over the plants
    (arrays over plants at one frequency) and ``limit(ω)`` its bound."""

    kind: str
    limit: Bound
    description: str = ""

    def value(self, loop: np.ndarray, plant: np.ndarray, ctrl: complex) -> float:
        return float(worst(self.kind, np.asarray(loop), np.asarray(plant), ctrl))

    def limits(self, omegas: Any) -> np.ndarray:
        """``limit(ω)`` at each of ``omegas``."""
        return np.array([self.limit(float(w)) for w in np.atleast_1d(omegas)])

    def margin_db(self, w: float, loop: np.ndarray, plant: np.ndarray, ctrl: complex) -> float:
        """``20 log10(limit / value)``: positive when the specification is met."""
        return float(20.0 * np.log10(self.limit(w) / max(self.value(loop, plant, ctrl), 1e-300)))


def RobustStability(mu: float = 1.3) -> Spec:  # noqa: N802 (specification constructors read as types)
    return Spec("robust_stability", _const(mu), f"|L/(1+L)| <= {mu}")


def OutputDisturbance(bound: Bound) -> Spec:  # noqa: N802
    return Spec("output_disturbance", bound, "|1/(1+L)| <= bound(w)")


def InputDisturbance(bound: Bound) -> Spec:  # noqa: N802
    return Spec("input_disturbance", bound, "|P/(1+L)| <= bound(w)")


def ControlEffort(bound: Bound) -> Spec:  # noqa: N802
    return Spec("control_effort", bound, "|C/(1+L)| <= bound(w)")


@dataclass(frozen=True)
class SensorNoise:
    """White sensor noise on the loop's measured channels (``std`` per control-period sample, in the
    channels' units) as the loop sees it: through the ``measurement`` filters, Tustin-discretised at
    ``period`` [s] as ``LoopController`` runs them."""

    std: dict[str, float]
    measurement: Measurement
    rw: float
    period: float

    @classmethod
    def of_task(cls, task: str, measurement: Measurement) -> SensorNoise:
        """The noise of ``task``'s configuration (the environment is its one source)."""
        from driveline_env import task_spec_dict

        cfg = task_spec_dict(task)["config"]
        std = {k: float(v) for k, v in cfg.get("noise", {}).items()}
        return cls(std, measurement, float(cfg["params"]["rw"]), float(cfg["control_period"]))

    def amplitude(self, omegas: Any) -> np.ndarray:
        """``N(ω)`` [rad/s]: the std per sample of white noise that has, at ``ω``, the spectral
        density of the measured wheel speed's noise."""
        s = 1j * tustin_warp(omegas, self.period)
        var = 0.0
        for ch, (num, den) in self.measurement.filters(self.rw).items():
            var = var + (self.std.get(ch, 0.0) * np.abs(np.polyval(num, s) / np.polyval(den, s))) ** 2
        return np.sqrt(var) * np.ones_like(s.real)

    def rate_density(self, omegas: Any) -> np.ndarray:
        """``N(ω)·2 sin(ωT/2)/T``: the torque rate [N·m/s] per unit ``|C/(1+L)|`` at ``ω``."""
        w = np.asarray(omegas, dtype=float)
        return self.amplitude(w) * 2.0 * np.sin(0.5 * w * self.period) / self.period

    def rms_rate(self, closed: Callable[[np.ndarray], np.ndarray], points: int = 4000) -> float:
        """RMS torque rate [N·m/s] of the noise through ``|C/(1+L)|`` (``closed(ω)``): the root of
        the mean of ``(|C/(1+L)| N 2 sin(ωT/2)/T)²`` over 0 … π/T (Parseval, white noise)."""
        w = (np.arange(points) + 0.5) * (np.pi / self.period / points)
        return float(np.sqrt(np.mean((np.abs(closed(w)) * self.rate_density(w)) ** 2)))


def NoiseRate(noise: SensorNoise, budget: float = NOISE_RATE_BUDGET) -> Spec:  # noqa: N802
    """``|C/(1+L)| ≤ budget / (N(ω) 2 sin(ωT/2)/T)``: the noise's torque-rate density stays within
    ``budget`` [N·m/s] at every frequency, so its RMS over 0 … π/T does too (checked on the
    templates and, by ``check``, on the nominal loop up to Nyquist)."""
    return Spec(
        "noise_rate",
        lambda w: float(budget / max(float(noise.rate_density(np.array([w]))[0]), 1e-300)),
        f"|C/(1+L)| N(w) 2 sin(wT/2)/T <= {budget:g} N*m/s (sensor noise through {noise.measurement.kind})",
    )


@dataclass
class TrackingBand:
    """Closed-loop tracking band: ``lower(ω) ≤ |F T| ≤ upper(ω)`` (magnitudes)."""

    upper: Bound
    lower: Bound

    def spec(self) -> Spec:
        return Spec("tracking", lambda w: self.upper(w) / self.lower(w), "max|T|/min|T| <= upper/lower")


def second_order(wn: float, zeta: float) -> Bound:
    """``|ωn²/(s² + 2ζωn s + ωn²)|`` as a bound function."""
    return lambda w: float(abs(wn**2 / ((1j * w) ** 2 + 2 * zeta * wn * 1j * w + wn**2)))


# ---------------------------------------------------------------------------------------------
# Bounds on the Nichols chart


@dataclass
class Bounds:
    """Forbidden nominal-loop regions per frequency on a phase × magnitude grid."""

    freqs: np.ndarray
    phases: np.ndarray
    gains_db: np.ndarray
    forbidden: dict[str, np.ndarray]  # spec kind -> (freqs, phases, gains) bool

    def intersection(self) -> np.ndarray:
        """Forbidden by any specification: (freqs, phases, gains)."""
        return np.logical_or.reduce(list(self.forbidden.values()))

    def lowest_allowed_db(self, k: int) -> np.ndarray:
        """Per phase: the least loop magnitude above which every grid point is allowed (the usual
        single-valued lower bound; NaN where none is)."""
        f = self.intersection()[k]
        out = np.full(len(self.phases), np.nan)
        for j in range(len(self.phases)):
            bad = np.nonzero(f[j])[0]
            if len(bad) == 0:
                out[j] = self.gains_db[0]
            elif bad[-1] + 1 < len(self.gains_db):
                out[j] = self.gains_db[bad[-1] + 1]
        return out


def compute_bounds(
    plants: PlantSet,
    specs: Sequence[Spec],
    phases: np.ndarray | None = None,
    gains_db: np.ndarray | None = None,
) -> Bounds:
    """Bounds of every specification at every design frequency on a grid (default: phase −360° to 0°
    in 2° steps, magnitude −60 to +60 dB in 0.5 dB steps). The control-effort and noise bounds need
    the controller's magnitude, which for a grid point is ``|L0| / |P0|``."""
    ph = np.arange(-360.0, 0.1, 2.0) if phases is None else np.asarray(phases, dtype=float)
    g = np.arange(-60.0, 60.01, 0.5) if gains_db is None else np.asarray(gains_db, dtype=float)
    l0 = 10 ** (g[None, :] / 20) * np.exp(1j * np.deg2rad(ph[:, None]))  # (phases, gains)
    out: dict[str, np.ndarray] = {}
    for spec in specs:
        mask = np.zeros((len(plants.freqs), len(ph), len(g)), dtype=bool)
        for k, w in enumerate(plants.freqs):
            ratio = plants.points[:, k] / plants.nominal[k]  # (plants,)
            loops = l0[..., None] * ratio  # (phases, gains, plants)
            ctrl = l0[..., None] / plants.nominal[k]
            mask[k] = worst(spec.kind, loops, plants.points[:, k], ctrl, axis=-1) > spec.limit(w)
        out[spec.kind] = mask
    return Bounds(plants.freqs, ph, g, out)


# ---------------------------------------------------------------------------------------------
# Controllers (loop shaping)


def _factor(kind: str, p: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Unity-DC-gain factors: real zero/pole at ω, lead/lag (zero ω, pole ω·ratio), complex
    zero/pole pair (ω, ζ), notch (ω, ζ zero, ζ pole)."""
    if kind == "real_zero":
        return np.array([1 / p[0], 1.0]), np.array([1.0])
    if kind == "real_pole":
        return np.array([1.0]), np.array([1 / p[0], 1.0])
    if kind == "lead":
        return np.array([1 / p[0], 1.0]), np.array([1 / (p[0] * p[1]), 1.0])
    if kind == "complex_zero":
        return np.array([1 / p[0] ** 2, 2 * p[1] / p[0], 1.0]), np.array([1.0])
    if kind == "complex_pole":
        return np.array([1.0]), np.array([1 / p[0] ** 2, 2 * p[1] / p[0], 1.0])
    if kind == "notch":
        return np.array([1 / p[0] ** 2, 2 * p[1] / p[0], 1.0]), np.array([1 / p[0] ** 2, 2 * p[2] / p[0], 1.0])
    raise ValueError(f"unknown element {kind!r}")


@dataclass
class LoopShape:
    """``C(s) = gain · s^-integrators · Π factors``; ``elements`` are ``(kind, params)``."""

    gain: float
    integrators: int = 0
    elements: list[tuple[str, list[float]]] = field(default_factory=list)

    def tf(self) -> tuple[np.ndarray, np.ndarray]:
        num, den = np.array([self.gain]), np.array([1.0])
        for kind, p in self.elements:
            n, d = _factor(kind, p)
            num, den = np.polymul(num, n), np.polymul(den, d)
        if self.integrators:
            den = np.polymul(den, np.r_[1.0, np.zeros(self.integrators)])
        return num, den

    def at(self, omegas: np.ndarray) -> np.ndarray:
        num, den = self.tf()
        s = 1j * np.asarray(omegas, dtype=float)
        return np.polyval(num, s) / np.polyval(den, s)

    def to_dict(self) -> dict[str, Any]:
        return {
            "gain": self.gain,
            "integrators": self.integrators,
            "elements": [[k, list(p)] for k, p in self.elements],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LoopShape:
        return cls(float(d["gain"]), int(d["integrators"]), [(k, [float(v) for v in p]) for k, p in d["elements"]])


def closed_loop_poles(plant_tf: tuple[np.ndarray, np.ndarray], ctrl: LoopShape) -> np.ndarray:
    """Roots of ``den_P den_C + num_P num_C``."""
    (np_, dp), (nc, dc) = plant_tf, ctrl.tf()
    return np.roots(np.polyadd(np.polymul(dp, dc), np.polymul(np_, nc)))


def is_stable(plant_tf: tuple[np.ndarray, np.ndarray], ctrl: LoopShape) -> bool:
    return bool(np.all(closed_loop_poles(plant_tf, ctrl).real < 0))


#: Controller templates the optimiser tunes: (elements with initial parameters) in log space.
#: Around the shuffle mode a wheel-speed loop needs up to +180° of phase (the wheel sits across the
#: shaft compliance from the engine): a complex zero pair gives it, a complex pole pair rolls it off.
STRUCTURE = [("complex_zero", [2.0, 0.7]), ("complex_pole", [60.0, 0.7]), ("lead", [5.0, 2.0])]


#: Ranges the optimiser keeps the element parameters in (frequencies [rad/s], damping ratios, lead
#: ratios): beyond them a "controller" is an artefact of the sampled design frequencies (such as an
#: undamped pole between two of them).
PARAM_RANGES = {"freq": (0.01, 2000.0), "zeta": (0.05, 10.0), "ratio": (0.02, 200.0)}
_ROLES = {
    "real_zero": ("freq",),
    "real_pole": ("freq",),
    "lead": ("freq", "ratio"),
    "complex_zero": ("freq", "zeta"),
    "complex_pole": ("freq", "zeta"),
    "notch": ("freq", "zeta", "zeta"),
}


def _pack(shape: LoopShape) -> np.ndarray:
    return np.log(np.r_[shape.gain, [v for _, p in shape.elements for v in p]])


def _log_ranges(template: LoopShape) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of the packed (log) parameters: the gain within e^±12."""
    rng = [(-12.0, 12.0)] + [tuple(np.log(PARAM_RANGES[r])) for k, _ in template.elements for r in _ROLES[k]]
    lo, hi = np.array(rng).T
    return lo, hi


def _unpack(x: np.ndarray, template: LoopShape) -> LoopShape:
    v = np.exp(x)
    els, i = [], 1
    for kind, p in template.elements:
        els.append((kind, list(v[i : i + len(p)])))
        i += len(p)
    return LoopShape(float(v[0]), template.integrators, els)


@dataclass
class Check:
    """Margins [dB] of every specification at every frequency for a controller over the set."""

    freqs: np.ndarray
    margins: dict[str, np.ndarray]
    stable: bool

    @property
    def met(self) -> bool:
        return self.stable and all(bool(np.all(m >= -1e-9)) for m in self.margins.values())

    def worst(self) -> dict[str, float]:
        return {k: float(np.min(m)) for k, m in self.margins.items()}


class Checker:
    """``check`` for many controllers on one plant set: the limits, the nominal loop's dense grid and
    the plants are prepared once (the loop-shaping optimiser calls it thousands of times)."""

    def __init__(self, plants: PlantSet, specs: Sequence[Spec], extra_freqs: Sequence[float] = ()) -> None:
        self.plants, self.specs = plants, list(specs)
        self.limits = {s.kind: s.limits(plants.freqs) for s in self.specs}
        self.hf = np.asarray(extra_freqs, dtype=float)
        # The nominal loop between and beyond the design frequencies (the templates are sampled):
        # to 300 rad/s, or to just below Nyquist for a digital loop.
        top = 300.0 if plants.period is None else 0.98 * np.pi / plants.period
        self.dense = np.geomspace(0.1, top, 160)
        self.p_hf, self.p_dense = plants.nominal_at(self.hf), plants.nominal_at(self.dense)
        self.rs = next((s for s in self.specs if s.kind == "robust_stability"), None)
        self.noise = next((s for s in self.specs if s.kind == "noise_rate"), None)
        self.noise_dense = self.noise.limits(self.dense) if self.noise is not None else None
        if self.rs is not None:
            self.rs_hf, self.rs_dense = self.rs.limits(self.hf), self.rs.limits(self.dense)
        self.stable_tf = plants.nominal_rational()

    def __call__(self, ctrl: LoopShape) -> Check:
        p = self.plants
        c = p.controller_at(ctrl, p.freqs)
        loops = p.points * c
        margins = {
            s.kind: 20.0 * np.log10(self.limits[s.kind] / np.maximum(worst(s.kind, loops, p.points, c), 1e-300))
            for s in self.specs
        }
        if len(self.hf):
            if self.rs is not None:
                lh = self.p_hf * p.controller_at(ctrl, self.hf)
                margins["robust_stability_hf"] = 20.0 * np.log10(self.rs_hf / np.abs(lh / (1.0 + lh)))
            cd = p.controller_at(ctrl, self.dense)
            l0 = self.p_dense * cd
            if self.rs is not None:
                margins["robust_stability_nominal"] = 20.0 * np.log10(self.rs_dense / np.abs(l0 / (1.0 + l0)))
            if self.noise_dense is not None:
                margins["noise_rate_nominal"] = 20.0 * np.log10(self.noise_dense / np.abs(cd / (1.0 + l0)))
        return Check(p.freqs, margins, is_stable(self.stable_tf, ctrl))


def check(plants: PlantSet, specs: Sequence[Spec], ctrl: LoopShape, extra_freqs: Sequence[float] = ()) -> Check:
    """Evaluates every specification exactly (not on the grid) at the design frequencies, and, on the
    nominal loop, robust stability at ``extra_freqs`` (beyond the templates) and robust stability and
    the noise rate on a dense grid (when ``extra_freqs`` are given)."""
    return Checker(plants, specs, extra_freqs)(ctrl)


def shape_loop(
    plants: PlantSet,
    specs: Sequence[Spec],
    template: LoopShape | None = None,
    hf_freqs: Sequence[float] = HF_FREQS,
    hf_weight_freq: float = HF_GAIN_FREQ,
    starts: int = 6,
    seed: int = 0,
    maxiter: int = 4000,
) -> LoopShape:
    """Tunes the controller's gain and element parameters (Nelder–Mead in log space, several starts)
    to meet every specification with the least controller gain at ``hf_weight_freq`` (the
    high-frequency gain that amplifies noise); unmet specifications and an unstable nominal loop
    are penalised, and the parameters stay within ``PARAM_RANGES``."""
    template = template or LoopShape(0.5, 0, [(k, list(p)) for k, p in STRUCTURE])
    rng = np.random.default_rng(seed)
    checker = Checker(plants, specs, hf_freqs)
    w_hf = np.array([hf_weight_freq])
    lo, hi = _log_ranges(template)

    def cost(x: np.ndarray) -> float:
        if np.any(x < lo) or np.any(x > hi):
            return 1e9
        c = _unpack(x, template)
        ch = checker(c)
        # Aim 0.25 dB inside every bound so the result meets them with a margin.
        viol = sum(float(np.sum(np.minimum(m - 0.25, 0.0) ** 2)) for m in ch.margins.values())
        hf = 20 * np.log10(abs(plants.controller_at(c, w_hf)[0]) + 1e-300)
        if ch.stable:
            return hf + 100.0 * viol
        # Graded, so that the search finds its way back to a stable loop.
        poles = closed_loop_poles(checker.stable_tf, c)
        return hf + 100.0 * viol + 1e4 + 1e3 * float(np.sum(np.maximum(poles.real, 0.0)))

    best: tuple[float, np.ndarray] | None = None
    x0 = _pack(template)
    for i in range(starts):
        start = np.clip(x0 + (rng.normal(0, 1.0, len(x0)) if i else 0.0), lo + 1e-6, hi - 1e-6)
        r = scipy.optimize.minimize(
            cost, start, method="Nelder-Mead", options={"maxiter": maxiter, "xatol": 1e-4, "fatol": 1e-6}
        )
        if best is None or r.fun < best[0]:
            best = (float(r.fun), r.x)
    assert best is not None
    return _unpack(best[1], template)


def design_prefilter(
    plants: PlantSet, ctrl: LoopShape, band: TrackingBand, omegas: Sequence[float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """A first-order prefilter ``F = 1/(s/ωf + 1)`` with the largest ωf on a grid that keeps the
    nominal ``|F T0|`` inside the tracking band at ``omegas`` (default: the design frequencies);
    ``F = 1`` if that already holds."""
    w = np.asarray(plants.freqs if omegas is None else omegas, dtype=float)
    l0 = plants.nominal_at(w) * plants.controller_at(ctrl, w)
    t0 = np.abs(l0 / (1 + l0))
    up, lo = np.array([band.upper(x) for x in w]), np.array([band.lower(x) for x in w])

    def ok(wf: float | None) -> bool:
        f = 1.0 if wf is None else np.abs(1 / (1j * w / wf + 1))
        return bool(np.all(f * t0 <= up * 1.0001) and np.all(f * t0 >= lo * 0.9999))

    if ok(None):
        return np.array([1.0]), np.array([1.0])
    for wf in np.geomspace(200.0, 0.05, 400):
        if ok(wf):
            return np.array([1.0]), np.array([1 / wf, 1.0])
    return np.array([1.0]), np.array([1.0])


# ---------------------------------------------------------------------------------------------
# Designs


@dataclass
class Design:
    """A QFT design: controller, prefilter, the specifications' margins over the plant set, and
    where it came from. Serialises to JSON (``to_dict``/``save``/``load``)."""

    name: str
    controller: LoopShape
    prefilter: tuple[np.ndarray, np.ndarray]
    plant_set: str
    freqs: list[float]
    margins: dict[str, list[float]]
    stable: bool
    crossover: float
    notes: dict[str, Any] = field(default_factory=dict)
    #: How the loop measures the wheel speed (``controllers.Measurement``).
    measurement: Measurement = field(default_factory=Measurement)
    #: The task family (``"TipIn"``, ``"SpeedTracking"``) the design is meant for, or None for any.
    family: str | None = None
    #: The task it was designed and validated on.
    task: str | None = None
    #: The loop's reference wheel speed (``controllers.LoopController``): ``"task"`` or ``"rigid"``.
    reference: str = "task"

    def to_dict(self) -> dict[str, Any]:
        num, den = self.controller.tf()
        return {
            "name": self.name,
            "family": self.family,
            "task": self.task,
            "compensator": bool(self.notes.get("compensator", False)),
            "measurement": self.measurement.to_dict(),
            "reference": self.reference,
            "controller": {"shape": self.controller.to_dict(), "num": num.tolist(), "den": den.tolist()},
            "prefilter": {"num": list(map(float, self.prefilter[0])), "den": list(map(float, self.prefilter[1]))},
            "plant_set": self.plant_set,
            "freqs": self.freqs,
            "margins_db": self.margins,
            "all_met": self.stable and all(min(v) >= -1e-9 for v in self.margins.values()),
            "nominal_closed_loop_stable": self.stable,
            "crossover_rad_s": self.crossover,
            "notes": self.notes,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Design:
        return cls(
            d["name"],
            LoopShape.from_dict(d["controller"]["shape"]),
            (np.asarray(d["prefilter"]["num"]), np.asarray(d["prefilter"]["den"])),
            d["plant_set"],
            list(d["freqs"]),
            {k: list(v) for k, v in d["margins_db"].items()},
            bool(d["nominal_closed_loop_stable"]),
            float(d["crossover_rad_s"]),
            dict(d.get("notes", {})),
            Measurement.from_dict(d.get("measurement")),
            d.get("family"),
            d.get("task"),
            d.get("reference", "task"),
        )

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: Path) -> Design:
        return cls.from_dict(json.loads(Path(path).read_text()))


def crossover(plants: PlantSet, ctrl: LoopShape) -> float:
    """The highest frequency where the nominal loop crosses 0 dB (on a 0.01–1000 rad/s grid, or up
    to Nyquist for a digital loop)."""
    top = 1000.0 if plants.period is None else 0.999 * np.pi / plants.period
    w = np.geomspace(0.01, top, 4000)
    mag = np.abs(plants.nominal_at(w) * plants.controller_at(ctrl, w))
    above = np.nonzero(mag >= 1.0)[0]
    return float(w[above[-1]]) if len(above) else 0.0


def hf_gain_db(plants: PlantSet, ctrl: LoopShape, omega: float = HF_GAIN_FREQ) -> float:
    """``20 log10 |C(jω)|`` at ``omega`` (default 100 rad/s) as the loop runs it: the gain that
    turns sensor noise into torque, the cost of feedback."""
    return float(20.0 * np.log10(abs(plants.controller_at(ctrl, np.array([omega]))[0])))


def peak_loop_db(plants: PlantSet, ctrl: LoopShape) -> float:
    """The nominal loop's largest gain [dB] (0.01 rad/s to Nyquist or 1000 rad/s)."""
    top = 1000.0 if plants.period is None else 0.999 * np.pi / plants.period
    w = np.geomspace(0.01, top, 4000)
    return float(20.0 * np.log10(np.max(np.abs(plants.nominal_at(w) * plants.controller_at(ctrl, w)))))


def noise_rms_rate(plants: PlantSet, ctrl: LoopShape, noise: SensorNoise) -> float:
    """RMS torque rate [N·m/s] that ``noise`` causes through the nominal loop (``SensorNoise.rms_rate``)."""

    def closed(w: np.ndarray) -> np.ndarray:
        c = plants.controller_at(ctrl, w)
        return c / (1.0 + plants.nominal_at(w) * c)

    return noise.rms_rate(closed)


def driveline_specs(
    plant: LinearPlant,
    damping: float = 1.4,
    noise: SensorNoise | None = None,
    budget: float = NOISE_RATE_BUDGET,
) -> tuple[list[Spec], TrackingBand]:
    """The anti-jerk specifications of the driveline loop (engine torque → wheel speed):

    - robust stability ``|T| ≤ 1.3``;
    - shuffle damping as input-disturbance rejection: ``|Pi/(1+Li)| ≤ damping·|P_rigid|`` (1.4: the
      closed-loop response to a torque disturbance no more than 3 dB above the rigid driveline's;
      the open-loop shuffle peak is about +13 dB);
    - control effort ``|C/(1+L)| ≤ 1000`` N·m per rad/s (noise and torque-rate budget), or, given the
      task's sensor ``noise``, ``NoiseRate(noise, budget)``: the RMS torque rate the noise causes
      within ``budget`` (default 150 N·m/s);
    - tracking band from the rigid reference: between ``ωn = 1.5, ζ = 1`` and ``ωn = 8, ζ = 0.6``.
    """
    r = plant.rigid

    def rigid(w: float) -> float:
        return float(abs(r.tr / (r.inertia * 1j * w + r.damping)))

    band = TrackingBand(second_order(8.0, 0.6), second_order(1.5, 1.0))
    specs = [
        RobustStability(1.3),
        InputDisturbance(lambda w: damping * rigid(w)),
        ControlEffort(_const(1000.0)) if noise is None else NoiseRate(noise, budget),
        band.spec(),
    ]
    return specs, band


def design_driveline(
    compensator: bool = False, source: str = "both", starts: int = 6, period: float = 0.01
) -> tuple[Design, PlantSet]:
    """The QFT design of the driveline loop for the plant alone or the plant + compensator."""
    plants = PlantSet.driveline(compensator=compensator, source=source, period=period)
    lin = LinearPlant.nominal()
    specs, band = driveline_specs(lin)
    ctrl = shape_loop(plants, specs, starts=starts)
    ch = check(plants, specs, ctrl, (30.0, 50.0, 100.0, 200.0))
    pre = design_prefilter(plants, ctrl, band)
    name = "QFT+comp" if compensator else "QFT"
    d = Design(
        name,
        ctrl,
        pre,
        plants.label,
        [float(w) for w in plants.freqs],
        {k: [float(v) for v in m] for k, m in ch.margins.items()},
        ch.stable,
        crossover(plants, ctrl),
        {"specs": [s.description for s in specs], "compensator": compensator, "source": source},
    )
    return d, plants


#: Where the robust designs' optimiser starts: double lead over the shuffle band, rolled off above
#: it (found by a first design on the robust family; the optimiser moves every parameter).
ROBUST_START = LoopShape(
    0.133, 0, [("complex_zero", [0.91, 1.05]), ("complex_pole", [25.9, 0.54]), ("lead", [2.37, 6.3])]
)


def robust_specs(
    task: str,
    compensator: bool = False,
    damping: float | None = None,
    budget: float = NOISE_RATE_BUDGET,
    measurement: Measurement = ROBUST_MEASUREMENT,
) -> tuple[list[Spec], TrackingBand]:
    """``driveline_specs`` for a robust task: its sensor noise through ``measurement`` within
    ``budget``, and the shuffle-damping bound ``damping`` (default ``ROBUST_DAMPING`` of the task's
    family and the compensator setting)."""
    from driveline_env import task_spec_dict

    gamma = ROBUST_DAMPING[family_of(task), compensator] if damping is None else float(damping)
    params = task_spec_dict(task)["config"]["params"]
    return driveline_specs(LinearPlant.nominal(params), gamma, SensorNoise.of_task(task, measurement), budget)


def family_of(task: str) -> str:
    """``"TipIn"`` or ``"SpeedTracking"`` (the observation layout's family)."""
    return "TipIn" if task.startswith("TipIn") else "SpeedTracking"


def robust_name(task: str, compensator: bool) -> str:
    """Benchmark row names of the robust designs, distinct per family."""
    return f"QFT-robust{'' if family_of(task) == 'TipIn' else '-ST'}{'+comp' if compensator else ''}"


def design_robust(
    task: str = "TipInRobust-v0",
    compensator: bool = False,
    damping: float | None = None,
    starts: int = 6,
    samples: int = ROBUST_SAMPLES,
    seed: int = 0,
    budget: float = NOISE_RATE_BUDGET,
    plants: PlantSet | None = None,
) -> tuple[Design, PlantSet]:
    """The QFT design of the driveline loop over a robust task's family (``PlantSet.robust``),
    measured through ``ROBUST_MEASUREMENT``, against ``robust_specs``; ``plants`` reuses a set."""
    plants = plants or PlantSet.robust(task, compensator, samples=samples, seed=seed)
    specs, band = robust_specs(task, compensator, damping, budget)
    ctrl = shape_loop(plants, specs, ROBUST_START, starts=starts)
    ch = check(plants, specs, ctrl, HF_FREQS)
    noise = SensorNoise.of_task(task, ROBUST_MEASUREMENT)
    gamma = ROBUST_DAMPING[family_of(task), compensator] if damping is None else float(damping)
    notes = {
        "specs": [s.description for s in specs],
        "compensator": compensator,
        "damping": gamma,
        "noise_budget": budget,
        "plant_set": plants.recipe,
        "delay_s": plants.delay,
        "hf_gain_db": hf_gain_db(plants, ctrl),
        "noise_rms_rate": noise_rms_rate(plants, ctrl, noise),
    }
    d = Design(
        robust_name(task, compensator),
        ctrl,
        design_prefilter(plants, ctrl, band),
        plants.label,
        [float(w) for w in plants.freqs],
        {k: [float(v) for v in m] for k, m in ch.margins.items()},
        ch.stable,
        crossover(plants, ctrl),
        notes,
        ROBUST_MEASUREMENT,
        family_of(task),
        task,
        ROBUST_REFERENCE[family_of(task)],
    )
    return d, plants


def design_plant_set(design: Design | dict[str, Any]) -> tuple[PlantSet, list[Spec]]:
    """The plant set and specifications a design JSON was made with (to recheck it)."""
    d = design if isinstance(design, dict) else design.to_dict()
    notes = d["notes"]
    if "plant_set" not in notes:  # a nominal design
        plants = PlantSet.driveline(compensator=notes["compensator"], source=notes["source"])
        return plants, driveline_specs(LinearPlant.nominal())[0]
    r = notes["plant_set"]
    plants = PlantSet.robust(r["task"], r["compensator"], r["freqs"], r["samples"], r["levels"], r["seed"])
    specs, _ = robust_specs(r["task"], r["compensator"], notes["damping"], notes["noise_budget"])
    return plants, specs


def validate(
    design: Design, task: str, episodes: int = 64, seed: int = 10000, compensator: bool = False
) -> dict[str, Any]:
    """Time-domain scores on ``task`` (``episodes`` held-out seeds from ``seed``): reward mean and
    median and RMS torque rate of the design and of PassThrough and PID, with the design's
    compensator setting and without the compensator, by the benchmark's ``run_batch``/``score``."""
    from driveline_agents import benchmark
    from driveline_agents.controllers import PID, LoopController, PassThrough

    makers = {
        design.name: lambda v: LoopController.from_design(v, design),
        "PassThrough": PassThrough.for_env,
        "PID": PID.for_env,
    }
    out: dict[str, Any] = {"task": task, "episodes": episodes, "seed": seed, "scores": []}
    for comp in sorted({compensator, False}):
        for name, make in makers.items():
            eps = benchmark.run_batch(make, task, episodes, seed, compensator=comp)
            rows = [benchmark.score(e, benchmark.family(task), 0.01) for e in eps]
            r = np.array([x["reward"] for x in rows])
            rate = np.array([x["rms_torque_rate"] for x in rows])
            out["scores"].append(
                {
                    "controller": name,
                    "compensator": comp,
                    "reward_mean": float(r.mean()),
                    "reward_median": float(np.median(r)),
                    "rms_torque_rate_mean": float(rate.mean()),
                    "rms_torque_rate_median": float(np.median(rate)),
                }
            )
    return out


# ---------------------------------------------------------------------------------------------
# Plots


def plot_nichols(design: Design, plants: PlantSet, specs: Sequence[Spec], path: Path) -> Path:
    """Templates, bounds (the intersection's boundary per frequency) and the nominal loop."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    b = compute_bounds(plants, specs)
    f = b.intersection()
    fig, ax = plt.subplots(figsize=(8, 6), dpi=110)
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(plants.freqs)))
    ctrl = design.controller
    for k, w in enumerate(plants.freqs):
        ax.contour(b.phases, b.gains_db, f[k].T.astype(float), levels=[0.5], colors=[colors[k]], linewidths=1.2)
        pts = plants.points[:, k] * plants.controller_at(ctrl, np.array([w]))[0]
        ph = np.rad2deg(np.unwrap(np.angle(pts)))
        ph -= 360 * np.round((ph.mean() + 180) / 360)
        ax.plot(ph, 20 * np.log10(np.abs(pts)), ".", ms=3, color=colors[k], label=f"{w:g} rad/s")
    wl = np.geomspace(0.1, 300, 2000)
    loop = plants.nominal_at(wl) * plants.controller_at(ctrl, wl)
    ph = np.rad2deg(np.unwrap(np.angle(loop)))
    ph -= 360 * np.round((ph[0] + 90) / 360)
    ax.plot(ph, 20 * np.log10(np.abs(loop)), "k", lw=1.2, label="nominal loop L0")
    for k, w in enumerate(plants.freqs):
        l0 = plants.nominal_at(np.array([w]))[0] * plants.controller_at(ctrl, np.array([w]))[0]
        p0 = np.interp(w, wl, ph)  # the curve's unwrapped phase at ω
        ax.plot([p0], [20 * np.log10(abs(l0))], "o", mfc="none", mec=colors[k], ms=8, mew=2)
    ax.plot([-180], [0], "r+", ms=12)
    ax.set_xlim(-360, 0)
    ax.set_ylim(-60, 60)
    ax.set_xlabel("open-loop phase [deg]")
    ax.set_ylabel("open-loop magnitude [dB]")
    ax.set_title(
        f"{design.name}: bounds (lines), templates through C (dots), nominal loop (o at the design ω)\n{plants.label}",
        fontsize=9,
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="lower left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_closed_loop(design: Design, plants: PlantSet, path: Path) -> Path:
    """``|Pi/(1+Li)|`` (torque disturbance → wheel speed) over the set against the open loop."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from driveline_env import ident

    w = np.geomspace(0.3, 60, 300)
    r = plants.recipe
    par = ident.parametric_templates(w, r.get("ranges"), levels=2)
    # The actuator lag is part of the plant; the loop delay sits in the loop.
    par = par / (1j * w * r.get("lag_tau", 0.0) + 1.0)
    c = plants.controller_at(design.controller, w) * np.exp(-1j * w * plants.delay)
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for i, p in enumerate(par):
        ax.semilogx(
            w, 20 * np.log10(np.abs(p)), color="0.75", lw=0.7, label="open loop (parametric set)" if i == 0 else None
        )
        ax.semilogx(w, 20 * np.log10(np.abs(p / (1 + p * c))), "C0", lw=0.7, label="closed loop" if i == 0 else None)
    ck = plants.controller_at(design.controller, plants.freqs)
    for k, wk in enumerate(plants.freqs):
        v = np.abs(plants.points[:, k] / (1 + plants.points[:, k] * ck[k]))
        ax.semilogx(
            np.full(len(v), wk), 20 * np.log10(v), "C3.", ms=3, label="closed loop (identified)" if k == 0 else None
        )
    ax.set_xlabel("frequency [rad/s]")
    ax.set_ylabel("|P/(1+L)| [dB rad/s per N·m]")
    ax.set_title(f"{design.name}: torque disturbance → wheel speed over the plant set", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------
# The cost of feedback with and without the compensator (the paper's claim)

#: Shuffle-damping bounds γ the binding study walks down, loosest first.
BINDING_GAMMAS = (6.0, 4.5, 3.5, 2.5, 2.0, 1.6)


@dataclass
class BindingRow:
    """One design of the binding study."""

    compensator: bool
    damping: float
    met: bool
    crossover: float
    hf_gain_db: float
    noise_rms_rate: float
    controller: LoopShape
    #: Peak nominal loop gain [dB] (below 0: the loop never crosses over).
    peak_loop_db: float = float("nan")

    def as_dict(self) -> dict[str, Any]:
        keys = ("compensator", "damping", "met", "crossover", "hf_gain_db", "noise_rms_rate", "peak_loop_db")
        return {**{k: getattr(self, k) for k in keys}, "controller": self.controller.to_dict()}


def binding(
    task: str = "TipInRobust-v0",
    gammas: Sequence[float] = BINDING_GAMMAS,
    samples: int = 3,
    starts: int = 2,
    maxiter: int = 1200,
) -> tuple[dict[str, Any], dict[bool, PlantSet]]:
    """The tightest shuffle-damping bound γ (of ``gammas``) that the plant alone still meets over
    ``task``'s family, and the plant and plant + compensator designs at that bound: each minimises
    the controller's gain at 100 rad/s subject to the same specifications, so their crossover and
    high-frequency gain are the cost of feedback that each template set asks for. The walk down
    ``gammas`` goes on for the compensated set to its own tightest bound. Each design starts from
    the last one met (the first from ``ROBUST_START``); the compensated one at the binding bound
    from both, the better (met, lower gain) kept."""
    sets = {comp: PlantSet.robust(task, comp, samples=samples) for comp in (False, True)}
    noise = SensorNoise.of_task(task, ROBUST_MEASUREMENT)

    def design(comp: bool, gamma: float, warm: LoopShape | None) -> BindingRow:
        plants = sets[comp]
        specs, _ = robust_specs(task, comp, gamma)
        best: BindingRow | None = None
        for start in [warm] if warm is not None else [ROBUST_START]:
            ctrl = shape_loop(plants, specs, start, starts=starts, maxiter=maxiter)
            met = check(plants, specs, ctrl, HF_FREQS).met
            row = BindingRow(
                comp,
                gamma,
                met,
                crossover(plants, ctrl),
                hf_gain_db(plants, ctrl),
                noise_rms_rate(plants, ctrl, noise),
                ctrl,
                peak_loop_db(plants, ctrl),
            )
            if best is None or (row.met, -row.hf_gain_db) > (best.met, -best.hf_gain_db):
                best = row
        assert best is not None
        return best

    grid = sorted(gammas, reverse=True)
    walk: dict[bool, list[BindingRow]] = {False: [], True: []}
    warm: LoopShape | None = None
    for g in grid:
        row = design(False, g, warm)
        walk[False].append(row)
        if not row.met:
            break
        warm = row.controller
    met = [r for r in walk[False] if r.met]
    if not met:
        raise DesignError(f"the plant alone meets none of the damping bounds {grid} over {task}'s family")
    bound = met[-1].damping
    warm = met[-1].controller
    for g in [g for g in grid if g <= bound]:
        # At the binding bound the compensated design starts from both (the better is kept).
        row = design(True, g, warm)
        if g == bound:
            fresh = design(True, g, None)
            row = fresh if (fresh.met, -fresh.hf_gain_db) > (row.met, -row.hf_gain_db) else row
        walk[True].append(row)
        if not row.met:
            break
        warm = row.controller
    at = {comp: next(r for r in walk[comp] if r.damping == bound) for comp in (False, True)}
    result = {
        "task": task,
        "samples": samples,
        "starts": starts,
        "gammas": grid,
        "binding_damping": bound,
        "tightest": {str(c): max((r.damping for r in walk[c] if not r.met), default=None) for c in (False, True)},
        "tightest_met": {str(c): min((r.damping for r in walk[c] if r.met), default=None) for c in (False, True)},
        "at_binding": {str(c): at[c].as_dict() for c in (False, True)},
        "walk": {str(c): [r.as_dict() for r in walk[c]] for c in (False, True)},
        "template_spread_db": {
            str(c): [float(np.ptp(20 * np.log10(np.abs(sets[c].points[:, k])))) for k in range(len(sets[c].freqs))]
            for c in (False, True)
        },
        "freqs": [float(w) for w in sets[False].freqs],
    }
    return result, sets


def _xover(row: dict[str, Any]) -> str:
    return f"{row['crossover']:.2f}" if row["crossover"] > 0 else "none (\\|L0\\| < 1)"


def write_binding(result: dict[str, Any], sets: dict[bool, PlantSet], out: Path) -> list[Path]:
    """``qft_binding.md`` (the comparison table), ``qft_binding.json`` and the Nichols plots of the two
    designs at the binding bound."""
    out.mkdir(parents=True, exist_ok=True)
    task, bound = result["task"], result["binding_damping"]
    paths = []
    for comp in (False, True):
        r = result["at_binding"][str(comp)]
        ctrl = LoopShape.from_dict(r["controller"])
        plants = sets[comp]
        specs, _ = robust_specs(task, comp, bound)
        ch = check(plants, specs, ctrl, HF_FREQS)
        name = f"{'plant + compensator' if comp else 'plant'}, γ = {bound:g}"
        des = Design(name, ctrl, (np.ones(1), np.ones(1)), plants.label, [], {}, ch.stable, r["crossover"])
        paths.append(plot_nichols(des, plants, specs, out / f"qft_binding_{'comp' if comp else 'plant'}.png"))
    rows = []
    for comp in (False, True):
        for r in result["walk"][str(comp)]:
            mark = " (binding bound)" if r["damping"] == bound else ""
            label = "plant + compensator" if comp else "plant"
            rows.append(
                f"| {label} | {r['damping']:g}{mark} | {'yes' if r['met'] else 'no'} | {_xover(r)} "
                f"| {r['peak_loop_db']:.1f} | {r['hf_gain_db']:.1f} | {r['noise_rms_rate']:.1f} |"
            )
    a, b = result["at_binding"]["False"], result["at_binding"]["True"]
    spread = result["template_spread_db"]
    freqs = result["freqs"]
    band = [k for k, w in enumerate(freqs) if 1.0 <= w <= 15.0]
    text = "\n".join(
        [
            "# The cost of feedback with and without the compensator",
            "",
            f"Command: `python -m driveline_agents.qft binding --task {task} --samples {result['samples']} "
            f"--starts {result['starts']} --out results` (reduced sets: the nominal and {result['samples']} "
            "random parameter sets identified; the committed designs use more).",
            "",
            f"Family: {task}'s (parameter factors, {sets[False].delay * 1e3:.0f} ms loop delay, "
            f"{sets[False].recipe['lag_tau'] * 1e3:.0f} ms actuator lag, sensor noise through the "
            f"{ROBUST_MEASUREMENT.kind} measurement, noise budget {NOISE_RATE_BUDGET:g} N·m/s). Specification: "
            "robust stability |T| ≤ 1.3, tracking band, noise rate, and shuffle damping |P/(1+L)| ≤ γ |P_rigid|, "
            "walked down from the loosest γ. Each design minimises |C(j100)| subject to the specifications.",
            "",
            f"The tightest bound the plant alone meets is γ = {bound:g}; the plant + compensator meets down to "
            f"γ = {result['tightest_met']['True']:g}. At γ = {bound:g}:",
            "",
            "| template set | crossover [rad/s] | peak \\|L0\\| [dB] | \\|C(j100)\\| [dB] "
            "| noise RMS torque rate [N·m/s] |",
            "|---|---|---|---|---|",
            f"| plant | {_xover(a)} | {a['peak_loop_db']:.1f} | {a['hf_gain_db']:.1f} | {a['noise_rms_rate']:.1f} |",
            f"| plant + compensator | {_xover(b)} | {b['peak_loop_db']:.1f} | {b['hf_gain_db']:.1f} "
            f"| {b['noise_rms_rate']:.1f} |",
            f"| change | | {b['peak_loop_db'] - a['peak_loop_db']:+.1f} | {b['hf_gain_db'] - a['hf_gain_db']:+.1f} "
            f"| {b['noise_rms_rate'] - a['noise_rms_rate']:+.1f} |",
            "",
            "Template magnitude spread [dB] (max − min over the set) between 1 and 15 rad/s:",
            "",
            "| ω [rad/s] | " + " | ".join(f"{freqs[k]:g}" for k in band) + " |",
            "|---" * (len(band) + 1) + "|",
            "| plant | " + " | ".join(f"{spread['False'][k]:.1f}" for k in band) + " |",
            "| plant + compensator | " + " | ".join(f"{spread['True'][k]:.1f}" for k in band) + " |",
            "",
            "Every design of the walk:",
            "",
            "| template set | γ | met | crossover [rad/s] | peak \\|L0\\| [dB] | \\|C(j100)\\| [dB] "
            "| noise RMS torque rate [N·m/s] |",
            "|---|---|---|---|---|---|---|",
            *rows,
            "",
            "Nichols charts at the binding bound: `qft_binding_plant.png`, `qft_binding_comp.png`.",
            "",
        ]
    )
    (out / "qft_binding.md").write_text(text)
    (out / "qft_binding.json").write_text(json.dumps(result, indent=1, default=float) + "\n")
    return [out / "qft_binding.md", out / "qft_binding.json", *paths]


def _write_design(design: Design, plants: PlantSet, specs: Sequence[Spec], out: Path, task: str) -> Path:
    """The design JSON and its Nichols and closed-loop PNGs under ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    stem = f"qft_{task.split('-')[0].lower()}{'_comp' if design.notes.get('compensator') else ''}"
    design.save(out / f"{stem}.json")
    plot_nichols(design, plants, specs, out / f"{stem}_nichols.png")
    plot_closed_loop(design, plants, out / f"{stem}_closed_loop.png")
    return out / f"{stem}.json"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m driveline_agents.qft", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    cmp = sub.add_parser("compare", help="the tightest shuffle-damping spec each plant set allows")
    cmp.add_argument("--starts", type=cli.count(1), default=4)
    d = sub.add_parser("design", help="design the driveline loop and write JSON + PNGs")
    d.add_argument("--task", default="TipIn-v0", help="task designed for (a robust task: over its own family)")
    d.add_argument("--compensator", action="store_true", help="design for the plant behind the compensator")
    d.add_argument("--source", default="both", choices=["identified", "parametric", "both"], help="nominal tasks")
    d.add_argument("--starts", type=cli.count(1), default=6, help="optimiser starts")
    d.add_argument("--episodes", type=cli.count(1), default=64, help="episodes of the time-domain validation")
    d.add_argument("--damping", type=float, default=None, help="robust tasks: the bound γ (default ROBUST_DAMPING)")
    d.add_argument("--samples", type=cli.count(0), default=ROBUST_SAMPLES, help="robust tasks: random parameter sets")
    d.add_argument("--seed", type=int, default=10000, help="robust tasks: first validation seed (held out)")
    d.add_argument("--out", type=Path, default=Path("agents/designs"))
    b = sub.add_parser("binding", help="plant vs plant + compensator designs at the tightest damping bound")
    b.add_argument("--task", default="TipInRobust-v0")
    b.add_argument("--samples", type=cli.count(0), default=3, help="random parameter sets identified")
    b.add_argument("--starts", type=cli.count(1), default=2, help="optimiser starts per design")
    b.add_argument("--gammas", type=float, nargs="+", default=list(BINDING_GAMMAS), help="damping bounds to walk")
    b.add_argument("--out", type=Path, default=Path("results"))
    args = ap.parse_args(argv)
    if args.cmd == "compare":
        print("| damping bound γ (|P/(1+L)| ≤ γ|P_rigid|) | plant: met, crossover [rad/s] | plant + compensator |")
        print("|---|---|---|")
        for gamma in (1.4, 1.2, 1.1, 1.05):
            row = []
            for comp in (False, True):
                plants = PlantSet.driveline(compensator=comp)
                specs, _ = driveline_specs(LinearPlant.nominal(), damping=gamma)
                ctrl = shape_loop(plants, specs, starts=args.starts)
                ch = check(plants, specs, ctrl, (30.0, 50.0, 100.0, 200.0))
                row.append(f"{'yes' if ch.met else 'no'}, {crossover(plants, ctrl):.1f}")
            print(f"| {gamma} | {row[0]} | {row[1]} |")
        return 0
    if args.cmd == "binding":
        result, sets = binding(args.task, args.gammas, args.samples, args.starts)
        for path in write_binding(result, sets, args.out):
            print(f"wrote {path}")
        return 0
    if is_robust(args.task):
        design, plants = design_robust(args.task, args.compensator, args.damping, args.starts, args.samples)
        specs, _ = robust_specs(args.task, args.compensator, design.notes["damping"])
        design.notes["validation"] = validate(design, args.task, args.episodes, args.seed, args.compensator)
        path = _write_design(design, plants, specs, args.out, args.task)
        dd = design.to_dict()
        print(f"{design.name}: all specifications met: {dd['all_met']}; crossover {design.crossover:.2f} rad/s")
        print(f"worst margins [dB]: { {k: round(min(v), 2) for k, v in design.margins.items()} }")
        for row in design.notes["validation"]["scores"]:
            print(
                f"  {row['controller']} (compensator {'on' if row['compensator'] else 'off'}): reward mean "
                f"{row['reward_mean']:.1f}, median {row['reward_median']:.1f}; RMS torque rate mean "
                f"{row['rms_torque_rate_mean']:.0f} N·m/s"
            )
        print(f"wrote {path} and PNGs")
        return 0
    design, plants = design_driveline(args.compensator, args.source, args.starts)
    # Time-domain validation on the nonlinear environment.
    from driveline_agents.controllers import LoopController, PassThrough
    from driveline_agents.evaluate import evaluate

    opts = {"compensator": args.compensator}
    loop = evaluate(lambda v: LoopController.from_design(v, design), args.task, args.episodes, **opts)
    base = evaluate(PassThrough.for_env, args.task, args.episodes, **opts)
    design.notes["validation"] = {
        "task": args.task,
        "episodes": args.episodes,
        "design": loop.as_dict(),
        "PassThrough": base.as_dict(),
    }
    specs, _ = driveline_specs(LinearPlant.nominal())
    path = _write_design(design, plants, specs, args.out, args.task)
    dd = design.to_dict()
    print(f"{design.name}: all specifications met: {dd['all_met']}; crossover {design.crossover:.2f} rad/s")
    print(f"worst margins [dB]: { {k: round(min(v), 2) for k, v in design.margins.items()} }")
    print(f"validation on {args.task}: design {loop.as_dict()}  PassThrough {base.as_dict()}")
    print(f"wrote {path} and PNGs")
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "python -m driveline_agents.qft"))
