"""driveline_agents.metrics against values computed by hand on synthetic traces."""

from __future__ import annotations

import numpy as np
import pytest

from driveline_agents import metrics


def test_sine_acceleration_has_the_known_rms_jerk_and_vdv() -> None:
    # a = A sin(ωt) over 5 whole periods: jerk = Aω cos(ωt), RMS Aω/√2; VDV = A (3T/8)^(1/4).
    amp, w = 2.0, 2 * np.pi * 1.5
    t = np.linspace(0, 5 / 1.5, 30_001)
    dt = t[1] - t[0]
    a = amp * np.sin(w * t)
    jerk = amp * w * np.cos(w * t)
    assert metrics.rms_trapz(jerk, dt) == pytest.approx(amp * w / np.sqrt(2), rel=1e-6)
    assert metrics.vdv(a, dt) == pytest.approx(amp * (3 * t[-1] / 8) ** 0.25, rel=1e-6)
    assert metrics.rms_rate(a, dt) == pytest.approx(amp * w / np.sqrt(2), rel=1e-3)


def test_step_responses_have_the_known_rise_time_and_overshoot() -> None:
    t = np.linspace(0, 10, 100_001)
    tau = 0.5
    first_order = 3.0 + 2.0 * (1 - np.exp(-t / tau))
    assert metrics.response_time(t, first_order, 3.0, 5.0) == pytest.approx(tau * np.log(9), rel=1e-4)
    assert metrics.overshoot(first_order, 3.0, 5.0) == 0.0
    zeta, wn = 0.3, 4.0
    wd = wn * np.sqrt(1 - zeta**2)
    second = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * t))
    assert metrics.overshoot(second, 0.0, 1.0) == pytest.approx(
        100 * np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2)), rel=1e-4
    )
    # A drop is measured the same way, and a response that never gets there has no rise time.
    assert metrics.overshoot(1 - second, 1.0, 0.0) == pytest.approx(metrics.overshoot(second, 0.0, 1.0))
    assert np.isnan(metrics.response_time(t, 0.5 * first_order, 3.0, 5.0))
