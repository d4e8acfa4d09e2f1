"""The benchmark end to end on a reduced suite, in-process and over gRPC, and the committed agents
against their cards."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from driveline_agents import benchmark
from driveline_agents.evaluate import evaluate
from driveline_agents.train import load_agent

ROOT = Path(__file__).resolve().parents[1]
CARDS = sorted((ROOT / "agents" / "models").glob("*/card.json"))


def test_reduced_suite_end_to_end(tmp_path: Path, server: str) -> None:
    names = ["PassThrough", "PID", "QFT"]
    res = benchmark.run(["TipIn-v0", "SpeedTracking-v1"], names, episodes=3, backend=None, progress=False)
    assert {(r["controller"], r["task"], r["compensator"]) for r in res} == {
        (n, t, c) for n in names for t in ("TipIn-v0", "SpeedTracking-v1") for c in (False, True)
    }
    for r in res:
        assert r["scenarios"] == 3 + len(benchmark.NAMED[benchmark.family(r["task"])])
        for m in ("reward", "rms_jerk", "vdv", "tracking_rmse", "rms_torque_rate", "peak_jerk"):
            assert np.isfinite(r["mean"][m]), (r["controller"], m)
        if r["task"] == "TipIn-v0":
            assert np.isfinite(r["named"]["tip-in 100 N·m"]["response_time"])
    cell = {(r["controller"], r["task"], r["compensator"]): r["mean"] for r in res}
    assert cell[("PID", "TipIn-v0", False)]["reward"] > cell[("PassThrough", "TipIn-v0", False)]["reward"]
    benchmark.write(res, tmp_path)
    pngs = benchmark.plot(res, tmp_path)
    assert len(pngs) == 4 and all(p.stat().st_size > 0 for p in pngs)
    md = (tmp_path / "benchmark.md").read_text()
    assert "## TipIn-v0" in md and "**" in md
    assert len(benchmark.load_results(tmp_path / "benchmark.json")) == len(res)
    # The same cells through a server give the same numbers.
    remote = benchmark.run(["TipIn-v0"], ["PID"], episodes=3, backend=f"grpc://{server}", progress=False)
    here = [r for r in res if r["controller"] == "PID" and r["task"] == "TipIn-v0"]
    assert [r["mean"] for r in remote] == [r["mean"] for r in here]


def test_seed_blocks_pool_into_the_one_block_suite() -> None:
    # Two blocks of 3 scenarios (seeds 0-2 and 3-5) are the scenarios of one block of 6: each
    # instance's episode does not depend on the batch it runs in, and the pooled statistics are
    # taken over the same rows in the same order.
    one = benchmark.run(["TipIn-v0"], ["PID"], episodes=6, backend=None, progress=False)
    two = benchmark.run(["TipIn-v0"], ["PID"], episodes=3, backend=None, progress=False, seeds=2)
    for a, b in zip(one, two, strict=True):
        assert a["scenarios"] == b["scenarios"] == 6 + len(benchmark.NAMED["TipIn"])
        assert json.dumps([a["mean"], a["std"], a["named"]]) == json.dumps([b["mean"], b["std"], b["named"]])
        assert len(b["block_reward"]) == 2 and "block_reward" not in a
    with pytest.raises(ValueError, match="seeds must be at least 1"):
        benchmark.run(["TipIn-v0"], ["PID"], episodes=3, backend=None, progress=False, seeds=0)


#: Committed agents that lose to PassThrough on their own task and options, with the reason; every
#: other agent must beat it (an agent that loses to doing nothing is otherwise a broken one).
LOSES_TO_PASSTHROUGH = {
    # With the compensator in the loop PassThrough already scores -11.3 on the evaluation episodes;
    # the residual learner beats PID on its curve within 25 k steps, then drifts (results/training.md).
    "ppo_speedtracking_comp": "the compensator's PassThrough is the stronger baseline",
}


@pytest.mark.parametrize("card", CARDS, ids=[c.parent.name for c in CARDS])
def test_committed_agents_reproduce_their_cards(card: Path) -> None:
    c = json.loads(card.read_text())
    agent = load_agent(card.parent)
    ev = c["evaluation"]
    s = evaluate(lambda v: agent, c["task"], ev["episodes"], seed=ev["seed"], **c["options"])
    assert s.reward == pytest.approx(ev["reward"], rel=1e-6)
    # An agent is a result only if it beats PassThrough on the task's reward.
    from driveline_agents.controllers import PassThrough

    base = evaluate(PassThrough.for_env, c["task"], ev["episodes"], seed=ev["seed"], **c["options"])
    if c["name"] in LOSES_TO_PASSTHROUGH:  # shown losing, in the benchmark as here
        assert s.reward < base.reward, f"{c['name']} now beats PassThrough: take it off LOSES_TO_PASSTHROUGH"
    else:
        assert s.reward > base.reward
    # Every training seed's model is kept and reproduces its own record; the committed one is the
    # median of the seeds' evaluations, never the best of several.
    seeds = c.get("seeds", [])
    assert [x["seed"] for x in seeds].count(c["seed"]) == (1 if seeds else 0)
    for rec in seeds:
        if rec["seed"] == c["seed"]:
            assert rec["evaluation"]["reward"] == pytest.approx(ev["reward"], rel=1e-12)
            continue
        other = load_agent(card.parent, rec["seed"])
        got = evaluate(lambda v, a=other: a, c["task"], ev["episodes"], seed=ev["seed"], **c["options"])
        assert got.reward == pytest.approx(rec["evaluation"]["reward"], rel=1e-6), rec["seed"]
    rewards = sorted(x["evaluation"]["reward"] for x in seeds)
    if len(rewards) > 1:
        assert ev["reward"] == rewards[(len(rewards) - 1) // 2]


def test_designs_run_on_their_family_and_mpc_reports_its_step_time(tmp_path: Path) -> None:
    cells = benchmark.cells(["TipIn-v0", "SpeedTracking-v1"], ["QFT", "QFT-robust", "QFT-robust-ST", "MPC"])
    tasks = {name: {t for n, t, _ in cells if n == name} for name in ("QFT", "QFT-robust", "QFT-robust-ST", "MPC")}
    assert tasks == {
        "QFT": {"TipIn-v0", "SpeedTracking-v1"},
        "QFT-robust": {"TipIn-v0"},
        "QFT-robust-ST": {"SpeedTracking-v1"},
        "MPC": {"TipIn-v0", "SpeedTracking-v1"},
    }
    res = benchmark.run(["TipIn-v0"], ["MPC", "PID"], episodes=2, backend=None, progress=False)
    timed = {r["controller"]: r["solve_time"] for r in res}
    assert timed["PID"] is None
    t = timed["MPC"]
    # One time per control step of the batch (its instances share the solve).
    assert t["batch"]["steps"] == 500 and t["single"]["steps"] == 500 * len(benchmark.NAMED["TipIn"])
    assert 0 < t["single"]["median"] <= t["single"]["p99"]
    benchmark.write(res, tmp_path)
    assert "## Time of a control step" in (tmp_path / "benchmark.md").read_text()


def test_pooled_training_seeds_pair_each_seed_with_the_bound() -> None:
    # A row pooling k training seeds holds its random episodes k times over, then the named cases;
    # each copy is scored against the same episodes' PassThrough and bound rewards.
    named = {"case": {}}
    bound = {"suite": {"first_seed": benchmark.SUITE_SEED, "passthrough": [-10.0, -20.0, -5.0]},
             "rewards": [-2.0, -4.0, -1.0], "scenarios": 3, "named": named, "task": "TipIn-v0"}  # fmt: skip
    base = {"controller": "PassThrough", "compensator": False, "task": "TipIn-v0", "scenarios": 3,
            "named": named, "rewards": [-10.0, -20.0, -5.0]}  # fmt: skip
    agent = {**base, "controller": "agent", "training_seeds": 2, "rewards": [-6.0, -12.0, -6.0, -20.0, -3.0]}
    rows = benchmark.add_bound([base, agent], {"TipIn-v0": bound}, 2)
    assert rows[-1] is bound
    np.testing.assert_allclose(rows[1]["scores"], [0.5, 0.5, 0.5, 0.0, 0.5])
    assert benchmark._tiled([1.0, 2.0, 9.0], 1, 3) == [1.0, 2.0, 1.0, 2.0, 1.0, 2.0, 9.0]


def test_benchmark_json_follows_its_versioned_schema(tmp_path: Path) -> None:
    """The committed results/benchmark.json validates against benchmark_schema.json, whose name and
    version it states; a file of another version is refused by name."""
    import jsonschema

    schema = json.loads(benchmark.SCHEMA_FILE.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    data = json.loads((ROOT / "results" / "benchmark.json").read_text())
    jsonschema.validate(data, schema)
    assert (data["schema"], data["version"]) == (benchmark.SCHEMA, benchmark.SCHEMA_VERSION)
    assert schema["properties"]["version"]["const"] == benchmark.SCHEMA_VERSION
    rows = benchmark.load_results(ROOT / "results" / "benchmark.json")
    assert {r["task"] for r in rows} == set(benchmark.TASKS)
    (tmp_path / "old.json").write_text(json.dumps(rows))
    with pytest.raises(ValueError, match="version 1"):
        benchmark.load_results(tmp_path / "old.json")
    broken = {**data, "rows": [{k: v for k, v in rows[0].items() if k != "iqm"}]}
    with pytest.raises(jsonschema.ValidationError, match="iqm"):
        jsonschema.validate(broken, schema)
