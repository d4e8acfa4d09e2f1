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
    res = benchmark.run(["TipIn-v0", "SpeedTracking-v0"], names, episodes=3, backend=None, progress=False)
    assert {(r["controller"], r["task"], r["compensator"]) for r in res} == {
        (n, t, c) for n in names for t in ("TipIn-v0", "SpeedTracking-v0") for c in (False, True)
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
    assert len(json.loads((tmp_path / "benchmark.json").read_text())) == len(res)
    # The same cells through a server give the same numbers.
    remote = benchmark.run(["TipIn-v0"], ["PID"], episodes=3, backend=f"grpc://{server}", progress=False)
    here = [r for r in res if r["controller"] == "PID" and r["task"] == "TipIn-v0"]
    assert [r["mean"] for r in remote] == [r["mean"] for r in here]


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
    assert s.reward > base.reward
