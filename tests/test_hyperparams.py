"""The RL-Zoo-format hyper-parameter files: every file parses, has an entry for each benchmark
task that its algorithm accepts, and every entry trains a few hundred steps through the training
command; the Zoo's conventions (``lin_`` schedules, ``policy_kwargs`` strings, the residual
``env_wrapper``) are read as the Zoo reads them, and what the trainer does not support is refused
by name."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from driveline_agents import zoo
from driveline_agents.benchmark import TASKS
from driveline_agents.train import ALGOS, check_hp, main

ENTRIES = [(a, t) for a in ALGOS for t in TASKS]


def test_every_algorithm_has_a_file_with_every_task() -> None:
    assert sorted(p.stem for p in zoo.HYPERPARAMS_DIR.glob("*.yml")) == sorted(ALGOS)
    for algo in ALGOS:
        entries = zoo.read(zoo.path_for(algo))
        assert sorted(entries) == sorted(f"driveline_env/{t}" for t in TASKS), algo
        for gid in entries:
            assert gid in gym.registry, gid
            e = zoo.entry(algo, gid)
            check_hp(algo, e.hp)
            assert e.n_envs >= 1 and e.n_timesteps >= 1000 and e.residual >= 0


@pytest.mark.parametrize(("algo", "task"), ENTRIES, ids=[f"{a}-{t}" for a, t in ENTRIES])
def test_every_entry_trains_through_the_command(algo: str, task: str, tmp_path: Path) -> None:
    e = zoo.entry(algo, task)
    # A few hundred steps: off-policy learners start learning within them.
    extra = ["--hp", "learning_starts=64"] if "learning_starts" in e.hp else []
    argv = ["--task", task, "--algo", algo, "--timesteps", "300", "--n-envs", "4", "--eval-episodes", "1",
            "--curve-points", "1", "--curve-episodes", "1", "--out", str(tmp_path), "--name", "a", *extra]  # fmt: skip
    assert main(argv) == 0
    card = json.loads((tmp_path / "a" / "card.json").read_text())
    assert card["hyperparams_file"] == f"agents/hyperparams/{algo}.yml"
    assert card["hyperparams_entry"] == f"driveline_env/{task}"
    assert card["timesteps"] >= 300 and card["evaluation"]["finite"]
    assert card["action"].startswith("residual" if e.residual else "torque")
    assert card["learning_curve"]["episodes"] == 1
    steps = card["learning_curve"]["timesteps"]
    assert len(steps) >= 1 and steps[-1] == card["timesteps"] and np.all(np.diff(steps) > 0)
    assert "plateau" in card["plateau"]


def test_zoo_conventions(tmp_path: Path) -> None:
    raw = {
        "n_envs": 4,
        "policy": "MlpPolicy",
        "n_timesteps": 2e5,
        "normalize": "{'norm_obs': True, 'norm_reward': False}",
        "learning_rate": "lin_1e-3",
        "policy_kwargs": "dict(net_arch=[32, 32], activation_fn=nn.ReLU)",
        "env_wrapper": [{zoo.RESIDUAL: {"scale": 40.0}}],
        "noise_type": "normal",
        "noise_std": 0.3,
    }
    e = zoo.parse("td3", "driveline_env/TipIn-v0", raw)
    assert e.n_envs == 4 and e.n_timesteps == 200_000 and e.residual == 40.0
    assert e.normalize == {"norm_obs": True, "norm_reward": False}
    assert e.hp["learning_rate"](0.5) == pytest.approx(5e-4)  # the Zoo's linear schedule
    assert e.hp["learning_rate"](-0.01) == 0.0  # past n_timesteps (the last rollout's update): not uphill
    assert e.hp["policy_kwargs"]["net_arch"] == [32, 32] and e.hp["action_noise"] == 0.3
    assert "n_envs" not in e.hp and "env_wrapper" not in e.hp
    for bad, msg in [
        ({"frame_stack": 4}, "not supported"),
        ({"env_wrapper": "gymnasium.wrappers.TimeLimit"}, "env_wrapper 'gymnasium.wrappers.TimeLimit'"),
        ({"policy_kwargs": "dict(net_arch=__import__('os'))"}, "cannot read"),
        ({"noise_type": "ornstein-uhlenbeck"}, "only 'normal'"),
    ]:
        with pytest.raises(ValueError, match=msg):
            zoo.parse("td3", "driveline_env/TipIn-v0", bad)
    (tmp_path / "ppo.yml").write_text("driveline_env/TipIn-v0: {n_envs: 2}\n")
    with pytest.raises(KeyError, match="has no entry 'driveline_env/SpeedTracking-v1'"):
        zoo.entry("ppo", "SpeedTracking-v1", tmp_path)
    with pytest.raises(SystemExit, match="has no entry"):
        main(["--task", "SpeedTracking-v1", "--hyperparams", str(tmp_path), "--timesteps", "10"])


def test_the_residual_wrapper_is_the_vectorised_one() -> None:
    from driveline_agents.wrappers import ResidualAction, residual_torque

    env = ResidualAction(gym.make("driveline_env/TipIn-v0"), scale=100.0)
    obs, _ = env.reset(seed=3)
    spec = env.unwrapped.spec_dict
    for a in (0.0, 0.7, -1.0):
        want = residual_torque(obs[None, :], np.array([a], dtype=np.float32), spec, 100.0)[0]
        twin = gym.make("driveline_env/TipIn-v0")
        twin.reset(seed=3)
        ref = twin.step(want)
        got = env.step(np.array([a], dtype=np.float32))
        np.testing.assert_array_equal(got[0], ref[0])
        assert got[1] == ref[1]
        env.reset(seed=3)
    with pytest.raises(ValueError, match="positive number"):
        ResidualAction(gym.make("driveline_env/TipIn-v0"), scale=0.0)
