"""Snapshots: ``get_state``/``set_state`` on every env class and backend continue bit-exactly,
across processes' worth of objects and between the in-process and gRPC backends; bad snapshots
are refused and change nothing."""

from __future__ import annotations

import copy
import pickle

import grpc
import gymnasium as gym
import numpy as np
import pytest

import driveline_env  # noqa: F401 - registers the envs
from driveline_env import DrivelineVectorEnv, _core
from driveline_env._proto import driveline_pb2 as pb
from driveline_env._proto import driveline_pb2_grpc as pb_grpc
from driveline_env.remote import RemoteBatch, _restored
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


def twins(env: object) -> list:
    """The env through pickle and through ``copy.deepcopy``."""
    return [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]


def batch_ids(server: str) -> set[str]:
    listed = pb_grpc.DrivelineEnvStub(grpc.insecure_channel(server)).ListBatches(pb.ListBatchesRequest())
    return {b.batch_id for b in listed.batches}


@pytest.mark.parametrize("backend", ["inprocess", "stream", "unary"])
def test_envs_pickle_and_copy_into_twins_that_go_on_alone(server: str, backend: str) -> None:
    """pickle and ``copy.deepcopy`` of every env class make a new batch (on the same server, over
    gRPC) restored from the env's snapshot: the twin continues bit-exactly, stepping it leaves the
    original where it was, and it keeps the original's options and info selection. (Before, each
    raised "cannot pickle 'driveline_env._core.BatchEnv' object".)"""
    b = {"inprocess": None, "stream": f"grpc://{server}", "unary": f"grpc://{server}?stream=0"}[backend]
    opts = {"episode_seconds": 0.3, "compensator": True, "autoreset_mode": "same_step"}
    vec = DrivelineVectorEnv("TipInRobust-v0", 3, backend=b, info_fields=["jerk_rms_sq"], **opts)
    vec.reset(seed=7)
    trace(vec, 0, 9)
    kept = vec.get_state()
    copies = twins(vec)
    got = [trace(t, 9, 40) for t in copies]  # through episode ends
    assert vec.get_state() == kept
    want = trace(vec, 9, 40)
    for g, t in zip(got, copies, strict=True):
        assert_traces_equal(g, want)
        assert t.info_fields == ["jerk_rms_sq"] and t.config == vec.config
    if b:
        ids = {vec._batch.batch_id, *(t._batch.batch_id for t in copies)}
        assert len(ids) == 3 and ids <= batch_ids(server)
        for t in copies:
            t.close()
        assert not ids - {vec._batch.batch_id} & batch_ids(server)

    single = gym.make("driveline_env/TipIn-v0", backend=b)  # with gym.make's wrappers
    single.reset(seed=3)
    for k in range(12):
        single.step(actions(k, 1)[0])
    kept = single.unwrapped.get_state()
    for t in twins(single):
        single.unwrapped.set_state(kept)
        for k in range(12, 30):
            (o1, *r1), (o2, *r2) = t.step(actions(k, 1)[0]), single.step(actions(k, 1)[0])
            np.testing.assert_array_equal(o1, o2)
            assert r1 == r2
        t.close()

    sb3 = DrivelineVecEnv("TipIn-v0", n_envs=2, seed=1, backend=b, episode_seconds=0.2)
    sb3.reset()
    kept = sb3.get_state()
    for t in twins(sb3):
        sb3.set_state(kept)
        for k in range(30):
            for x, y in zip(t.step(actions(k, 2))[:3], sb3.step(actions(k, 2))[:3], strict=True):
                np.testing.assert_array_equal(x, y)
        t.close()

    for e in (vec, single, sb3):
        e.close()
        for t in twins(e):  # a closed env copies into a closed one
            with pytest.raises(gym.error.ClosedEnvironmentError, match="is closed"):
                t.reset()


def test_batch_copies_keep_threads_and_refuse_what_does_not_fit(server: str) -> None:
    """A batch's copy keeps its thread count and options; a state that does not fit the batch it
    names is a ValueError, and a remote one frees the batch it made for it."""
    b = _core.BatchEnv("TipIn-v0", 2, 0, '{"lag_tau": 0.02}', 2)
    b.reset(None, None)
    for t in twins(b):
        assert (t.threads, t.config, t.get_state()) == (b.threads, b.config, b.get_state())
    with pytest.raises(ValueError, match="truncated"):
        _core.BatchEnv._from_state("TipIn-v0", 2, "{}", 1, b"")
    with pytest.raises(ValueError, match="another task or configuration"):
        _core.BatchEnv._from_state("TipIn-v0", 2, "{}", 1, b.get_state())
    remote = RemoteBatch(server, "TipIn-v0", 2, {"lag_tau": 0.02})
    remote.reset()
    before = batch_ids(server)
    twin = pickle.loads(pickle.dumps(remote))
    assert twin.__reduce__()[1][0] == (server, "TipIn-v0", 2, {"lag_tau": 0.02})
    with pytest.raises(ValueError, match="instances"):
        _restored((server, "TipIn-v0", 3, {"lag_tau": 0.02}), {}, remote.get_state())
    assert batch_ids(server) - before == {twin.batch_id}  # the refused one is freed
    twin.close()
    remote.close()
