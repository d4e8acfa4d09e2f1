"""Frequency-response identification and QFT template size (the paper's section V).

``frf`` estimates the linear time-invariant equivalent's response from sampled records;
``template_area`` and ``covering_radius`` measure a template (the response points of a plant set
at one frequency). The loops run in Rust.

Planes: ``"complex"`` (real × imaginary part of the response) or ``"nichols"`` (phase in degrees
× magnitude in dB, scaled 1° ↔ 1 dB; phases unwrapped to within ±180° of the template's circular mean
phase, taken in (−360°, 0°]).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from driveline_env import _core
from driveline_env.options import count_arg, json_arg

#: The paper's design frequencies [rad/s] (Fig. 9).
DESIGN_FREQUENCIES = (0.5, 1.0, 2.0, 5.0, 12.0, 15.0, 18.0, 20.0)


def _vector(name: str, x: Any) -> np.ndarray:
    a = np.ascontiguousarray(np.asarray(x, dtype=np.float64))
    if a.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {a.shape}")
    return a


def frf(
    u: Any,
    y: Any,
    fs: float,
    freqs: Any = DESIGN_FREQUENCIES,
    nfft: int = _core.DEFAULT_NFFT,
    method: str = "difference",
) -> np.ndarray:
    """Complex frequency response ``Y(jω)/U(jω)`` at ``freqs`` [rad/s].

    :param u: input record (e.g. engine torque [N·m]), sampled at ``fs`` [Hz].
    :param y: output record of the same length (e.g. wheel speed [rad/s]).
    :param method: ``"difference"`` (default): DTFT ratio of the first differences, exact at each
        frequency; correct for records that start at rest and end settled, such as step
        responses, without any window. ``"paper_hann"``: the paper's literal recipe (Hann window on
        the raw records, ``nfft``-point DFT, ratio interpolated between bins); on the linear twin
        it misses the true response by up to ~6200 % in magnitude and ~180° in phase, and is kept
        for reproduction only.
    :raises ValueError: mismatched or non-finite records, frequencies at or above Nyquist, an input
        without energy at a frequency.
    """
    u, y, freqs = _vector("u", u), _vector("y", y), _vector("freqs", freqs)
    re, im = _core.frf(u, y, float(fs), freqs, count_arg("nfft", nfft), method)
    return re + 1j * im


def _pair(name: str, value: Any) -> list[float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a (low, high) pair of numbers, got {value!r}") from None
    return [lo, hi]


def _triples(inputs: Any) -> list[tuple[float, float, float]]:
    """Identification inputs as ``(amplitude, ζ, ωn)`` float triples."""
    out = []
    for i in inputs:
        try:
            a, zeta, wn = (float(v) for v in i)
        except (TypeError, ValueError):
            raise ValueError(f"inputs must be (amplitude, zeta, omega_n) triples of numbers, got {i!r}") from None
        out.append((a, zeta, wn))
    return out


def _points(points: Any) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(points, dtype=np.complex128).ravel()
    return np.ascontiguousarray(p.real), np.ascontiguousarray(p.imag)


def template_area(points: Any, plane: str = "complex") -> float:
    """Area of the convex hull of a template's points in ``plane`` (complex: response units²;
    nichols: degree·dB)."""
    return _core.template_metrics(*_points(points), plane)[0]


def covering_radius(points: Any, plane: str = "complex") -> float:
    """Radius of the minimum circle enclosing a template's points in ``plane``."""
    return _core.template_metrics(*_points(points), plane)[1]


#: The robust tasks' parameter factor ranges (the default plant uncertainty).
ROBUST_RANGES = {"Cs": (0.7, 1.3), "Jeq": (0.8, 1.2), "Ks": (0.8, 1.2), "M2cl": (0.8, 1.2), "alpha_bl": (0.5, 1.5)}


def parametric_templates(
    freqs: Any = DESIGN_FREQUENCIES,
    ranges: dict[str, tuple[float, float]] | None = None,
    levels: int = 3,
    params: dict[str, float] | None = None,
    output: str = "wheel_speed",
) -> np.ndarray:
    """Template points from parametric uncertainty: the exact responses (engine torque →
    ``output``: ``"wheel_speed"``, ``"vehicle_speed"`` or ``"accel"``) of the linear twin for every
    plant of a grid of ``levels`` factors per parameter of ``ranges`` (default: the robust tasks'
    ranges; parameters without stiffness in the linear twin, such as ``alpha_bl``, leave it
    unchanged). Returns a complex array of shape (plants, len(freqs)); column ``k`` is the
    template at ``freqs[k]``."""
    ranges = ROBUST_RANGES if ranges is None else ranges
    if not isinstance(ranges, Mapping):
        raise TypeError(f"ranges must be a dict of NAME: (low, high), got {type(ranges).__name__}")
    plain = {str(k): _pair(f"ranges[{k!r}]", r) for k, r in ranges.items()}
    grid = (json_arg("ranges", plain), count_arg("levels", levels), json_arg("params", params or {}))
    re, im = _core.parametric_frf(_vector("freqs", freqs), *grid, output)
    return re + 1j * im


#: The paper's typical-input ranges (section V): step amplitude [N·m], ζ, ωn [rad/s].
PAPER_INPUT_RANGES = {"amplitude": (100.0, 400.0), "zeta": (0.5912, 1.2), "omega_n": (2.6667, 3.3832)}

#: Engine torque limits [N·m]: the identification commands are clipped into them, and the
#: compensator's output too.
TORQUE_LIMITS = tuple(_core.TORQUE_LIMITS)


def paper_inputs(levels: int = 3) -> list[tuple[float, float, float]]:
    """The paper's input set on a grid: ``levels`` equally spaced values of each of amplitude,
    ζ and ωn (``levels**3`` inputs: steps through ωn²/(s²+2ζωn s+ωn²)), amplitude slowest."""
    try:
        return [tuple(x) for x in _core.paper_inputs(count_arg("levels", levels))]
    except ValueError as e:
        raise ValueError(str(e)) from None


def identified_templates(
    freqs: Any = DESIGN_FREQUENCIES,
    inputs: list[tuple[float, float, float]] | None = None,
    *,
    linear: bool = False,
    compensator: bool = False,
    omega_b: float | None = None,
    params: dict[str, float] | None = None,
    output: str = "wheel_speed",
    fs: float = _core.DEFAULT_FS,
    samples: int = _core.DEFAULT_SAMPLES,
    nfft: int = _core.DEFAULT_NFFT,
    method: str = "difference",
    torque_limits: tuple[float, float] | None = TORQUE_LIMITS,
) -> np.ndarray:
    """Template points by identification: for each input ``(amplitude, ζ, ωn)`` (default
    ``paper_inputs()``), simulate the plant from rest (``linear=True``: the linear twin;
    ``compensator=True``: the nonlinear plant behind the inverse-simulation compensator) sampled at
    ``fs`` [Hz] for ``samples`` samples, and estimate the response engine-torque command →
    ``output`` (``"wheel_speed"``, ``"vehicle_speed"`` or ``"accel"``). The command is clipped into
    ``torque_limits`` (``None``: unlimited, not with the compensator). Returns a complex array of
    shape (inputs, len(freqs)); column ``k`` is the template at ``freqs[k]``. Runs in Rust, the
    inputs in parallel."""
    inputs = paper_inputs() if inputs is None else _triples(inputs)
    lim = None if torque_limits is None else (float(torque_limits[0]), float(torque_limits[1]))
    re, im = _core.identified_frf(
        _vector("freqs", freqs),
        inputs,
        linear=bool(linear),
        compensator=bool(compensator),
        omega_b=None if omega_b is None else float(omega_b),
        params=json_arg("params", params or {}),
        output=output,
        fs=float(fs),
        samples=count_arg("samples", samples),
        nfft=count_arg("nfft", nfft),
        method=method,
        torque_limits=lim,
    )
    return re + 1j * im


@dataclass(frozen=True)
class Templates:
    """QFT templates of the plant without and with the compensator at each design frequency.

    ``plant[:, k]`` and ``compensated[:, k]`` are the template points (complex responses) at
    ``freqs[k]``; rows follow ``inputs`` (then the parametric plants, if included).
    """

    freqs: np.ndarray
    plant: np.ndarray
    compensated: np.ndarray
    inputs: list[tuple[float, float, float]]
    output: str
    omega_b: float

    def sizes(self, plane: str = "nichols") -> list[dict[str, float]]:
        """Per frequency: area and covering radius without (``*_off``) and with (``*_on``) the
        compensator in ``plane``, and their reductions in %."""
        out = []
        for k, w in enumerate(self.freqs):
            a0, a1 = template_area(self.plant[:, k], plane), template_area(self.compensated[:, k], plane)
            r0, r1 = covering_radius(self.plant[:, k], plane), covering_radius(self.compensated[:, k], plane)
            out.append(
                {
                    "omega": float(w),
                    "area_off": a0,
                    "area_on": a1,
                    "area_reduction_pct": 100.0 * (1.0 - a1 / a0) if a0 > 0 else 0.0,
                    "radius_off": r0,
                    "radius_on": r1,
                    "radius_reduction_pct": 100.0 * (1.0 - r1 / r0) if r0 > 0 else 0.0,
                }
            )
        return out


def templates(
    freqs: Any = DESIGN_FREQUENCIES,
    inputs: list[tuple[float, float, float]] | None = None,
    *,
    source: str = "identified",
    omega_b: float | None = None,
    params: dict[str, float] | None = None,
    output: str = "wheel_speed",
    method: str = "difference",
    ranges: dict[str, tuple[float, float]] | None = None,
    levels: int = 3,
    **record: Any,
) -> Templates:
    """The template points per design frequency, without and with the compensator.

    :param source: ``"identified"`` (the nonlinear plant over the paper's input set, default),
        ``"parametric"`` (the linear twin over the parameter grid of ``ranges``/``levels``, the
        same with and without the compensator), or ``"both"`` (their union, for QFT design).
    :param record: ``fs``, ``samples``, ``nfft``, ``torque_limits`` of ``identified_templates``.
    """
    if source not in ("identified", "parametric", "both"):
        raise ValueError(f'source must be "identified", "parametric" or "both", got {source!r}')
    freqs = _vector("freqs", freqs)
    inputs = paper_inputs() if inputs is None else _triples(inputs)
    parts_off, parts_on = [], []
    if source in ("identified", "both"):
        common = {"params": params, "output": output, "method": method, **record}
        parts_off.append(identified_templates(freqs, inputs, **common))
        parts_on.append(identified_templates(freqs, inputs, compensator=True, omega_b=omega_b, **common))
    if source in ("parametric", "both"):
        par = parametric_templates(freqs, ranges, levels, params, output)
        parts_off.append(par)
        parts_on.append(par)
    wb = float(_core.DEFAULT_OMEGA_B if omega_b is None else omega_b)
    return Templates(freqs, np.vstack(parts_off), np.vstack(parts_on), inputs, output, wb)
