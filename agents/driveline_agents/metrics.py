"""Ride-quality and tracking metrics of one episode's sampled signals (uniform sample period ``dt``).

All integrals use the trapezoidal rule over the samples. Definitions:

- ``rms(x)``: root mean square over the record;
- ``vdv(a, dt)``: vibration dose value ``(∫ a⁴ dt)^{1/4}`` [m/s^1.75] of the acceleration,
  unweighted (ISO 2631-1 would apply its Wd/Wk frequency weighting first);
- ``response_time(t, y, y0, y1)``: time from reaching 10 % to 90 % of the demanded change
  ``y1 − y0`` (NaN if it never gets there);
- ``overshoot(y, y0, y1)``: largest excursion beyond ``y1`` as a percentage of ``|y1 − y0|``;
- ``rms_rate(u, dt)``: RMS of the first difference of ``u`` divided by ``dt``.
"""

from __future__ import annotations

import numpy as np


def _trapz(y: np.ndarray, dt: float) -> float:
    return float(dt * (y.sum() - 0.5 * (y[0] + y[-1]))) if len(y) > 1 else 0.0


def rms(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if len(x) else 0.0


def rms_trapz(x: np.ndarray, dt: float) -> float:
    """RMS as ``sqrt(∫ x² dt / T)`` with the trapezoidal rule (exact for sampled sines over whole
    periods)."""
    x = np.asarray(x, dtype=float)
    span = dt * (len(x) - 1)
    return float(np.sqrt(_trapz(x * x, dt) / span)) if span > 0 else 0.0


def vdv(a: np.ndarray, dt: float) -> float:
    a = np.asarray(a, dtype=float)
    return _trapz(a**4, dt) ** 0.25


def response_time(t: np.ndarray, y: np.ndarray, y0: float, y1: float) -> float:
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    change = y1 - y0
    if change == 0:
        return 0.0
    frac = (y - y0) / change

    def first(level: float) -> float:
        k = int(np.argmax(frac >= level))
        if frac[k] < level:
            return float("nan")
        if k == 0:
            return float(t[0])
        # Linear interpolation between the samples around the crossing.
        f0, f1 = frac[k - 1], frac[k]
        return float(t[k - 1] + (level - f0) / (f1 - f0) * (t[k] - t[k - 1]))

    return first(0.9) - first(0.1)


def overshoot(y: np.ndarray, y0: float, y1: float) -> float:
    y = np.asarray(y, dtype=float)
    change = y1 - y0
    if change == 0:
        return 0.0
    beyond = (y - y1) / change
    return float(max(0.0, beyond.max()) * 100.0)


def rms_rate(u: np.ndarray, dt: float) -> float:
    u = np.asarray(u, dtype=float)
    return rms(np.diff(u) / dt) if len(u) > 1 else 0.0
