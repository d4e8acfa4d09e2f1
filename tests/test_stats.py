"""driveline_agents.stats against hand computations on small tables and against rliable's own
(looped) interval estimates."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from rliable import library as rly
from rliable import metrics

from driveline_agents import stats


def test_iqm_is_the_mean_of_the_middle_half() -> None:
    # Eight scores, sorted -50, 1, 2, 3, 4, 5, 6, 100: the middle half is 2, 3, 4, 5.
    assert stats.iqm([100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, -50.0]) == pytest.approx(3.5)
    assert stats.iqm([7.0] * 5) == 7.0


def test_probability_of_improvement_counts_pairs_and_half_ties() -> None:
    # Pairs (2, 1), (2, 3), (4, 1), (4, 3): x is higher in 3 of 4.
    p, lo, hi = stats.improvement([2.0, 4.0], [1.0, 3.0])
    assert p == pytest.approx(0.75) and lo <= p <= hi
    assert stats.improvement([1.0, 2.0], [1.0, 2.0])[0] == pytest.approx(0.5)


def test_intervals_agree_with_rliable_and_cover_the_estimate() -> None:
    rng = np.random.default_rng(3)
    x, y = rng.normal(0.0, 1.0, 37), rng.normal(0.6, 1.0, 37)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, ref = rly.get_interval_estimates(
            {"x": x.reshape(-1, 1)}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=5000,
            random_state=np.random.RandomState(0),
        )  # fmt: skip
        _, ref_p = rly.get_interval_estimates(
            {"xy": [y.reshape(-1, 1), x.reshape(-1, 1)]}, metrics.probability_of_improvement, reps=5000,
            random_state=np.random.RandomState(0),
        )  # fmt: skip
    point, lo, hi = stats.iqm_interval(x)
    assert lo < point < hi
    # Two bootstraps of the same statistic: their 95 % bounds agree within a few % of the spread.
    tol = 0.05 * (hi - lo)
    assert lo == pytest.approx(ref["x"][0, 0], abs=tol) and hi == pytest.approx(ref["x"][1, 0], abs=tol)
    p, plo, phi = stats.improvement(y, x)
    assert p == pytest.approx(float(metrics.probability_of_improvement(y.reshape(-1, 1), x.reshape(-1, 1))))
    assert plo == pytest.approx(ref_p["xy"][0], abs=0.02) and phi == pytest.approx(ref_p["xy"][1], abs=0.02)
    # Reproducible: the same seed, the same interval.
    assert stats.iqm_interval(x) == (point, lo, hi)


def test_profiles_and_bad_input() -> None:
    prof = stats.profiles({"a": [0.0, 0.5, 1.0, 1.0]}, np.array([-0.1, 0.25, 0.75, 1.0]))
    np.testing.assert_allclose(prof["a"], [1.0, 0.75, 0.5, 0.0])
    with pytest.raises(ValueError, match="finite"):
        stats.iqm([1.0, float("nan")])
    with pytest.raises(ValueError, match="empty"):
        stats.iqm_interval([])


def test_the_benchmark_rows_get_iqms_and_improvements_over_the_best_classical_row() -> None:
    from driveline_agents import benchmark

    def row(name: str, rewards: list[float]) -> dict:
        # Two random episodes and one named case (left out of the statistics).
        return {"controller": name, "task": "T", "compensator": False, "rewards": [*rewards, -1e6], "named": {"c": {}}}

    rows = [
        row("PassThrough", [-4.0, -2.0]),
        row("PID", [-3.0, -1.0]),
        row("agent", [0.0, 1.0]),
        row(benchmark.BOUND, [5.0, 6.0]),
    ]
    benchmark.add_statistics(rows, agents={"agent"})
    pt, pid, agent, bnd = rows
    assert pid["iqm"]["reward"][0] == pytest.approx(-2.0)
    # The best classical row is PID: neither the agent nor the bound, whatever their rewards.
    assert agent["improvement"]["best_classical"]["row"] == "PID (off)"
    assert agent["improvement"]["best_classical"]["p"][0] == 1.0 and pid["improvement"]["PassThrough"]["p"][0] == 0.75
    assert pt["improvement"]["PassThrough"]["p"][0] == 0.5 and pt["improvement"]["PassThrough"]["on"] == "reward"
