"""The gRPC backend against a real `driveline serve` process on 127.0.0.1 and a free port:
bit-identical parity with the in-process backend, errors, health, reflection, fresh stubs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import grpc
import gymnasium as gym
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

import driveline_env
from driveline_env import DrivelineVectorEnv
from driveline_env._proto import driveline_pb2 as pb
from driveline_env._proto import driveline_pb2_grpc as pb_grpc
from driveline_env.options import close_batch, open_batch
from driveline_env.remote import ResourceExhaustedError
from driveline_env.sb3 import DrivelineVecEnv

ROOT = Path(__file__).resolve().parents[1]


def run(venv: DrivelineVectorEnv, steps: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    out = [venv.reset(seed=seed)[0]]
    for _ in range(steps):
        obs, rew, term, trunc, info = venv.step(rng.uniform(-1.1, 1.1, (venv.num_envs, 1)))
        out += [obs, rew, term, trunc]
        if "final_obs" in info:
            out.append(np.stack([o for o in info["final_obs"] if o is not None]))
    return out


@pytest.mark.parametrize(
    "task, mode, stream",
    [
        ("TipIn-v0", "next_step", True),
        ("TipInRobust-v0", "same_step", True),
        ("SpeedTracking-v0", "same_step", False),
        ("SpeedTrackingRobust-v0", "next_step", False),
    ],
)
def test_parity_with_in_process(server: str, task: str, mode: str, stream: bool) -> None:
    backend = f"grpc://{server}" + ("" if stream else "?stream=0")
    opts = {"episode_seconds": 0.2, "autoreset_mode": mode}
    local = DrivelineVectorEnv(task, 6, **opts)
    remote = DrivelineVectorEnv(task, 6, backend=backend, **opts)
    assert remote.spec_dict == local.spec_dict
    a, b = run(local, 50, 9), run(remote, 50, 9)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    remote.close()


@pytest.mark.parametrize("stream", [True, False])
def test_parity_of_a_large_batch(server: str, stream: bool) -> None:
    """1 500 instances: responses of about 200 KB, in 1 MiB frames to the native client and in
    HTTP/2's default 16 KiB ones to grpcio, the same numbers either way."""
    backend = f"grpc://{server}" + ("" if stream else "?stream=0")
    opts = {"episode_seconds": 0.1, "autoreset_mode": "same_step"}
    local = DrivelineVectorEnv("TipIn-v0", 1500, **opts)
    remote = DrivelineVectorEnv("TipIn-v0", 1500, backend=backend, **opts)
    a, b = run(local, 25, 3), run(remote, 25, 3)
    assert len(a) == len(b) > 1 + 25 * 4, "final observations came as well"
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    remote.close()


@pytest.mark.parametrize("task", ["TipIn-v0", "SpeedTrackingRobust-v0"])
def test_compensated_parity_with_in_process(server: str, task: str) -> None:
    opts = {"episode_seconds": 0.3, "compensator": True, "omega_b": 35.0}
    local = DrivelineVectorEnv(task, 5, **opts)
    remote = DrivelineVectorEnv(task, 5, backend=f"grpc://{server}", **opts)
    assert remote.spec_dict == local.spec_dict
    assert local.config["compensator"] is True and remote.config["compensator"] is True
    assert remote.config["omega_b"] == 35.0
    for x, y in zip(run(local, 40, 3), run(remote, 40, 3), strict=True):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="compensator"):
        DrivelineVectorEnv(task, 2, backend=f"grpc://{server}", compensator="yes")
    with pytest.raises(ValueError, match="omega_b"):
        DrivelineVectorEnv(task, 2, backend=f"grpc://{server}", compensator=True, omega_b=-1.0)
    remote.close()


@pytest.mark.parametrize(
    "task, scenario",
    [
        ("TipIn-v0", {"t0": 10.0, "t1": 300.0, "onset": 0.2, "zeta": 0.7, "omega_n": 3.0}),
        ("SpeedTracking-v0", {"points": [[0.0, 0.0], [1.0, 0.0], [3.0, 4.0]]}),
    ],
)
def test_fixed_scenarios_over_grpc(server: str, task: str, scenario: dict) -> None:
    local = DrivelineVectorEnv(task, 3, episode_seconds=0.3, scenario=scenario)
    remote = DrivelineVectorEnv(task, 3, backend=f"grpc://{server}", episode_seconds=0.3, scenario=scenario)
    assert local.config["scenario"] == remote.config["scenario"]
    for x, y in zip(run(local, 30, 5), run(remote, 30, 5), strict=True):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="scenario"):
        DrivelineVectorEnv(task, 2, backend=f"grpc://{server}", scenario={"bogus": 1})
    remote.close()


def test_gym_make_and_sb3_over_grpc(server: str) -> None:
    env = gym.make("driveline_env/TipInRobust-v0", backend=f"grpc://{server}")
    here = gym.make("driveline_env/TipInRobust-v0")
    for e in (env, here):
        e.reset(seed=4)
    for _ in range(30):
        a, b = env.step(np.array([0.3], dtype=np.float32)), here.step(np.array([0.3], dtype=np.float32))
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:4] == b[1:4]
    env.close()
    venv = DrivelineVecEnv("TipIn-v0", n_envs=4, seed=2, backend=f"grpc://{server}", episode_seconds=0.05)
    ref = DrivelineVecEnv("TipIn-v0", n_envs=4, seed=2, episode_seconds=0.05)
    np.testing.assert_array_equal(venv.reset(), ref.reset())
    for _ in range(7):
        ra, rb = venv.step(np.full((4, 1), 0.1)), ref.step(np.full((4, 1), 0.1))
        for x, y in zip(ra[:3], rb[:3], strict=True):
            np.testing.assert_array_equal(x, y)
        for ia, ib in zip(ra[3], rb[3], strict=True):
            assert ia.keys() == ib.keys()
    venv.close()


@pytest.mark.parametrize("stream", [True, False])
def test_sb3_info_fields_are_the_columns_the_server_sends(server: str, stream: bool) -> None:
    """``info_fields`` go to the server, whose responses carry only those info columns (none for
    ``()``); the info dicts are the in-process ones, and a bad selection is a ValueError on both
    backends."""
    backend = f"grpc://{server}" + ("" if stream else "?stream=0")
    for fields in [("jerk_peak", "accel"), ()]:
        venv = DrivelineVecEnv("TipIn-v0", n_envs=3, seed=5, backend=backend, info_fields=fields, episode_seconds=0.05)
        ref = DrivelineVecEnv("TipIn-v0", n_envs=3, seed=5, info_fields=fields, episode_seconds=0.05)
        assert venv._batch.info_fields == list(fields) and len(ref._batch.info_fields) == len(ref.info_names)
        np.testing.assert_array_equal(venv.reset(), ref.reset())
        ends = 0
        for k in range(8):  # over an episode's end (5 steps)
            actions = np.full((3, 1), 0.2 * k - 0.7)
            ra, rb = venv.step(actions), ref.step(actions)
            for x, y in zip(ra[:3], rb[:3], strict=True):
                np.testing.assert_array_equal(x, y)
            for ia, ib in zip(ra[3], rb[3], strict=True):
                assert ia.keys() == ib.keys() and set(fields) <= ia.keys()
                for key in ia:
                    np.testing.assert_array_equal(ia[key], ib[key])
            ends += int(ra[2].sum())
        assert ends == 3
        info = venv._batch.step(np.zeros(3, dtype=np.float32))[4]
        assert info.shape == (3, len(fields)) and info.dtype == np.float64
        venv.close()
    bad_selections = [(["accel", "nope"], 'unknown info field "nope"'), (["accel"] * 2, "twice")]
    for bad, match in [*bad_selections, ("accel", "string")]:
        for b in (backend, None):
            with pytest.raises(ValueError, match=match):
                DrivelineVecEnv("TipIn-v0", n_envs=2, backend=b, info_fields=bad)


@pytest.mark.parametrize("stream", [True, False])
def test_vector_env_info_fields_on_both_backends(server: str, stream: bool) -> None:
    """``DrivelineVectorEnv(info_fields=...)``: the info dict holds those fields (and their
    masks, final infos included), with the same values in-process and over gRPC."""
    backend = f"grpc://{server}" + ("" if stream else "?stream=0")
    opts = {"episode_seconds": 0.05, "autoreset_mode": "same_step"}
    for fields in [("engine_torque", "accel"), ()]:
        envs = [DrivelineVectorEnv("TipIn-v0", 3, backend=b, info_fields=fields, **opts) for b in (None, backend)]
        for e in envs:
            e.reset(seed=8)
            assert e.info_fields == list(fields)
        finals = 0
        for k in range(7):  # over an episode's end (5 steps)
            actions = np.full((3, 1), 0.3 * k - 0.9)
            (*a, ia), (*b, ib) = (e.step(actions) for e in envs)
            for x, y in zip(a, b, strict=True):
                np.testing.assert_array_equal(x, y)
            plain = {f for f in ia if not f.startswith("_")} - {"final_obs", "final_info"}
            assert plain == set(fields) and ia.keys() == ib.keys()
            for f in fields:
                np.testing.assert_array_equal(ia[f], ib[f])
                assert ia["_" + f].all()
            if "final_info" in ia:
                finals += 1
                assert ia["final_info"].keys() == {*fields, *("_" + f for f in fields)}
                for f in fields:
                    np.testing.assert_array_equal(ia["final_info"][f], ib["final_info"][f])
        assert finals == 1
        for e in envs:
            e.close()


@pytest.mark.parametrize("stream", [True, False])
def test_final_observations_only_on_steps_where_an_instance_ended(server: str, stream: bool) -> None:
    """Same-step autoreset: a batch step's final observations are None but on a step in which
    an instance ended, on both backends (the server sends them only then)."""
    backend = f"grpc://{server}" + ("" if stream else "?stream=0")
    opts = {"episode_seconds": 0.02, "autoreset_mode": "same_step"}
    batches = [open_batch("TipIn-v0", 3, opts, seed=2, backend=b) for b in (None, backend)]
    for b in batches:
        b.reset(None, None)
    for k in range(5):  # episodes of two steps: ends on steps 1 and 3
        (*a, fa), (*b, fb) = (batch.step(np.full(3, 0.4, dtype=np.float32)) for batch in batches)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
        if k % 2 == 1:
            assert a[3].all() and fa is not None and fb is not None
            np.testing.assert_array_equal(fa[0], fb[0])
            np.testing.assert_array_equal(fa[1], fb[1])
            assert fa[1].all()
        else:
            assert not a[3].any() and fa is None and fb is None
    for b in batches:
        close_batch(b, "test")


@pytest.mark.parametrize("backend", ["inprocess", "stream", "unary"])
def test_closed_envs_raise_closed_environment_error(server: str, backend: str) -> None:
    """Every env class, on every backend: after ``close()`` any use raises Gymnasium's
    ``ClosedEnvironmentError`` (in-process the batch went on working; remotely each call failed
    its own way), and closing again does nothing. A remote batch is freed on the server."""
    b = {"inprocess": None, "stream": f"grpc://{server}", "unary": f"grpc://{server}?stream=0"}[backend]
    vec = DrivelineVectorEnv("TipIn-v0", 2, backend=b)
    single = driveline_env.DrivelineEnv(backend=b)
    sb3 = DrivelineVecEnv("TipIn-v0", n_envs=2, backend=b)
    vec.reset(seed=0), single.reset(seed=0), sb3.reset()
    ids = [e._batch.batch_id for e in (vec, single, sb3)] if b else []
    for e in (vec, single, sb3):
        e.close()
        e.close()
    uses = [
        lambda: vec.step(np.zeros(2)),
        lambda: vec.reset(seed=1),
        vec.get_state,
        vec.plant_state,
        lambda: single.step(0.0),
        single.reset,
        lambda: sb3.step(np.zeros((2, 1))),
        sb3.reset,
        lambda: sb3.set_state(b"x"),
    ]
    for use in uses:
        with pytest.raises(gym.error.ClosedEnvironmentError, match="is closed"):
            use()
    if ids:
        listed = pb_grpc.DrivelineEnvStub(grpc.insecure_channel(server)).ListBatches(pb.ListBatchesRequest())
        assert not set(ids) & {s.batch_id for s in listed.batches}


def test_backend_urls_are_parsed_strictly() -> None:
    """Everything a backend URL says is used or refused: no port, a path, credentials or an unknown
    query option were ignored (a typo such as ``?strem=0`` silently kept the stream)."""
    from driveline_env.remote import parse_backend

    assert parse_backend("grpc://127.0.0.1:50051") == ("127.0.0.1:50051", True, False)
    assert parse_backend("grpcs://[::1]:1/?stream=0") == ("[::1]:1", False, True)
    for url, match in [
        ("grpc://127.0.0.1:50051?strem=0", r"unknown option\(s\) \['strem'\]; known: stream"),
        ("grpc://127.0.0.1", "give the server's port"),
        ("grpc://127.0.0.1:99999", "give the server's port"),
        ("grpc://:50051", "must look like"),
        ("grpc://h:1/v1", "nothing may follow HOST:PORT"),
        ("grpc://user:secret@h:1", "no credentials in the URL"),
        ("grpc://h:1?stream=0&stream=1", "stream must be 0 or 1"),
    ]:
        with pytest.raises(ValueError, match=match):
            parse_backend(url)
        with pytest.raises(ValueError, match=match):
            DrivelineVectorEnv("TipIn-v0", 2, backend=url)


def test_errors_become_python_exceptions(server: str) -> None:
    backend = f"grpc://{server}"
    with pytest.raises(ValueError, match="Ks"):
        DrivelineVectorEnv("TipIn-v0", 2, backend=backend, params={"Ks": -1.0})
    with pytest.raises(ValueError, match="unknown option `colour`"):
        DrivelineVectorEnv("TipIn-v0", 2, backend=backend, colour=1)
    with pytest.raises(ValueError, match="lag_tau"):
        DrivelineVectorEnv("TipIn-v0", 2, backend=backend, lag_tau="slow")
    with pytest.raises(ValueError, match="unknown task"):
        DrivelineVectorEnv("Nope-v0", 2, backend=backend)
    # The options are validated once, by the engine's parser, before a request is sent: the same
    # messages as in-process (NaN once reached the server as JSON null, "the default"; the server
    # refuses it by name too, server/tests/grpc.rs).
    for bad in [{"lag_tau": float("nan")}, {"reward_weights": {"speed": 1.0}}, {"scenario": {"t0": 0.1}},
                {"delay_steps": 101}, {"observe": "all"}, {"compensator": 1}]:  # fmt: skip
        with pytest.raises(ValueError) as local:
            DrivelineVectorEnv("TipIn-v0", 2, **bad)
        with pytest.raises(ValueError) as remote:
            DrivelineVectorEnv("TipIn-v0", 2, backend=backend, **bad)
        assert str(remote.value) == str(local.value) and next(iter(bad)) in str(local.value), bad
    with pytest.raises(ResourceExhaustedError, match="max-envs"):
        DrivelineVectorEnv("TipIn-v0", 6000, backend=backend)
    with pytest.raises(ValueError, match="backend"):
        DrivelineVectorEnv("TipIn-v0", 2, backend="http://x")
    # Sizes past the proto's uint32 and bad thread counts say so (they were a protobuf "Value out
    # of range" and silently ignored).
    with pytest.raises(ValueError, match=r"num_envs must be in 1\.\.=4294967295 over gRPC, got 1099511627776"):
        DrivelineVectorEnv("TipIn-v0", 2**40, backend=backend)
    with pytest.raises(ValueError, match="threads must be at least 1"):
        DrivelineVectorEnv("TipIn-v0", 2, backend=backend, threads=0)
    venv = DrivelineVectorEnv("TipIn-v0", 2, backend=backend, autoreset_mode="disabled", episode_seconds=0.01)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 1)))
    venv.reset(seed=0)
    venv.step(np.zeros((2, 1)))
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 1)))
    venv.reset(options={"reset_mask": np.array([True, True])})
    # A wrong action count reaches the server when the client-side check is bypassed.
    with pytest.raises(ValueError, match="actions"):
        venv._batch.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match="finite"):
        venv._batch.step(np.array([0.0, np.nan], dtype=np.float32))
    venv.step(np.zeros((2, 1)))  # the stream reopens after an error
    batch_id = venv._batch.batch_id
    venv.close()
    stub = pb_grpc.DrivelineEnvStub(grpc.insecure_channel(server))
    with pytest.raises(grpc.RpcError) as e:
        stub.Reset(pb.ResetRequest(batch_id=batch_id))
    assert e.value.code() == grpc.StatusCode.NOT_FOUND


def test_native_step_stream_errors(server: str) -> None:
    """The extension's StepStream client: a batch freed under it, a dead address, bad arguments."""
    venv = DrivelineVectorEnv("TipIn-v0", 2, backend=f"grpc://{server}")
    venv.reset(seed=0)
    venv.step(np.zeros((2, 1)))
    stub = pb_grpc.DrivelineEnvStub(grpc.insecure_channel(server))
    stub.CloseBatch(pb.CloseBatchRequest(batch_id=venv._batch.batch_id))
    for _ in range(2):  # the failed stream is replaced, and fails the same way
        with pytest.raises(LookupError, match="batch"):
            venv.step(np.zeros((2, 1)))
    venv.close()
    with pytest.raises(driveline_env._core.RpcError) as e:
        driveline_env._core.StepStream("127.0.0.1:1", "b", 1, 8, 2.0)
    assert e.value.args[0] == "UNAVAILABLE"
    with pytest.raises(ValueError, match="timeout"):
        driveline_env._core.StepStream(server, "b", 1, 8, float("nan"))
    with pytest.raises(ValueError, match="address"):
        driveline_env._core.StepStream("not an address", "b", 1, 8, 1.0)
    closed = driveline_env._core.StepStream(server, "b", 1, 8, 1.0)
    closed.close()
    closed.close()
    with pytest.raises(driveline_env._core.RpcError, match="closed"):
        closed.step(np.zeros(1, dtype=np.float32))


def test_health_and_reflection_answer(server: str) -> None:
    channel = grpc.insecure_channel(server)
    health = health_pb2_grpc.HealthStub(channel)
    reply = health.Check(health_pb2.HealthCheckRequest(service="driveline.v1.DrivelineEnv"))
    assert reply.status == health_pb2.HealthCheckResponse.SERVING
    refl = reflection_pb2_grpc.ServerReflectionStub(channel)
    responses = refl.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")]))
    names = {s.name for s in next(responses).list_services_response.service}
    assert {"driveline.v1.DrivelineEnv", "grpc.health.v1.Health"} <= names
    spec = pb_grpc.DrivelineEnvStub(channel).GetSpec(pb.GetSpecRequest(task="TipIn-v0")).spec
    assert [c.name for c in spec.observation.channels][:3] == ["engine_speed", "wheel_speed", "accel"]


def test_simulate_over_grpc_matches(server: str) -> None:
    stub = pb_grpc.DrivelineEnvStub(grpc.insecure_channel(server))
    reply = stub.Simulate(
        pb.SimulateRequest(step=pb.StepInput(to=100.0, zeta=0.8, omega_n=3.0), duration=1.0, rate=100)
    )
    data = np.asarray(reply.data.data).reshape(tuple(reply.data.shape))
    local = driveline_env.simulate(100.0, filter=(0.8, 3.0), duration=1.0, rate=100.0)
    assert list(reply.columns) == list(local)
    for j, name in enumerate(reply.columns):
        np.testing.assert_array_equal(data[:, j], local[name])


def test_unary_step_decodes_the_raw_per_instance_values() -> None:
    # The grpcio path's reading of `rewards_raw` and `flags_raw` (bit 0 terminated, 1 truncated,
    # 2 final), on crafted responses: the parity tests above see few of the combinations.
    from driveline_env.remote import _flags, _values

    rewards = np.array([-0.0, 1e-300, -7.5])
    assert _values([], rewards.astype("<f8").tobytes(), np.float64).tobytes() == rewards.tobytes()
    resp = pb.StepResponse(flags_raw=bytes([1 | 4, 2, 1 | 2 | 4]))
    term, trunc, final = _flags(resp, has_finals=True)
    assert term.tolist() == [True, False, True] and trunc.tolist() == [False, True, True]
    assert final.tolist() == [True, False, True]
    assert _flags(pb.StepResponse(flags_raw=bytes([1, 0])), has_finals=False)[2].size == 0
    for raw, has_finals, truncated in [(bytes([8]), True, []), (bytes([4]), False, []), (b"\x01", True, [True])]:
        with pytest.raises(ConnectionError, match="flags_raw"):
            _flags(pb.StepResponse(flags_raw=raw, truncated=truncated), has_finals=has_finals)
    with pytest.raises(ConnectionError, match="both data and raw"):
        _values([1.0], b"\x00" * 8, np.float64)
    with pytest.raises(ConnectionError, match="12 raw bytes"):
        _values([], b"\x00" * 12, np.float64)


def test_committed_stubs_are_fresh() -> None:
    done = subprocess.run([sys.executable, str(ROOT / "py_env" / "tools" / "gen_proto.py"), "--check"])
    assert done.returncode == 0, "regenerate with: .venv/bin/python py_env/tools/gen_proto.py"


def test_bearer_token_authentication(driveline_bin, tmp_path, monkeypatch) -> None:
    token_file = tmp_path / "token"
    token_file.write_text("  tok-12345\n")
    proc = subprocess.Popen(
        [str(driveline_bin), "serve", "--listen", "127.0.0.1:0", "--auth-token-file", str(token_file)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        address = proc.stdout.readline().strip().rsplit(" ", 1)[-1]
        backend = f"grpc://{address}"
        monkeypatch.delenv("DRIVELINE_AUTH_TOKEN", raising=False)
        with pytest.raises(PermissionError, match="Bearer"):
            DrivelineVectorEnv("TipIn-v0", 2, backend=backend)
        monkeypatch.setenv("DRIVELINE_AUTH_TOKEN", "tok-1234")
        with pytest.raises(PermissionError, match="wrong bearer token"):
            DrivelineVectorEnv("TipIn-v0", 2, backend=backend)
        monkeypatch.setenv("DRIVELINE_AUTH_TOKEN", "tok-12345")
        remote = DrivelineVectorEnv("TipIn-v0", 2, backend=backend)
        local = DrivelineVectorEnv("TipIn-v0", 2)
        try:
            a, b = remote.reset(seed=3)[0], local.reset(seed=3)[0]
            np.testing.assert_array_equal(a, b)
            act = np.full((2, 1), 0.2, np.float32)
            np.testing.assert_array_equal(remote.step(act)[0], local.step(act)[0])
        finally:
            remote.close()
            local.close()
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0
    # A token file that is empty is refused at start.
    token_file.write_text("\n")
    bad = subprocess.run(
        [str(driveline_bin), "serve", "--auth-token-file", str(token_file)], capture_output=True, text=True
    )
    assert bad.returncode != 0 and "printable ASCII" in bad.stderr


def test_server_stop_and_message_limit_give_clear_errors(driveline_bin) -> None:
    proc = subprocess.Popen(
        [str(driveline_bin), "serve", "--listen", "127.0.0.1:0", "--max-message-mib", "1"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        backend = "grpc://" + proc.stdout.readline().strip().rsplit(" ", 1)[-1]
        with pytest.raises(ResourceExhaustedError, match="max-message-mib"):
            DrivelineVectorEnv("TipIn-v0", 300_000, backend=backend)
        env = DrivelineVectorEnv("TipIn-v0", 2, backend=backend)
        env.reset(seed=0)
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0
    # The server is gone: a clear ConnectionError at once, not a hang.
    with pytest.raises(ConnectionError, match="UNAVAILABLE"):
        env.step(np.zeros((2, 1), np.float32))


def test_a_forked_child_gets_a_clear_error_and_the_parent_keeps_its_batch(server: str) -> None:
    import multiprocessing as mp

    venv = DrivelineVectorEnv("TipIn-v0", 2, backend=f"grpc://{server}")
    venv.reset(seed=0)
    before = venv.step(np.zeros((2, 1)))[0]
    ctx = mp.get_context("fork")
    out = ctx.Queue()
    child = ctx.Process(target=_step_in_child, args=(venv, out))
    child.start()
    child.join(60)
    assert child.exitcode == 0, "the child neither hangs nor crashes, on stepping or at exit"
    messages = out.get(timeout=5)
    assert len(messages) == 3 and all("does not survive a fork" in m for m in messages), messages
    # The child let go of its copies without closing the parent's batch or connection.
    after = venv.step(np.zeros((2, 1)))[0]
    assert after.shape == before.shape
    venv.close()


def _step_in_child(venv: DrivelineVectorEnv, out) -> None:
    messages = []
    for call in (lambda: venv.step(np.zeros((2, 1))), lambda: venv.reset(seed=1), venv.get_state):
        try:
            call()
            messages.append("stepped")
        except RuntimeError as e:
            messages.append(str(e))
    out.put(messages)
    venv.close()
