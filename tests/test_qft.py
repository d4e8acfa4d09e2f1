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
