"""Snapshots: ``get_state``/``set_state`` on every env class and backend continue bit-exactly,
across processes' worth of objects and between the in-process and gRPC backends; bad snapshots
are refused and change nothing."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest

import driveline_env  # noqa: F401 - registers the envs
from driveline_env import DrivelineVectorEnv
from driveline_env.sb3 import DrivelineVecEnv


def actions(k: int, n: int) -> np.ndarray:
    return np.sin(0.37 * k + 1.3 * np.arange(n, dtype=np.float32)).astype(np.float32).reshape(n, 1)


def trace(env: DrivelineVectorEnv, start: int, steps: int) -> list[np.ndarray]:
    out = []
    for k in range(start, start + steps):
        obs, rew, term, trunc, info = env.step(actions(k, env.num_envs))
        out += [obs, rew, term, trunc, info["jerk_rms_sq"]]
    return out


def assert_traces_equal(a: list[np.ndarray], b: list[np.ndarray]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize(
    "task, opts",
    [
        ("TipInRobust-v0", {"episode_seconds": 0.5, "compensator": True}),
        ("SpeedTrackingRobust-v0", {"episode_seconds": 0.5, "autoreset_mode": "same_step"}),
    ],
)
def test_vector_env_resumes_bit_exactly(task: str, opts: dict) -> None:
    env = DrivelineVectorEnv(task, 9, threads=2, **opts)
    env.reset(seed=4)
    trace(env, 0, 23)
    state = pickle.loads(pickle.dumps(env.get_state()))
    want = trace(env, 23, 80)  # through episode ends and autoresets
    other = DrivelineVectorEnv(task, 9, threads=1, **opts)
    other.reset(seed=1234)  # whatever it did before, the snapshot decides
    other.set_state(state)
    assert other.get_state() == state
    assert_traces_equal(trace(other, 23, 80), want)


def test_single_env_through_gym_make_resumes_bit_exactly() -> None:
    env = gym.make("driveline_env/TipIn-v0")
    env.reset(seed=3)
    for k in range(40):
        env.step(actions(k, 1)[0])
    state = env.unwrapped.get_state()
    want = [env.step(actions(k, 1)[0])[:4] for k in range(40, 90)]
    env.unwrapped.set_state(state)
    got = [env.step(actions(k, 1)[0])[:4] for k in range(40, 90)]
    for (o1, r1, t1, u1), (o2, r2, t2, u2) in zip(want, got, strict=True):
        np.testing.assert_array_equal(o1, o2)
        assert (r1, t1, u1) == (r2, t2, u2)


def test_sb3_vec_env_resumes_bit_exactly() -> None:
    venv = DrivelineVecEnv("driveline_env/TipIn-v0", n_envs=4, seed=2, episode_seconds=0.3)
    venv.reset()
    for k in range(10):
        venv.step(actions(k, 4))
    state = venv.get_state()
    want = [venv.step(actions(k, 4))[:3] for k in range(10, 50)]
    venv.set_state(state)
    got = [venv.step(actions(k, 4))[:3] for k in range(10, 50)]
    for a, b in zip(want, got, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)


def test_bad_snapshots_raise_and_change_nothing() -> None:
    env = DrivelineVectorEnv("TipIn-v0", 3)
    env.reset(seed=0)
    trace(env, 0, 5)
    good = env.get_state()
    other = DrivelineVectorEnv("TipIn-v0", 3, lag_tau=0.02)
    other.reset(seed=0)
    kept = other.get_state()
    with pytest.raises(ValueError, match="another task or configuration"):
        other.set_state(good)
    with pytest.raises(ValueError, match="instances"):
        DrivelineVectorEnv("TipIn-v0", 4).set_state(good)
    corrupt = bytearray(good)
    corrupt[len(good) // 2] ^= 0x10
    with pytest.raises(ValueError, match="checksum"):
        env.set_state(bytes(corrupt))
    with pytest.raises(ValueError, match="truncated"):
        env.set_state(b"")
    with pytest.raises(TypeError, match="bytes"):
        env.set_state("not bytes")  # type: ignore[arg-type]
    assert other.get_state() == kept
    assert env.get_state() == good


def test_snapshots_move_between_backends(server: str) -> None:
    """In-process → gRPC → in-process: the bytes are the same and the trajectory continues."""
    opts = {"episode_seconds": 0.4, "autoreset_mode": "same_step"}
    local = DrivelineVectorEnv("TipInRobust-v0", 5, **opts)
    remote = DrivelineVectorEnv("TipInRobust-v0", 5, backend=f"grpc://{server}", **opts)
    local.reset(seed=21)
    remote.reset(seed=99)
    trace(local, 0, 17)
    remote.set_state(local.get_state())
    assert remote.get_state() == local.get_state()
    assert_traces_equal(trace(remote, 17, 30), trace(local, 17, 30))
    back = DrivelineVectorEnv("TipInRobust-v0", 5, **opts)
    back.set_state(remote.get_state())
    assert_traces_equal(trace(back, 47, 30), trace(local, 47, 30))
    with pytest.raises(ValueError, match="checksum"):
        remote.set_state(local.get_state()[:-1] + b"\0")
    remote.close()
