"""DrivelineVectorEnv.fork: a forked instance continues exactly as its source, in-process and over
gRPC (the same numbers both ways); bad forks are clear errors that change nothing."""

from __future__ import annotations

import numpy as np
import pytest

from driveline_env import DrivelineVectorEnv


def wobble(obs: np.ndarray, k: int, names: list[str]) -> np.ndarray:
    d = obs[:, names.index("demand")]
    a = 2.0 * (d + 100.0) / 500.0 - 1.0 + 0.3 * np.sin(0.37 * k + np.arange(len(d)))
    return a.astype(np.float32).reshape(-1, 1)


@pytest.mark.parametrize(
    ("task", "opts"),
    [("TipInRobust-v0", {"compensator": True}), ("SpeedTrackingRobust-v1", {}), ("TipIn-v0", {})],
)
@pytest.mark.parametrize("remote", [False, True])
def test_forked_lanes_continue_as_their_source(task: str, opts: dict, remote: bool, server: str) -> None:
    backend = f"grpc://{server}" if remote else None
    opts = {**opts, "episode_seconds": 0.3}
    src = DrivelineVectorEnv(task, 6, backend=backend, **opts)
    lanes = DrivelineVectorEnv(task, 8, backend=backend, **opts)
    names = src.observation_names
    obs, _ = src.reset(seed=3)
    lanes.reset(seed=50)
    for k in range(12):
        obs, *_ = src.step(wobble(obs, k, names))
    index = np.array([4, 4, 4, 0, 1, 2, 3, 5])
    lane_obs = lanes.fork(index, source=src)
    np.testing.assert_array_equal(lane_obs, obs[index])
    rows = []
    for k in range(12, 60):  # through the episode end at step 30 and the next episode
        a = wobble(obs, k, names)
        obs, r, term, trunc, info = src.step(a)
        lane_obs, lr, lterm, ltrunc, linfo = lanes.step(a[index])
        np.testing.assert_array_equal(lane_obs, obs[index])
        np.testing.assert_array_equal(lr, r[index])
        np.testing.assert_array_equal(ltrunc, trunc[index])
        np.testing.assert_array_equal(linfo["accel"], info["accel"][index])
        rows.append(lr)
    # Within one env: instance 2 into 0 and 5.
    obs2 = src.fork(2, [0, 5])
    np.testing.assert_array_equal(obs2[[0, 5]], np.stack([obs[2], obs[2]]))
    src.close()
    lanes.close()


def test_in_process_and_remote_forks_agree(server: str) -> None:
    out = []
    for backend in (None, f"grpc://{server}"):
        env = DrivelineVectorEnv("TipInRobust-v0", 4, backend=backend)
        obs, _ = env.reset(seed=7)
        for k in range(5):
            obs, *_ = env.step(np.full((4, 1), 0.1 * k, dtype=np.float32))
        env.fork(1, [0, 3])
        out.append(np.concatenate([env.step(np.full((4, 1), 0.2, dtype=np.float32))[1] for _ in range(20)]))
        env.close()
    np.testing.assert_array_equal(out[0], out[1])


@pytest.mark.parametrize("remote", [False, True])
def test_bad_forks_are_errors_that_change_nothing(remote: bool, server: str) -> None:
    backend = f"grpc://{server}" if remote else None
    env = DrivelineVectorEnv("TipIn-v0", 3, backend=backend)
    with pytest.raises(RuntimeError, match="reset"):
        env.fork(0, [1])
    env.reset(seed=1)
    before = env.get_state()
    with pytest.raises(ValueError, match="source index 3 is out of range"):
        env.fork(3, [1])
    with pytest.raises(ValueError, match="target index 9 is out of range"):
        env.fork(0, [9])
    with pytest.raises(ValueError, match="2 sources for 3 targets"):
        env.fork([0, 1], [0, 1, 2])
    with pytest.raises(ValueError, match=">= 0"):
        env.fork(-1, [1])
    with pytest.raises(TypeError, match="ints"):
        env.fork(0.5, [1])
    with pytest.raises(ValueError, match="at least one"):
        env.fork(0, [])
    other = DrivelineVectorEnv("TipIn-v0", 3, backend=backend, compensator=True)
    other.reset(seed=1)
    with pytest.raises(ValueError, match="another task or configuration"):
        env.fork(0, [1], source=other)
    with pytest.raises(TypeError, match="DrivelineVectorEnv"):
        env.fork(0, [1], source="env")
    assert env.get_state() == before
    other.close()
    env.close()


def test_fork_across_backends_is_refused(server: str) -> None:
    here = DrivelineVectorEnv("TipIn-v0", 2)
    there = DrivelineVectorEnv("TipIn-v0", 2, backend=f"grpc://{server}")
    here.reset(seed=0)
    there.reset(seed=0)
    with pytest.raises(ValueError, match="same backend"):
        here.fork(0, [1], source=there)
    here.close()
    there.close()
