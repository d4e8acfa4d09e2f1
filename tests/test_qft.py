"""driveline_agents.qft: bounds of a textbook plant set against hand-derived values, a design that
meets its own bounds, JSON round trip, and the committed driveline designs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from driveline_agents import qft

ROOT = Path(__file__).resolve().parents[1]

# Pure gain uncertainty P = k, k ∈ {1, 4}, nominal k = 1: with L0 = g·e^{jφ}, at φ = −180° the
# closed loop is gk/(1 − gk), so |T| ≤ μ = 2 for both plants needs g·4 ≤ μ/(1+μ) or g·1 ≥ μ/(μ−1):
# the forbidden band is 1/6 < g < 2, i.e. −15.563 dB < g < 6.021 dB. At φ = 0°, T = gk/(1+gk) and
# the spread 4(1+g)/(1+4g) ≤ 2 needs g ≥ 1/2 (−6.021 dB).
GAINS = qft.PlantSet.from_transfer_functions([([1.0], [1.0]), ([4.0], [1.0])], [1.0])


def test_robust_stability_bound_of_a_gain_set_matches_the_hand_derivation() -> None:
    b = qft.compute_bounds(GAINS, [qft.RobustStability(2.0)], gains_db=np.arange(-30, 30.01, 0.01))
    j = int(np.argmin(np.abs(b.phases + 180)))
    bad = b.gains_db[b.forbidden["robust_stability"][0, j]]
    assert bad.min() == pytest.approx(20 * np.log10(1 / 6), abs=0.011)
    assert bad.max() == pytest.approx(20 * np.log10(2), abs=0.011)
    assert not b.forbidden["robust_stability"][0, int(np.argmin(np.abs(b.phases)))].any()


def test_tracking_bound_of_a_gain_set_matches_the_hand_derivation() -> None:
    band = qft.TrackingBand(lambda w: 2.0, lambda w: 1.0)
    b = qft.compute_bounds(GAINS, [band.spec()], gains_db=np.arange(-30, 30.01, 0.01))
    j = int(np.argmin(np.abs(b.phases)))
    bad = b.gains_db[b.forbidden["tracking"][0, j]]
    assert bad.max() == pytest.approx(20 * np.log10(0.5), abs=0.011)
    assert b.lowest_allowed_db(0)[j] == pytest.approx(20 * np.log10(0.5), abs=0.011)


def test_a_design_meets_its_own_bounds_and_round_trips() -> None:
    # A textbook set: P = k/(s (s + a)), k ∈ [1, 3], a ∈ [1, 2].
    tfs = [([k], [1.0, a, 0.0]) for k in (1.0, 2.0, 3.0) for a in (1.0, 1.5, 2.0)]
    plants = qft.PlantSet.from_transfer_functions(tfs, [0.3, 1.0, 3.0, 10.0], nominal=0)
    specs = [qft.RobustStability(1.3), qft.OutputDisturbance(lambda w: 0.5 if w < 0.5 else 10.0)]
    shape = qft.LoopShape(1.0, 0, [("lead", [1.0, 5.0]), ("real_pole", [30.0])])
    ctrl = qft.shape_loop(plants, specs, shape, hf_freqs=(30.0, 100.0), starts=3)
    ch = qft.check(plants, specs, ctrl, (30.0, 100.0))
    assert ch.met, ch.worst()
    assert qft.is_stable(plants.nominal_rational(), ctrl)
    # The exact check agrees with the gridded bounds: every nominal loop point is allowed.
    b = qft.compute_bounds(plants, specs)
    for k, w in enumerate(plants.freqs):
        l0 = plants.nominal[k] * ctrl.at(np.array([w]))[0]
        ph = (np.rad2deg(np.angle(l0)) - 360) % -360
        j, g = int(np.argmin(np.abs(b.phases - ph))), int(np.argmin(np.abs(b.gains_db - 20 * np.log10(abs(l0)))))
        worst = min(ch.margins[s.kind][k] for s in specs)
        # Allowed on the grid, unless the exact margin is within the grid's resolution.
        assert not b.intersection()[k, j, g] or worst < 1.0, (w, worst)
    d = qft.Design("t", ctrl, (np.array([1.0]), np.array([1.0])), "textbook", [0.3], {"x": [1.0]}, True, 1.0)
    again = qft.Design.from_dict(json.loads(json.dumps(d.to_dict())))
    assert again.controller.to_dict() == ctrl.to_dict()


@pytest.mark.parametrize("name", ["qft_tipin", "qft_tipin_comp"])
def test_committed_driveline_designs_meet_their_specifications(name: str) -> None:
    d = json.loads((ROOT / "agents" / "designs" / f"{name}.json").read_text())
    assert d["all_met"] and d["nominal_closed_loop_stable"]
    design = qft.Design.from_dict(d)
    plants = qft.PlantSet.driveline(compensator=d["notes"]["compensator"], source=d["notes"]["source"])
    specs, _ = qft.driveline_specs(qft.LinearPlant.nominal())
    ch = qft.check(plants, specs, design.controller, (30.0, 50.0, 100.0, 200.0))
    assert ch.met, ch.worst()


# ---------------------------------------------------------------------------------------------
# Robust designs (issue 43): the robust tasks' own family, sensor noise, the binding comparison

ROBUST_DESIGNS = sorted(p.stem for p in (ROOT / "agents" / "designs").glob("qft_*robust*.json"))


@pytest.mark.parametrize("name", ROBUST_DESIGNS)
def test_committed_robust_designs_meet_their_specifications_over_their_family(name: str) -> None:
    d = json.loads((ROOT / "agents" / "designs" / f"{name}.json").read_text())
    assert d["all_met"] and d["nominal_closed_loop_stable"] and d["family"] in ("TipIn", "SpeedTracking")
    # Rebuild the plant set and the specifications from the JSON's recipe and check afresh.
    plants, specs = qft.design_plant_set(d)
    assert plants.points.shape[0] > d["notes"]["plant_set"]["identified"]  # identified + parametric
    ch = qft.check(plants, specs, qft.Design.from_dict(d).controller, qft.HF_FREQS)
    assert ch.met, ch.worst()
    assert {s.kind for s in specs} >= {"robust_stability", "input_disturbance", "noise_rate", "tracking"}
    assert ch.margins["noise_rate_nominal"].min() >= 0.0
    # The per-frequency noise bound holds the RMS torque rate it causes within the budget.
    noise = qft.SensorNoise.of_task(d["task"], qft.Measurement.from_dict(d["measurement"]))
    rate = qft.noise_rms_rate(plants, qft.Design.from_dict(d).controller, noise)
    assert rate <= d["notes"]["noise_budget"] and rate == pytest.approx(d["notes"]["noise_rms_rate"], rel=1e-6)


def test_noise_rate_matches_a_simulation_of_the_digital_loop_parts() -> None:
    # White noise on wheel speed and acceleration through the blend and a Tustin controller (open
    # loop, so C/(1+L) = C): the sampled torque's RMS rate against SensorNoise.rms_rate (Parseval).
    from driveline_agents.controllers import DiscreteSISO, _Blend

    period, rw, n = 0.01, 0.304, 400
    meas = qft.Measurement("blend", 3.0)
    noise = qft.SensorNoise({"wheel_speed": 0.05, "accel": 0.05}, meas, rw, period)
    ctrl = qft.LoopShape(2.0, 0, [("lead", [5.0, 4.0]), ("complex_pole", [40.0, 0.5])])
    c, blend = DiscreteSISO.tustin(*ctrl.tf(), period, n), _Blend(3.0, rw, period, n)
    rng = np.random.default_rng(0)
    u = []
    for _ in range(3000):
        w = blend.step(rng.normal(0, 0.05, n), rng.normal(0, 0.05, n))
        u.append(c.step(w))
    u = np.array(u)[500:]
    simulated = float(np.sqrt(np.mean((np.diff(u, axis=0) / period) ** 2)))
    predicted = noise.rms_rate(lambda w: ctrl.at(qft.tustin_warp(w, period)))
    assert simulated == pytest.approx(predicted, rel=0.03)


def test_the_blend_passes_the_wheel_speed_without_lag() -> None:
    from driveline_agents.controllers import _Blend

    period, rw = 0.01, 0.304
    t = np.arange(0, 3.0, period)
    w = 5.0 + 2.0 * t + 0.3 * np.sin(11.0 * t)  # a tip-in ramp with shuffle
    a = rw * (2.0 + 3.3 * np.cos(11.0 * t))
    b = _Blend(3.0, rw, period, 1)
    b.reset(np.ones(1, dtype=bool), w[:1], a[:1])
    est = np.array([b.step(w[k : k + 1], a[k : k + 1])[0] for k in range(1, len(t))])
    assert np.max(np.abs(est - w[1:])) < 2e-3


def test_measurements_and_loop_controllers_refuse_unknown_fields() -> None:
    from driveline_agents.controllers import LoopController
    from driveline_env import DrivelineVectorEnv

    with pytest.raises(TypeError, match="unknown measurement"):
        qft.Measurement.from_dict({"kind": "blend", "omega": 3.0})
    with pytest.raises(ValueError, match="kind"):
        qft.Measurement("accel")
    venv = DrivelineVectorEnv("TipInRobust-v0", 2)
    d = json.loads((ROOT / "agents" / "designs" / "qft_tipin.json").read_text())
    with pytest.raises(TypeError):
        LoopController.from_design(venv, d, bogus=1)
    venv.close()


def test_environment_templates_agree_with_ident_without_the_compensator() -> None:
    # The route the compensated family is identified by (the task's own environment) gives the
    # same responses as ident.identified_templates where both apply.
    import driveline_env
    from driveline_env import ident

    w = [2.0, 10.0, 20.0]
    inputs = [(250.0, 1.2, 20.0), (100.0, 0.5912, 3.0)]
    f = {"Jeq": 1.1, "alpha_bl": 1.4}
    base = driveline_env.params()
    env = qft.environment_templates("TipInRobust-v0", w, inputs, [f])
    ref = ident.identified_templates(w, inputs, params={k: base[k] * v for k, v in f.items()})
    assert np.max(np.abs(env / ref - 1)) < 0.01


def test_environment_templates_behind_the_compensator_agree_with_ident() -> None:
    # The compensator runs once and its torque drives the plant: on the nominal task (the inverse
    # of the plant it drives) that is ident's compensated identification.
    from driveline_env import ident

    w, inputs = [1.0, 2.0, 5.0], [(250.0, 1.2, 20.0), (100.0, 0.5912, 3.0)]
    env = qft.environment_templates("TipIn-v0", w, inputs, [{}], compensator=True)
    ref = ident.identified_templates(w, inputs, compensator=True, omega_b=45.0)
    assert np.max(np.abs(env / ref - 1)) < 0.01


def test_robust_family_reads_the_task_delay_lag_and_ranges() -> None:
    plants = qft.PlantSet.robust("TipInRobust-v0", samples=0, freqs=[1.0, 10.0, 20.0])
    assert plants.delay == pytest.approx(0.025) and plants.period == 0.01
    assert plants.recipe["lag_tau"] == 0.05 and plants.recipe["ranges"]["Kcl"] == [0.8, 1.2]
    # The nominal carries the delay and the lag: against the bare linear twin at 20 rad/s.
    bare = qft.LinearPlant.nominal().frequency_response(np.array([20.0]))[0]
    lagged = bare * np.exp(-1j * 20.0 * 0.025) / (1j * 20.0 * 0.05 + 1)
    assert plants.nominal[2] == pytest.approx(lagged) and plants.nominal_at(np.array([20.0]))[0] == pytest.approx(
        lagged
    )
    assert not qft.is_robust("TipIn-v0") and qft.is_robust("TipInRobust-v0")


def test_binding_comparison_runs_at_a_reduced_size(tmp_path: Path) -> None:
    result, sets = qft.binding("TipInRobust-v0", gammas=(8.0, 4.5), samples=0, starts=1, maxiter=200)
    assert result["binding_damping"] in (8.0, 4.5)
    for comp in ("False", "True"):
        row = result["at_binding"][comp]
        assert row["damping"] == result["binding_damping"] and np.isfinite(row["hf_gain_db"])
    paths = qft.write_binding(result, sets, tmp_path)
    assert all(p.exists() for p in paths)
    text = (tmp_path / "qft_binding.md").read_text()
    assert "| plant + compensator |" in text and "crossover" in text
