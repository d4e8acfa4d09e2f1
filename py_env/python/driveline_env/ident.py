"""Frequency-response identification and QFT template size (the paper's section V).

``frf`` estimates the linear time-invariant equivalent's response from sampled records;
``template_area`` and ``covering_radius`` measure a template (the response points of a plant set
at one frequency). The loops run in Rust.

Planes: ``"complex"`` (real × imaginary part of the response) or ``"nichols"`` (phase in degrees
× magnitude in dB, scaled 1° ↔ 1 dB; phases unwrapped to within ±180° of the first point).
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from driveline_env import _core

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
    nfft: int = 4096,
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
    re, im = _core.frf(_vector("u", u), _vector("y", y), float(fs), _vector("freqs", freqs), int(nfft), method)
    return re + 1j * im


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
    plain = {str(k): [float(lo), float(hi)] for k, (lo, hi) in ranges.items()}
    re, im = _core.parametric_frf(
        _vector("freqs", freqs), json.dumps(plain), int(levels), json.dumps(params or {}), output
    )
    return re + 1j * im


#: The paper's typical-input ranges (section V): step amplitude [N·m], ζ, ωn [rad/s].
PAPER_INPUT_RANGES = {"amplitude": (100.0, 400.0), "zeta": (0.5912, 1.2), "omega_n": (2.6667, 3.3832)}


def paper_inputs(levels: int = 3) -> list[tuple[float, float, float]]:
    """The paper's input set on a grid: ``levels`` equally spaced values of each of amplitude,
    ζ and ωn (``levels**3`` inputs: steps through ωn²/(s²+2ζωn s+ωn²))."""
    if levels < 1:
        raise ValueError(f"levels must be at least 1, got {levels}")
    axes = [np.linspace(lo, hi, levels) if levels > 1 else [(lo + hi) / 2] for lo, hi in PAPER_INPUT_RANGES.values()]
    return [(float(a), float(z), float(w)) for a in axes[0] for z in axes[1] for w in axes[2]]


def identified_templates(
    freqs: Any = DESIGN_FREQUENCIES,
    inputs: list[tuple[float, float, float]] | None = None,
    *,
    linear: bool = False,
    params: dict[str, float] | None = None,
    output: str = "wheel_speed",
    fs: float = 50.0,
    samples: int = 2500,
    method: str = "difference",
) -> np.ndarray:
    """Template points by identification: for each input ``(amplitude, ζ, ωn)`` (default
    ``paper_inputs()``), simulate the plant from rest (``linear=True``: the linear twin) sampled at
    ``fs`` [Hz] for ``samples`` samples and estimate the response engine torque → ``output``
    (a column of ``driveline simulate``, e.g. ``"wheel_speed"``). Returns a complex array of shape
    (inputs, len(freqs)); column ``k`` is the template at ``freqs[k]``."""
    from driveline_env.sim import simulate

    inputs = paper_inputs() if inputs is None else inputs
    freqs = _vector("freqs", freqs)
    rows = []
    for amplitude, zeta, omega_n in inputs:
        r = simulate(
            amplitude, filter=(zeta, omega_n), duration=(samples - 1) / fs, rate=fs, linear=linear, params=params
        )
        if output not in r:
            raise ValueError(f"output must be a simulate column such as 'wheel_speed', got {output!r}")
        rows.append(frf(r["te"], r[output], fs, freqs, method=method))
    return np.array(rows)
