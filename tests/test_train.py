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


def test_sweep_grid_order_names_and_refusals() -> None:
    from driveline_agents import sweep

    trials = sweep.grid(
        "TipIn-v0", ["ppo", "sac"], [0, 1], [False, True], {"learning_rate": [3e-4, 1e-3]}, {"gamma": 0.9}
    )
    assert len(trials) == 2 * 2 * 2 * 2
    assert [t["name"] for t in trials[:3]] == [
        "ppo_tipin_learning_rate=0.0003_s0",
        "ppo_tipin_learning_rate=0.0003_s1",
        "ppo_tipin_learning_rate=0.001_s0",
    ]
    assert trials[4]["name"] == "ppo_tipin_comp_learning_rate=0.0003_s0" and trials[4]["compensator"]
    assert all(t["hp"]["gamma"] == 0.9 for t in trials) and len({t["name"] for t in trials}) == len(trials)
    with pytest.raises(ValueError, match=r"ppo takes no hyper-parameters \['buffer_size'\]"):
        sweep.grid("TipIn-v0", ["ppo"], [0], [False], {"buffer_size": [1000, 2000]})
    with pytest.raises(ValueError, match="--seed: repeated values"):
        sweep.grid("TipIn-v0", ["ppo"], [0, 0], [False])
    with pytest.raises(ValueError, match="learning_rate: no values"):
        sweep.grid("TipIn-v0", ["ppo"], [0], [False], {"learning_rate": []})
    with pytest.raises(ValueError, match="unknown algorithms"):
        sweep.grid("TipIn-v0", ["dqn"], [0], [False])
    assert sweep.parse_grid(["learning_rate=3e-4,1e-3", "net=a,b"]) == {
        "learning_rate": [3e-4, 1e-3],
        "net": ["a", "b"],
    }


def test_sweep_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from driveline_agents.train import main

    for argv, msg in [
        (["--seed", "0", "1", "--name", "x"], "--name: single runs only"),
        (["--grid", "learning_rate"], "--grid expects KEY=V1,V2"),
        (["--grid", "buffer_size=1,2"], "ppo takes no hyper-parameters"),
    ]:
        with pytest.raises(SystemExit, match=msg):
            main(argv)
    # Two seeds, serially: both agents saved, the table written best first.
    small = [
        "--timesteps",
        "256",
        "--n-envs",
        "8",
        "--eval-episodes",
        "2",
        "--hp",
        "n_steps=32",
        "--hp",
        "batch_size=64",
    ]
    assert main(["--seed", "0", "1", "--out", str(tmp_path), *small]) == 0
    rows = json.loads((tmp_path / "sweep.json").read_text())
    assert [r["name"] for r in rows] == ["ppo_tipin_s0", "ppo_tipin_s1"]
    assert all((tmp_path / r["name"] / "model.zip").exists() for r in rows)
    rewards = [r["evaluation"]["reward"] for r in rows]
    assert rewards[0] != rewards[1]  # the seeds are honoured
    md = (tmp_path / "sweep.md").read_text()
    assert md.index(rows[int(np.argmax(rewards))]["name"]) < md.index(rows[int(np.argmin(rewards))]["name"])
    assert "| trial | algo | compensator | seed |" in capsys.readouterr().out
