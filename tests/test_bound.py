"""The achievable bound (driveline_agents.bound): it beats PassThrough with a tiny budget, its
rollouts are exactly what the real env then gets, the committed cache reproduces, and the
benchmark adds its row and the normalised score when the cache exists."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from driveline_agents import benchmark, bound
from driveline_agents.bound import Budget, Planner, run_bound
from driveline_agents.controllers import PassThrough
from driveline_env import DrivelineVectorEnv

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "results" / "bound.json"
TIP_IN = benchmark.NAMED["TipIn"]["tip-in 100 N·m"]


def test_a_tiny_budget_beats_passthrough_on_a_named_tip_in() -> None:
    opts = {"scenario": TIP_IN, "episode_seconds": 1.0}
    ep = run_bound("TipIn-v0", 1, 0, Budget(samples=4, horizon=30, sigma=0.1, tau=0.03), **opts)[0]
    base = benchmark.run_batch(PassThrough.for_env, "TipIn-v0", 1, 0, **opts)[0]
    assert len(ep.t) == len(base.t) == 100
    assert ep.reward > base.reward
    with pytest.raises(ValueError, match="without the compensator"):
        run_bound("TipIn-v0", 1, 0, Budget(samples=2, horizon=2), compensator=True, **opts)


@pytest.mark.parametrize("task", ["TipInRobust-v0", "SpeedTrackingRobust-v1"])
def test_rollouts_are_what_the_real_env_gets_open_loop(task: str) -> None:
    # Random plant factors, sensor noise, delay and lag: the lanes are the true plant with the true
    # noise ahead. The horizon runs 4 steps past the episode's end (step 30): the returns stop there.
    opts = {"episode_seconds": 0.3}
    real = DrivelineVectorEnv(task, 3, **opts)
    obs, _ = real.reset(seed=5)
    for k in range(24):
        obs, *_ = real.step(np.full((3, 1), 0.1 * np.sin(k), dtype=np.float32))
    planner = Planner(real, Budget(samples=4, horizon=10, sigma=0.2, tau=0.02), 0, **opts)
    residuals = np.random.default_rng(1).normal(0.0, 0.3, (3, 4, 10))
    returns, applied = planner.rollout(residuals)
    snapshot = real.get_state()
    for k in range(4):
        real.set_state(snapshot)
        o = obs
        total = np.zeros(3)
        alive = np.ones(3, dtype=bool)
        for h in range(10):
            d = planner.demand_action(o)
            a = np.clip(d + residuals[:, k, h], -1.0, 1.0)
            np.testing.assert_array_equal((a - d)[alive], applied[alive, k, h])
            o, r, term, trunc, _ = real.step(a.astype(np.float32).reshape(-1, 1))
            total += np.where(alive, r, 0.0)
            alive &= ~(term | trunc)
        assert not alive.any()
        np.testing.assert_array_equal(total, returns[:, k])
    planner.close()
    real.close()


def test_an_episode_does_not_depend_on_its_batch() -> None:
    # Each instance has its own noise stream: episode i of a batch is the episode alone.
    b = Budget(samples=3, horizon=8)
    two = run_bound("TipIn-v0", 2, 40, b, episode_seconds=0.4)
    one = run_bound("TipIn-v0", 1, 41, b, episode_seconds=0.4)
    assert two[1].reward == one[0].reward


@pytest.mark.skipif(not CACHE.exists(), reason="no committed bound (python -m driveline_agents.bound)")
def test_the_cached_bound_reproduces() -> None:
    data = json.loads(CACHE.read_text())
    cell = next(c for c in data["cells"] if c["task"] == "TipIn-v0")
    b = Budget(**cell["budget"])
    case = "tip-in 50 N·m"
    ep = run_bound("TipIn-v0", 1, 0, b, scenario=benchmark.NAMED["TipIn"][case])[0]
    assert ep.reward == pytest.approx(cell["named"][case]["reward"], rel=1e-9)
    first = run_bound("TipIn-v0", 1, data["first_seed"], b)[0]
    assert first.reward == pytest.approx(cell["random"][0]["reward"], rel=1e-9)


@pytest.mark.skipif(not CACHE.exists(), reason="no committed bound (python -m driveline_agents.bound)")
def test_the_benchmark_adds_the_bound_row(tmp_path: Path) -> None:
    episodes = json.loads(CACHE.read_text())["episodes"]
    res = benchmark.run(["TipIn-v0"], ["PassThrough"], episodes=episodes, backend=None, progress=False)
    rows = benchmark.add_bound(res, benchmark.load_bound(CACHE), episodes)
    names = [(r["controller"], r["compensator"]) for r in rows]
    assert names == [("PassThrough", False), ("PassThrough", True), (bound.NAME, False)]
    pt, pt_comp, b = rows
    # The cache's PassThrough is the benchmark's, episode by episode: the scores pair them.
    assert b["suite"]["passthrough"] == pt["rewards"]
    np.testing.assert_allclose(pt["scores"], 0.0)
    gap = np.subtract(b["rewards"], pt["rewards"])
    np.testing.assert_allclose(np.array(b["scores"])[gap >= benchmark.GAP_FLOOR * np.median(gap)], 1.0)
    assert np.isfinite(pt_comp["scores"]).all()
    benchmark.write(rows, tmp_path)
    md = (tmp_path / "benchmark.md").read_text()
    assert f"| {bound.NAME} | off |" in md and "| controller | compensator | reward (IQM) | score (IQM) |" in md
    assert f"| {bound.NAME} | {b['iqm']['reward'][0]:.3g} / — |" in md
    # Another suite (3 random episodes) leaves the row out.
    few = benchmark.run(["TipIn-v0"], ["PassThrough"], episodes=3, backend=None, progress=False)
    with pytest.warns(UserWarning, match="another suite"):
        assert benchmark.add_bound(few, benchmark.load_bound(CACHE), 3) == few
    # The command reads the cache.
    out = tmp_path / "cmd"
    benchmark.main(["--tasks", "TipIn-v0", "--controllers", "PassThrough", "--out", str(out), "--bound", str(CACHE)])
    assert f"| {bound.NAME} | off |" in (out / "benchmark.md").read_text()


def test_the_normalised_score_is_per_episode_with_a_floored_gap() -> None:
    pt, b = np.array([-12.0, -8.0, -100.0, -10.0]), np.array([-2.0, -4.0, -20.0, -10.0 + 1e-6])
    np.testing.assert_allclose(benchmark.normalised(pt, pt, b), 0.0)
    np.testing.assert_allclose(benchmark.normalised(b[:3], pt[:3], b[:3]), 1.0)
    # Gaps 10, 4, 80, 1e-6: median 7, the calm last episode's gap floored at 0.07.
    got = benchmark.normalised([-7.0, -6.0, -60.0, -9.93], pt, b)
    np.testing.assert_allclose(got, [0.5, 0.5, 0.5, 1.0])
    with pytest.raises(ValueError, match="same episodes"):
        benchmark.normalised([1.0], [1.0, 2.0], [1.0, 2.0])
