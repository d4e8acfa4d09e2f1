"""driveline_agents.train: a few thousand steps of each algorithm run, save, and a loaded agent
reproduces its card's evaluation on the same seeds."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from driveline_agents.evaluate import evaluate
from driveline_agents.train import EVAL_SEED, load_agent, train


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_short_training_saves_a_reproducible_agent(algo: str, tmp_path: Path) -> None:
    hp = {"n_steps": 64, "batch_size": 256} if algo == "ppo" else {"learning_starts": 512, "buffer_size": 5000}
    card = train("TipIn-v0", algo, 2048, seed=1, n_envs=16, out=tmp_path, name="a", hp=hp, eval_episodes=4)
    saved = json.loads((tmp_path / "a" / "card.json").read_text())
    assert saved == card and saved["timesteps"] >= 2048 and saved["algo"] == algo
    assert card["evaluation"]["finite"]
    agent = load_agent(tmp_path / "a")
    again = evaluate(lambda v: agent, "TipIn-v0", 4, seed=EVAL_SEED)
    assert again.reward == pytest.approx(card["evaluation"]["reward"], rel=1e-9)
