"""driveline_agents.train: a few thousand steps of each algorithm run, save, and a loaded agent
reproduces its card's evaluation on the same seeds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from driveline_agents.evaluate import evaluate
from driveline_agents.train import EVAL_SEED, load_agent, train


@pytest.mark.parametrize(("algo", "residual"), [("ppo", 0.0), ("sac", 0.0), ("td3", 0.0), ("sac", 100.0)])
def test_short_training_saves_a_reproducible_agent(algo: str, residual: float, tmp_path: Path) -> None:
    hp = {"n_steps": 64, "batch_size": 256} if algo == "ppo" else {"learning_starts": 512, "buffer_size": 5000}
    card = train(
        "TipIn-v0", algo, 2048, seed=1, n_envs=16, out=tmp_path, name="a", hp=hp, eval_episodes=4, residual=residual
    )
    saved = json.loads((tmp_path / "a" / "card.json").read_text())
    assert saved == card and saved["timesteps"] >= 2048 and saved["algo"] == algo
    assert saved["residual"] == residual
    assert card["evaluation"]["finite"]
    agent = load_agent(tmp_path / "a")
    again = evaluate(lambda v: agent, "TipIn-v0", 4, seed=EVAL_SEED)
    assert again.reward == pytest.approx(card["evaluation"]["reward"], rel=1e-9)


def test_residual_actions_correct_the_demand() -> None:
    from driveline_agents.train import residual_torque
    from driveline_env import DrivelineVectorEnv

    venv = DrivelineVectorEnv("TipIn-v0", 3)
    try:
        spec = venv.spec_dict
    finally:
        venv.close()
    k = spec["observation"]["names"].index("demand")
    obs = np.zeros((3, len(spec["observation"]["names"])))
    obs[:, k] = [150.0, 0.0, 390.0]
    # -100..400 N·m maps onto -1..1: 150 N·m is action 0.
    a = residual_torque(obs, np.array([0.0, -0.5, 1.0]), spec, 100.0)
    assert a.shape == (3, 1) and a.dtype == np.float32
    np.testing.assert_allclose(a[:, 0], [0.0, (-50.0 + 100.0) / 250.0 - 1.0, 1.0], atol=1e-7)
