"""Faults and security against real `driveline serve` processes: TLS, deadlines, a client killed
mid-stream, SIGTERM draining an in-flight call and ending idle step streams, and server memory
returning to its baseline."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import grpc
import numpy as np
import pytest

from driveline_env import DrivelineVectorEnv
from driveline_env._proto import driveline_pb2 as pb
from driveline_env._proto import driveline_pb2_grpc as pb_grpc

ROOT = Path(__file__).resolve().parents[1]
TLS = ROOT / "tests" / "data" / "tls"


def steps(env: DrivelineVectorEnv, n: int) -> list[np.ndarray]:
    env.reset(seed=5)
    out = []
    for k in range(n):
        obs, rew, *_ = env.step(np.full((env.num_envs, 1), np.sin(k), dtype=np.float32))
        out += [obs, rew]
    return out


def test_tls_server_serves_grpcs_clients(make_server, monkeypatch: pytest.MonkeyPatch) -> None:
    server = make_server("--tls-cert", str(TLS / "server.crt"), "--tls-key", str(TLS / "server.key"))
    monkeypatch.setenv("DRIVELINE_TLS_CA", str(TLS / "server.crt"))
    remote = DrivelineVectorEnv("TipIn-v0", 3, backend=f"grpcs://localhost:{server.port}")
    local = DrivelineVectorEnv("TipIn-v0", 3)
    for a, b in zip(steps(remote, 10), steps(local, 10), strict=True):
        np.testing.assert_array_equal(a, b)
    remote.close()
    # Without the CA the handshake fails; a plaintext client is not served either.
    monkeypatch.delenv("DRIVELINE_TLS_CA")
    with pytest.raises(ConnectionError):
        DrivelineVectorEnv("TipIn-v0", 1, backend=f"grpcs://localhost:{server.port}")
    with pytest.raises(ConnectionError):
        DrivelineVectorEnv("TipIn-v0", 1, backend=f"grpc://127.0.0.1:{server.port}")


def test_bad_tls_files_stop_the_server_at_start(driveline_bin: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.pem"
    bad.write_text("-----BEGIN CERTIFICATE-----\nnot base64\n-----END CERTIFICATE-----\n")
    for args, message in [
        (["--tls-cert", str(TLS / "server.crt")], "--tls-key"),
        (["--tls-cert", str(tmp_path / "missing.pem"), "--tls-key", str(TLS / "server.key")], "missing.pem"),
        (["--tls-cert", str(bad), "--tls-key", str(TLS / "server.key")], "TLS"),
    ]:
        done = subprocess.run(
            [str(driveline_bin), "serve", "--listen", "127.0.0.1:0", *args], capture_output=True, text=True, timeout=30
        )
        assert done.returncode != 0, args
        assert message in done.stderr, done.stderr


def test_bad_serve_flags_stop_the_server_at_start(driveline_bin: Path) -> None:
    for flag in ["--threads", "--io-threads", "--max-envs", "--max-message-mib"]:
        args = [str(driveline_bin), "serve", "--listen", "127.0.0.1:0", flag, "0"]
        done = subprocess.run(args, capture_output=True, text=True, timeout=30)
        assert done.returncode != 0, flag
        assert flag in done.stderr and "at least 1" in done.stderr, done.stderr


# A 0.5 s control period at the smallest substep, 10 µs: 50 000 integration substeps per step, a
# slow step for its size (so the messages stay small).
_SLOW = {"control_period": 0.5, "substep": 1e-5}


def _slow_batch(stub: pb_grpc.DrivelineEnvStub, n: int) -> str:
    cfg = pb.BatchConfig(**_SLOW)
    batch_id = stub.CreateBatch(pb.CreateBatchRequest(task="TipIn-v0", num_envs=n, seed=1, config=cfg)).batch_id
    stub.Reset(pb.ResetRequest(batch_id=batch_id))
    return batch_id


def _instances_for(stub: pb_grpc.DrivelineEnvStub, seconds: float) -> int:
    """How many slow instances make one step last at least `seconds` on this machine. The tests
    below need a step far longer than their deadline or signal delay; a fixed size that took 2 s
    on one machine took under 0.2 s on a faster one, so the size is measured, not assumed."""
    n = 100
    batch_id = _slow_batch(stub, n)
    stub.Step(_step(batch_id, n), timeout=60)  # first touch: page faults, thread start
    t = time.perf_counter()
    stub.Step(_step(batch_id, n), timeout=60)
    took = time.perf_counter() - t
    stub.CloseBatch(pb.CloseBatchRequest(batch_id=batch_id))
    # x3: this small step may run on one thread where the large one runs on two, plus noise.
    return min(1 << 20, max(n, int(n * 3 * seconds / took)))


def _step(batch_id: str, n: int) -> pb.StepRequest:
    return pb.StepRequest(batch_id=batch_id, actions=pb.Tensor(shape=[n, 1], data=[0.1] * n))


def test_deadlines_are_honoured_and_spare_the_batch(make_server) -> None:
    server = make_server()
    n = _instances_for(server.stub, 1.0)
    batch_id = _slow_batch(server.stub, n)
    t = time.perf_counter()
    with pytest.raises(grpc.RpcError) as e:
        server.stub.Step(_step(batch_id, n), timeout=0.005)
    # The client's timer gives DEADLINE_EXCEEDED; when the server's (tonic's grpc-timeout) fires
    # first it answers CANCELLED "Timeout expired". Either way the call ends at the deadline.
    code, details = e.value.code(), e.value.details() or ""
    assert code == grpc.StatusCode.DEADLINE_EXCEEDED or (
        code == grpc.StatusCode.CANCELLED and "Timeout expired" in details
    ), (code, details)
    waited = time.perf_counter() - t
    assert waited < 0.5, "the deadline, not the step, decides when the call ends"
    # The batch is still there and steps (a step whose deadline passed may or may not have
    # been applied, as with any RPC: snapshot with get_state() to resume exactly).
    t = time.perf_counter()
    r = server.stub.Step(_step(batch_id, n), timeout=120)
    full = time.perf_counter() - t
    assert len(r.rewards) == n and np.all(np.isfinite(r.rewards))
    print(f"deadline 5 ms: DEADLINE_EXCEEDED after {waited * 1e3:.1f} ms; the full step takes {full:.2f} s")
    # The Python backend maps the status onto ConnectionError.
    from driveline_env.remote import _error

    assert isinstance(_error(e.value), ConnectionError)


def test_the_native_stream_honours_its_timeout_and_spares_the_batch(make_server) -> None:
    from driveline_env.remote import RemoteBatch

    server = make_server()
    n = _instances_for(server.stub, 2.0)
    remote = RemoteBatch(server.address, "TipIn-v0", n, _SLOW, seed=1, timeout=0.2)
    server.stub.Reset(pb.ResetRequest(batch_id=remote.batch_id), timeout=60)
    t = time.perf_counter()
    with pytest.raises(ConnectionError, match="DEADLINE_EXCEEDED"):
        remote.step(np.full(n, 0.1, dtype=np.float32))
    waited = time.perf_counter() - t
    assert 0.2 <= waited < 1.0, "the timeout, not the step, decides when the call ends"
    # The server keeps the batch; a patient call steps it.
    r = server.stub.Step(_step(remote.batch_id, n), timeout=120)
    assert len(r.rewards) == n and np.all(np.isfinite(r.rewards))
    remote.close()
    assert server.stub.ListBatches(pb.ListBatchesRequest()).total_envs == 0


_STREAMING_CLIENT = """
import sys, numpy as np
from driveline_env import DrivelineVectorEnv
env = DrivelineVectorEnv("TipIn-v0", 64, backend="grpc://" + sys.argv[1])
env.reset(seed=0)
env.step(np.zeros((64, 1), dtype=np.float32))
print("streaming", flush=True)
while True:
    env.step(np.zeros((64, 1), dtype=np.float32))
"""


def test_a_client_killed_mid_stream_leaves_nothing_after_the_idle_timeout(make_server) -> None:
    server = make_server("--idle-timeout", "1")
    client = subprocess.Popen(
        [sys.executable, "-c", _STREAMING_CLIENT, server.address], stdout=subprocess.PIPE, text=True
    )
    try:
        assert client.stdout.readline().strip() == "streaming"
        assert server.stub.ListBatches(pb.ListBatchesRequest()).total_envs == 64
        client.kill()
        client.wait()
    finally:
        if client.poll() is None:
            client.kill()
    deadline = time.monotonic() + 10
    while server.stub.ListBatches(pb.ListBatchesRequest()).total_envs and time.monotonic() < deadline:
        time.sleep(0.2)
    assert server.stub.ListBatches(pb.ListBatchesRequest()).total_envs == 0
    # And the server goes on serving.
    env = DrivelineVectorEnv("TipIn-v0", 2, backend=f"grpc://{server.address}")
    env.reset(seed=1)
    env.step(np.zeros((2, 1), dtype=np.float32))
    env.close()


def test_a_long_step_of_a_small_batch_does_not_hold_up_other_calls(make_server) -> None:
    # On 2 cores the server's async runtime has a single thread by default (--io-threads): a
    # step runs on it only when instances x substeps per period is small, so this one (at most
    # 2048 instances, 50 000 substeps each) goes to the blocking pool and other calls go on.
    server = make_server()
    n = min(2048, _instances_for(server.stub, 1.0))
    slow = _slow_batch(server.stub, n)
    quick = server.stub.CreateBatch(pb.CreateBatchRequest(task="TipIn-v0", num_envs=4, seed=0)).batch_id
    server.stub.Reset(pb.ResetRequest(batch_id=quick))
    ended: dict[str, float] = {}

    def slow_step() -> None:
        server.stub.Step(_step(slow, n), timeout=120)
        ended["slow"] = time.perf_counter()

    worker = threading.Thread(target=slow_step)
    start = time.perf_counter()
    worker.start()
    time.sleep(0.05)
    for _ in range(20):
        assert len(server.stub.Step(_step(quick, 4), timeout=30).rewards) == 4
    ended["quick"] = time.perf_counter()
    worker.join()
    quick_s, slow_s = ended["quick"] - start, ended["slow"] - start
    print(f"20 steps of 4 instances in {quick_s:.3f} s; the slow step of {n}: {slow_s:.2f} s")
    assert ended["quick"] < ended["slow"], "the small batch's calls waited for the other batch's long step"


def test_sigterm_drains_an_in_flight_call(make_server) -> None:
    server = make_server()
    # A step of at least 1.5 s: the signal at 0.3 s lands well inside it.
    n = _instances_for(server.stub, 1.5)
    batch_id = _slow_batch(server.stub, n)
    result: dict = {}

    def call() -> None:
        try:
            result["response"] = server.stub.Step(_step(batch_id, n), timeout=120)
        except grpc.RpcError as e:  # pragma: no cover - the failure being tested for
            result["error"] = e

    worker = threading.Thread(target=call)
    t0 = time.perf_counter()
    worker.start()
    time.sleep(0.3)
    server.proc.send_signal(signal.SIGTERM)
    worker.join(timeout=120)
    took = time.perf_counter() - t0
    assert "error" not in result, result.get("error")
    assert len(result["response"].rewards) == n, "the in-flight step completed"
    assert took > 0.45, f"the step ({took:.2f} s) was still running at SIGTERM"
    assert server.proc.wait(timeout=30) == 0, "clean exit after draining"
    print(f"SIGTERM at 0.3 s into a {took:.2f} s step of {n} instances: completed, exit 0")


def test_sigterm_ends_an_idle_step_stream(make_server) -> None:
    # A client that keeps its StepStream open between steps (as every gRPC env does) must not
    # hold up a graceful shutdown: the stream ends between steps and the client hears it.
    server = make_server()
    env = DrivelineVectorEnv("TipIn-v0", 2, backend=f"grpc://{server.address}")
    env.reset(seed=0)
    env.step(np.zeros((2, 1), np.float32))
    time.sleep(0.1)
    t0 = time.perf_counter()
    server.proc.send_signal(signal.SIGTERM)
    assert server.proc.wait(timeout=10) == 0, "clean exit"
    took = time.perf_counter() - t0
    assert took < 2.0, f"shutdown waited {took:.2f} s for an idle stream"
    with pytest.raises(ConnectionError, match="UNAVAILABLE"):
        env.step(np.zeros((2, 1), np.float32))
    print(f"SIGTERM with an idle step stream open: exit 0 after {took * 1e3:.0f} ms")


def test_server_memory_returns_to_its_baseline(make_server) -> None:
    server = make_server()
    n = 50_000

    def round_trip() -> None:
        ids = [
            server.stub.CreateBatch(pb.CreateBatchRequest(task=task, num_envs=n, seed=k)).batch_id
            for k, task in enumerate(["TipIn-v0", "TipInRobust-v0", "SpeedTracking-v0"])
        ]
        for batch_id in ids:
            server.stub.Reset(pb.ResetRequest(batch_id=batch_id))
            server.stub.Step(_step(batch_id, n))
        for batch_id in ids:
            server.stub.CloseBatch(pb.CloseBatchRequest(batch_id=batch_id))

    round_trip()  # the allocator's and the runtime's one-time growth
    baseline = server.rss_mib()
    peaks = []
    for _ in range(3):
        round_trip()
        peaks.append(server.rss_mib())
    after = server.rss_mib()
    assert server.stub.ListBatches(pb.ListBatchesRequest()).total_envs == 0
    assert after <= baseline + 48, f"RSS {after:.0f} MiB after closing, baseline {baseline:.0f} MiB"
    assert max(peaks) <= baseline + 48, f"RSS grows round after round: {peaks} (baseline {baseline:.0f})"
    print(f"server RSS: baseline {baseline:.0f} MiB, after 3 rounds of 3 × {n} instances {after:.0f} MiB")


def test_stopped_tls_server_gives_connection_error(make_server, monkeypatch: pytest.MonkeyPatch) -> None:
    server = make_server("--tls-cert", str(TLS / "server.crt"), "--tls-key", str(TLS / "server.key"))
    monkeypatch.setenv("DRIVELINE_TLS_CA", str(TLS / "server.crt"))
    env = DrivelineVectorEnv("TipIn-v0", 2, backend=f"grpcs://localhost:{server.port}")
    env.reset(seed=0)
    assert server.stop() == 0
    with pytest.raises(ConnectionError):
        env.step(np.zeros((2, 1), dtype=np.float32))
