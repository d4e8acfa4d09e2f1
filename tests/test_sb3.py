"""stable-baselines3: the native VecEnv and its conformance."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env

import driveline_env
from driveline_env.sb3 import DrivelineVecEnv


@pytest.mark.parametrize("env_id", driveline_env.TASK_IDS)
def test_sb3_check_env(env_id: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # Gymnasium's own warning for an id with a newer version (SpeedTracking-v0): expected.
        warnings.filterwarnings("ignore", r".*is out of date.*", DeprecationWarning)
        check_env(gym.make(env_id).unwrapped, warn=True, skip_render_check=True)


def test_vec_env_same_step_semantics() -> None:
    venv = DrivelineVecEnv("driveline_env/TipIn-v0", n_envs=3, episode_seconds=0.02)
    venv.seed(11)
    obs = venv.reset()
    assert obs.shape == (3, 7)
    venv.step(np.zeros((3, 1)))
    obs, rew, dones, infos = venv.step(np.zeros((3, 1)))
    assert dones.all() and rew.dtype == np.float32
    for info in infos:
        assert info["TimeLimit.truncated"] is True
        assert info["terminal_observation"].shape == (7,)
        assert not np.array_equal(info["terminal_observation"], obs[0])
    # Seeds set by seed() apply to the next reset, once.
    venv.seed(11)
    again = venv.reset()
    fresh = DrivelineVecEnv("TipIn-v0", n_envs=3)
    fresh.seed(11)
    np.testing.assert_array_equal(again, fresh.reset())
    # A seed the batch cannot take is refused by seed() itself, and the ones set before stay.
    fresh.seed(11)
    with pytest.raises(ValueError, match="seed must be in"):
        fresh.seed(-1)
    np.testing.assert_array_equal(fresh.reset(), again)
    assert venv.env_is_wrapped(gym.Wrapper) == [False] * 3
    assert venv.get_attr("render_mode") == [None] * 3
    with pytest.raises(AttributeError):
        venv.get_attr("nope")
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((2, 1)))


def test_short_ppo_run_completes() -> None:
    venv = DrivelineVecEnv("driveline_env/TipIn-v0", n_envs=16, seed=0)
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=128, n_epochs=1, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=2048)
    obs = venv.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (16, 1) and np.all(np.abs(action) <= 1.0)


def test_info_fields_select_the_info_dicts() -> None:
    full = DrivelineVecEnv("TipIn-v0", n_envs=4, seed=2, episode_seconds=0.03)
    some = DrivelineVecEnv("TipIn-v0", n_envs=4, seed=2, episode_seconds=0.03, info_fields=("accel", "jerk_peak"))
    none = DrivelineVecEnv("TipIn-v0", n_envs=4, seed=2, episode_seconds=0.03, info_fields=())
    try:
        for v in (full, some, none):
            v.reset()
        a = np.zeros((4, 1), np.float32)
        for k in range(3):
            (o1, r1, _, i1), (_, r2, _, i2), (o3, _, _, i3) = full.step(a), some.step(a), none.step(a)
            np.testing.assert_array_equal(o1, o3)
            np.testing.assert_array_equal(r1, r2)
            assert set(i1[0]) >= set(full.info_names)
            for j in range(4):
                assert i2[j]["accel"] == i1[j]["accel"] and i2[j]["jerk_peak"] == i1[j]["jerk_peak"]
            extra = {"terminal_observation", "TimeLimit.truncated"} if k == 2 else set()
            assert all(set(i) == {"accel", "jerk_peak"} | extra for i in i2)
            assert all(set(i) == extra for i in i3)
        np.testing.assert_array_equal(i3[0]["terminal_observation"], i1[0]["terminal_observation"])
    finally:
        for v in (full, some, none):
            v.close()
    with pytest.raises(ValueError, match="unknown info field"):
        DrivelineVecEnv("TipIn-v0", n_envs=2, info_fields=("nope",))
