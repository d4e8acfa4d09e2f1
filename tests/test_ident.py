"""driveline_env.ident: the estimator on the linear twin, template geometry, errors."""

from __future__ import annotations

import numpy as np
import pytest

import driveline_env
from driveline_env import ident


def test_frf_of_a_first_order_system() -> None:
    a, b, fs = 2.0, 5.0, 100.0
    t = np.arange(3000) / fs
    u = 1 - np.exp(-b * t)
    y = 1 - (b * np.exp(-a * t) - a * np.exp(-b * t)) / (b - a)
    w = np.array([0.3, 1.0, 4.0, 10.0])
    g = ident.frf(u, y, fs, w)
    np.testing.assert_allclose(g, a / (a + 1j * w), rtol=2e-3)


def test_linear_twin_records_give_consistent_estimates() -> None:
    # Two different inputs of the paper's set: the LTI twin must give the same response.
    est = []
    for amp, zeta, wn in [(100.0, 0.6, 2.7), (400.0, 1.2, 3.38)]:
        r = driveline_env.simulate(amp, filter=(zeta, wn), duration=49.98, rate=50.0, linear=True, params={"Cd": 0.0})
        est.append(ident.frf(r["te"], r["wheel_speed"], 50.0))
    np.testing.assert_allclose(np.abs(est[0]), np.abs(est[1]), rtol=0.02)
    hann = ident.frf(r["te"], r["wheel_speed"], 50.0, method="paper_hann")
    assert np.max(np.abs(np.abs(hann) / np.abs(est[1]) - 1)) > 0.5


def test_template_geometry() -> None:
    square = np.array([0, 2, 2 + 2j, 2j, 1 + 1j])
    assert ident.template_area(square) == pytest.approx(4.0)
    assert ident.covering_radius(square) == pytest.approx(np.sqrt(2))
    nichols = np.array([1.0, 10.0 * np.exp(1j * np.pi / 180 * 10)])  # 0 dB / 0°, 20 dB / 10°
    assert ident.covering_radius(nichols, plane="nichols") == pytest.approx(np.hypot(20, 10) / 2)
    with pytest.raises(ValueError, match="plane"):
        ident.template_area(square, plane="bode")
    with pytest.raises(ValueError, match="finite"):
        ident.covering_radius([np.nan])


def test_frf_errors() -> None:
    u = np.r_[0.0, np.ones(9)]
    with pytest.raises(ValueError, match="same length"):
        ident.frf(u, u[:5], 10.0)
    with pytest.raises(ValueError, match="Nyquist"):
        ident.frf(u, u, 10.0, [40.0])
    with pytest.raises(ValueError, match="method"):
        ident.frf(u, u, 10.0, [1.0], method="welch")
    with pytest.raises(ValueError, match="one-dimensional"):
        ident.frf(np.ones((2, 5)), np.ones((2, 5)), 10.0)
    with pytest.raises(ValueError, match="nfft must be at least 1, got -1"):
        ident.frf(u, u, 10.0, [1.0], nfft=-1)
    with pytest.raises(TypeError, match="nfft must be an int, got float"):
        ident.frf(u, u, 10.0, [1.0], nfft=4096.5)


def test_parametric_templates() -> None:
    pts = ident.parametric_templates(levels=3)
    assert pts.shape == (3**5, 8)
    nominal = ident.parametric_templates(ranges={}, levels=1)
    # The nominal plant sits at the centre of the 3-level grid.
    np.testing.assert_array_equal(pts[(3**5) // 2], nominal[0])
    areas = [ident.template_area(pts[:, k], plane="nichols") for k in range(8)]
    assert all(a > 0 for a in areas)
    with pytest.raises(ValueError, match="unknown parameter"):
        ident.parametric_templates(ranges={"Nope": (1, 1)})
    with pytest.raises(ValueError, match="output"):
        ident.parametric_templates(output="torque")
    # Negative counts, non-finite numbers and malformed ranges say which argument (they were an
    # OverflowError, "invalid JSON" and an AttributeError).
    with pytest.raises(ValueError, match="levels must be at least 1, got -1"):
        ident.parametric_templates(levels=-1)
    with pytest.raises(ValueError, match="ranges: numbers must be finite"):
        ident.parametric_templates(ranges={"Ks": (np.nan, 1.2)})
    with pytest.raises(ValueError, match="params: numbers must be finite"):
        ident.parametric_templates(params={"Ks": np.inf})
    with pytest.raises(ValueError, match=r"ranges\['Ks'\] must be a \(low, high\) pair"):
        ident.parametric_templates(ranges={"Ks": 1.2})
    with pytest.raises(TypeError, match="ranges must be a dict"):
        ident.parametric_templates(ranges=[("Ks", 0.8, 1.2)])


def test_nonlinearity_widens_identified_templates() -> None:
    freqs = [1.0, 2.0, 5.0, 12.0, 15.0]
    inputs = ident.paper_inputs(levels=2)
    assert len(inputs) == 8 and inputs[0] == (100.0, 0.5912, 2.6667)
    lin = ident.identified_templates(freqs, inputs, linear=True)
    nonlin = ident.identified_templates(freqs, inputs)
    assert lin.shape == nonlin.shape == (8, 5)
    for k in range(len(freqs)):
        # The linear twin's template is a point up to drag; the backlash and clutch spread it.
        assert ident.template_area(nonlin[:, k]) > 10 * ident.template_area(lin[:, k])
        assert ident.covering_radius(nonlin[:, k], "nichols") > 5 * ident.covering_radius(lin[:, k], "nichols")
    with pytest.raises(ValueError, match="levels"):
        ident.paper_inputs(0)
    with pytest.raises(ValueError, match="levels must be at least 1, got -2"):
        ident.paper_inputs(-2)
    with pytest.raises(ValueError, match=r"inputs must be \(amplitude, zeta, omega_n\) triples"):
        ident.identified_templates(freqs, [(100.0, 1.0)])
