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
- ``ControlEffort(bound)``: ``|C/(1+Li)| ≤ bound(ω)``.

``python -m driveline_agents.qft design --task TipIn-v0 [--compensator]`` designs the driveline loop
(engine torque → wheel speed, on the wheel-speed error against the rigid reference model, see
``controllers.LoopController``) and writes the design JSON and Nichols/closed-loop PNGs.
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
from driveline_agents.plant import LinearPlant

Bound = Callable[[float], float]


def _const(v: float) -> Bound:
    return lambda w: v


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


@dataclass
class Spec:
    """One QFT specification; ``value(L, P, C)`` is the worst closed-loop magnitude over the plants
    (arrays over plants at one frequency) and ``limit(ω)`` its bound."""

    kind: str
    limit: Bound
    description: str = ""

    def value(self, loop: np.ndarray, plant: np.ndarray, ctrl: complex) -> float:
        one = 1.0 + loop
        if self.kind == "robust_stability":
            return float(np.max(np.abs(loop / one)))
        if self.kind == "output_disturbance":
            return float(np.max(np.abs(1.0 / one)))
        if self.kind == "input_disturbance":
            return float(np.max(np.abs(plant / one)))
        if self.kind == "control_effort":
            return float(np.max(np.abs(ctrl / one)))
        if self.kind == "tracking":
            t = np.abs(loop / one)
            return float(np.max(t) / np.min(t))
        raise ValueError(f"unknown specification {self.kind!r}")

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
    in 2° steps, magnitude −60 to +60 dB in 0.5 dB steps). The control-effort bound needs the
    controller's magnitude, which for a grid point is ``|L0| / |P0|``."""
    ph = np.arange(-360.0, 0.1, 2.0) if phases is None else np.asarray(phases, dtype=float)
    g = np.arange(-60.0, 60.01, 0.5) if gains_db is None else np.asarray(gains_db, dtype=float)
    l0 = 10 ** (g[None, :] / 20) * np.exp(1j * np.deg2rad(ph[:, None]))  # (phases, gains)
    out: dict[str, np.ndarray] = {}
    for spec in specs:
        mask = np.zeros((len(plants.freqs), len(ph), len(g)), dtype=bool)
        for k, w in enumerate(plants.freqs):
            ratio = plants.points[:, k] / plants.nominal[k]  # (plants,)
            loops = l0[..., None] * ratio  # (phases, gains, plants)
            one = 1.0 + loops
            lim = spec.limit(w)
            if spec.kind == "robust_stability":
                val = np.max(np.abs(loops / one), axis=-1)
            elif spec.kind == "output_disturbance":
                val = np.max(np.abs(1.0 / one), axis=-1)
            elif spec.kind == "input_disturbance":
                val = np.max(np.abs(plants.points[:, k] / one), axis=-1)
            elif spec.kind == "control_effort":
                val = np.max(np.abs(l0[..., None] / plants.nominal[k] / one), axis=-1)
            else:
                t = np.abs(loops / one)
                val = np.max(t, axis=-1) / np.min(t, axis=-1)
            mask[k] = val > lim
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


def _pack(shape: LoopShape) -> np.ndarray:
    return np.log(np.r_[shape.gain, [v for _, p in shape.elements for v in p]])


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


def check(plants: PlantSet, specs: Sequence[Spec], ctrl: LoopShape, extra_freqs: Sequence[float] = ()) -> Check:
    """Evaluates every specification exactly (not on the grid) at the design frequencies, and robust
    stability on the nominal plant at ``extra_freqs`` (beyond the templates)."""
    c = ctrl.at(plants.freqs)
    margins = {s.kind: np.zeros(len(plants.freqs)) for s in specs}
    for k, w in enumerate(plants.freqs):
        loops = plants.points[:, k] * c[k]
        for s in specs:
            margins[s.kind][k] = s.margin_db(w, loops, plants.points[:, k], c[k])
    if len(extra_freqs):
        hf = np.asarray(extra_freqs, dtype=float)
        loop = plants.nominal_at(hf) * ctrl.at(hf)
        rs = [s for s in specs if s.kind == "robust_stability"]
        if rs:
            margins["robust_stability_hf"] = np.array(
                [rs[0].margin_db(w, np.array([loop[i]]), np.array([0j]), 0j) for i, w in enumerate(hf)]
            )
        # The nominal loop between and beyond the design frequencies (the templates are sampled).
        dense = np.geomspace(0.1, 300.0, 160)
        l0 = plants.nominal_at(dense) * ctrl.at(dense)
        if rs:
            margins["robust_stability_nominal"] = np.array(
                [rs[0].margin_db(w, np.array([l0[i]]), np.array([0j]), 0j) for i, w in enumerate(dense)]
            )
    return Check(plants.freqs, margins, is_stable(plants.nominal_rational(), ctrl))


def shape_loop(
    plants: PlantSet,
    specs: Sequence[Spec],
    template: LoopShape | None = None,
    hf_freqs: Sequence[float] = (30.0, 50.0, 100.0, 200.0),
    hf_weight_freq: float = 100.0,
    starts: int = 6,
    seed: int = 0,
) -> LoopShape:
    """Tunes the controller's gain and element parameters (Nelder–Mead in log space, several starts)
    to meet every specification with the least controller gain at ``hf_weight_freq`` (the
    high-frequency gain that amplifies noise); unmet specifications and an unstable nominal loop
    are penalised."""
    template = template or LoopShape(0.5, 0, [(k, list(p)) for k, p in STRUCTURE])
    rng = np.random.default_rng(seed)

    def cost(x: np.ndarray) -> float:
        if np.any(np.abs(x) > 12):
            return 1e9
        c = _unpack(x, template)
        ch = check(plants, specs, c, hf_freqs)
        # Aim 0.25 dB inside every bound so the result meets them with a margin.
        viol = sum(float(np.sum(np.minimum(m - 0.25, 0.0) ** 2)) for m in ch.margins.values())
        hf = 20 * np.log10(abs(c.at(np.array([hf_weight_freq]))[0]) + 1e-300)
        return hf + 100.0 * viol + (0.0 if ch.stable else 1e4)

    best: tuple[float, np.ndarray] | None = None
    x0 = _pack(template)
    for i in range(starts):
        start = x0 + (rng.normal(0, 1.0, len(x0)) if i else 0.0)
        r = scipy.optimize.minimize(
            cost, start, method="Nelder-Mead", options={"maxiter": 4000, "xatol": 1e-4, "fatol": 1e-6}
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
    l0 = plants.nominal_at(w) * ctrl.at(w)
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

    def to_dict(self) -> dict[str, Any]:
        num, den = self.controller.tf()
        return {
            "name": self.name,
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
        )

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: Path) -> Design:
        return cls.from_dict(json.loads(Path(path).read_text()))


def crossover(plants: PlantSet, ctrl: LoopShape) -> float:
    """The highest frequency where the nominal loop crosses 0 dB (on a 0.01–1000 rad/s grid)."""
    w = np.geomspace(0.01, 1000, 4000)
    mag = np.abs(plants.nominal_at(w) * ctrl.at(w))
    above = np.nonzero(mag >= 1.0)[0]
    return float(w[above[-1]]) if len(above) else 0.0


def driveline_specs(plant: LinearPlant, damping: float = 1.4) -> tuple[list[Spec], TrackingBand]:
    """The anti-jerk specifications of the driveline loop (engine torque → wheel speed):

    - robust stability ``|T| ≤ 1.3``;
    - shuffle damping as input-disturbance rejection: ``|Pi/(1+Li)| ≤ damping·|P_rigid|`` (1.4: the
      closed-loop response to a torque disturbance no more than 3 dB above the rigid driveline's;
      the open-loop shuffle peak is about +13 dB);
    - control effort ``|C/(1+L)| ≤ 1000`` N·m per rad/s (noise and torque-rate budget);
    - tracking band from the rigid reference: between ``ωn = 1.5, ζ = 1`` and ``ωn = 8, ζ = 0.6``.
    """
    r = plant.rigid

    def rigid(w: float) -> float:
        return float(abs(r.tr / (r.inertia * 1j * w + r.damping)))

    band = TrackingBand(second_order(8.0, 0.6), second_order(1.5, 1.0))
    specs = [
        RobustStability(1.3),
        InputDisturbance(lambda w: damping * rigid(w)),
        ControlEffort(_const(1000.0)),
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
        pts = plants.points[:, k] * ctrl.at(np.array([w]))[0]
        ph = np.rad2deg(np.unwrap(np.angle(pts)))
        ph -= 360 * np.round((ph.mean() + 180) / 360)
        ax.plot(ph, 20 * np.log10(np.abs(pts)), ".", ms=3, color=colors[k], label=f"{w:g} rad/s")
    wl = np.geomspace(0.1, 300, 2000)
    loop = plants.nominal_at(wl) * ctrl.at(wl)
    ph = np.rad2deg(np.unwrap(np.angle(loop)))
    ph -= 360 * np.round((ph[0] + 90) / 360)
    ax.plot(ph, 20 * np.log10(np.abs(loop)), "k", lw=1.2, label="nominal loop L0")
    for k, w in enumerate(plants.freqs):
        l0 = plants.nominal_at(np.array([w]))[0] * ctrl.at(np.array([w]))[0]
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
    par = ident.parametric_templates(w, levels=2)
    c = design.controller.at(w) * np.exp(-1j * w * plants.delay)  # the loop delay sits in the loop
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for i, p in enumerate(par):
        ax.semilogx(
            w, 20 * np.log10(np.abs(p)), color="0.75", lw=0.7, label="open loop (parametric set)" if i == 0 else None
        )
        ax.semilogx(w, 20 * np.log10(np.abs(p / (1 + p * c))), "C0", lw=0.7, label="closed loop" if i == 0 else None)
    ck = design.controller.at(plants.freqs)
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m driveline_agents.qft", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    cmp = sub.add_parser("compare", help="the tightest shuffle-damping spec each plant set allows")
    cmp.add_argument("--starts", type=cli.count(1), default=4)
    d = sub.add_parser("design", help="design the driveline loop and write JSON + PNGs")
    d.add_argument("--task", default="TipIn-v0", help="task whose control period the design is validated at")
    d.add_argument("--compensator", action="store_true", help="design for the plant behind the compensator")
    d.add_argument("--source", default="both", choices=["identified", "parametric", "both"])
    d.add_argument("--starts", type=cli.count(1), default=6, help="optimiser starts")
    d.add_argument("--episodes", type=cli.count(1), default=64, help="episodes of the time-domain validation")
    d.add_argument("--out", type=Path, default=Path("agents/designs"))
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
    args.out.mkdir(parents=True, exist_ok=True)
    stem = f"qft_{args.task.split('-')[0].lower()}{'_comp' if args.compensator else ''}"
    design.save(args.out / f"{stem}.json")
    specs, _ = driveline_specs(LinearPlant.nominal())
    plot_nichols(design, plants, specs, args.out / f"{stem}_nichols.png")
    plot_closed_loop(design, plants, args.out / f"{stem}_closed_loop.png")
    dd = design.to_dict()
    print(f"{design.name}: all specifications met: {dd['all_met']}; crossover {design.crossover:.2f} rad/s")
    print(f"worst margins [dB]: { {k: round(min(v), 2) for k, v in design.margins.items()} }")
    print(f"validation on {args.task}: design {loop.as_dict()}  PassThrough {base.as_dict()}")
    print(f"wrote {args.out / stem}.json and PNGs")
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "python -m driveline_agents.qft"))
