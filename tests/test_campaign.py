"""``make train`` (``python -m driveline_agents.campaign``) at a smoke scale through its real entry
point: every seed trained with its learning curve, the median seed committed with every seed's
record, the other seeds' models kept, the summary and the learning-curve plot written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from driveline_agents import campaign

ROOT = Path(__file__).resolve().parents[1]


def test_median_seed_is_never_the_best_of_several() -> None:
    cards = [{"seed": s, "evaluation": {"reward": r}} for s, r in [(0, -5.0), (1, -9.0), (2, -7.0)]]
    assert campaign.median_seed(cards)["seed"] == 2
    assert campaign.median_seed(cards[:2])["seed"] == 1  # of two: the worse
    assert campaign.median_seed(cards[:1])["seed"] == 0


def test_runs_name_known_algorithms_and_tasks() -> None:
    from driveline_agents.benchmark import TASKS
    from driveline_agents.train import ALGOS

    assert len({r.name for r in campaign.RUNS}) == len(campaign.RUNS)
    assert all(r.algo in ALGOS and r.task in TASKS and r.seeds for r in campaign.RUNS)
    # Every task has a multi-seed run, and the committed agents are exactly the runs'.
    assert {r.task for r in campaign.RUNS if len(r.seeds) >= 3} == set(TASKS)
    committed = {p.parent.name for p in (ROOT / "agents" / "models").glob("*/card.json")}
    assert committed == {r.name for r in campaign.RUNS}


def test_make_train_smoke_run(tmp_path: Path) -> None:
    # The committed entry at small rollouts (an 8192-step rollout and 20 epochs take a minute per
    # seed); 600 of its 1 M steps, through the real entry point.
    from driveline_agents import zoo

    raw = zoo.read(zoo.path_for("ppo"))["driveline_env/TipIn-v0"]
    small = {**raw, "n_envs": 4, "n_steps": 64, "batch_size": 64, "n_epochs": 1}
    (tmp_path / "hp").mkdir()
    (tmp_path / "hp" / "ppo.yml").write_text(json.dumps({"driveline_env/TipIn-v0": small}))
    env = {**os.environ, "TRAIN_SCALE": "0.0006"}
    cmd = [sys.executable, "-m", "driveline_agents.campaign", "--only", "ppo_tipin", "--models", str(tmp_path / "m"),
           "--work", str(tmp_path / "w"), "--results", str(tmp_path / "r"), "--hyperparams", str(tmp_path / "hp"),
           "--curve-points", "2", "--curve-episodes", "2"]  # fmt: skip
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT, env=env)
    assert p.returncode == 0, p.stderr[-3000:]
    card = json.loads((tmp_path / "m" / "ppo_tipin" / "card.json").read_text())
    assert card["name"] == "ppo_tipin" and [s["seed"] for s in card["seeds"]] == [0, 1, 2]
    rewards = sorted(s["evaluation"]["reward"] for s in card["seeds"])
    assert card["evaluation"]["reward"] == rewards[1]  # the median seed
    for s in card["seeds"]:
        assert s["learning_curve"]["timesteps"][-1] == s["timesteps"] and s["timesteps"] == 768  # 3 rollouts of 256
        where = tmp_path / "m" / "ppo_tipin" / ("" if s["seed"] == card["seed"] else f"seeds/s{s['seed']}")
        assert (where / "model.zip").exists() and (where / "vecnormalize.pkl").exists()
    assert card["hyperparams_file"] == str(tmp_path / "hp" / "ppo.yml") and card["action"].startswith("residual")
    assert card["hyperparameters"]["n_steps"] == 64
    md = (tmp_path / "r" / "training.md").read_text()
    assert "| ppo_tipin | TipIn-v0 | ppo |" in md and (tmp_path / "r" / "learning_curves.png").stat().st_size > 0
    data = json.loads((tmp_path / "r" / "training.json").read_text())
    assert data["reference"] == "PID" and data["agents"][0]["committed_seed"] == card["seed"]
    # The benchmark pools the three seeds in the agent's row.
    from driveline_agents import benchmark

    rows = benchmark.run(["TipIn-v0"], None, 2, None, progress=False, models=str(tmp_path / "m"))
    row = next(r for r in rows if r["controller"] == "ppo_tipin")
    assert row["training_seeds"] == 3 and len(row["seed_iqm_reward"]) == 3
    assert len(row["rewards"]) == 3 * 2 + len(row["named"])
    # --report-only trains nothing and rewrites the report from the committed cards.
    (tmp_path / "r" / "training.md").unlink()
    args = ["--report-only", "--models", str(tmp_path / "m"), "--work", str(tmp_path / "none"),
            "--results", str(tmp_path / "r")]  # fmt: skip
    assert campaign.main(args) == 0 and (tmp_path / "r" / "training.md").read_text() == md
    assert not (tmp_path / "none").exists()
    with pytest.raises(SystemExit, match="no committed agents"):
        campaign.main(["--report-only", "--models", str(tmp_path / "empty"), "--results", str(tmp_path / "r2")])
    with pytest.raises(SystemExit, match="unknown runs"):
        campaign.main(["--only", "nope"])
