"""Shared fixtures: the repository root, the release `driveline` binary that `make test` builds, and
real servers of it (`server`: one for the session; `make_server(*args)`: one per call, per test)."""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def driveline_bin() -> Path:
    path = Path(os.environ.get("DRIVELINE_BIN", ROOT / "target" / "release" / "driveline"))
    if not path.exists():
        pytest.fail(f"{path} is missing: build it with `cargo build --release` (make test does)")
    return path


@pytest.fixture(scope="session")
def server(driveline_bin: Path) -> Iterator[str]:
    """A real `driveline serve` on 127.0.0.1 and a free port (at most 5000 instances)."""
    proc = subprocess.Popen(
        [str(driveline_bin), "serve", "--listen", "127.0.0.1:0", "--max-envs", "5000", "--idle-timeout", "60"],
        stdout=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline()
    assert "listening on" in line, line
    yield line.strip().rsplit(" ", 1)[-1]
    proc.terminate()
    assert proc.wait(timeout=10) == 0


class Server:
    """A `driveline serve` process on 127.0.0.1 and a free port, with a stub for direct RPCs."""

    def __init__(self, binary: Path, *args: str) -> None:
        import grpc

        from driveline_env._proto import driveline_pb2_grpc as pb_grpc

        self.proc = subprocess.Popen(
            [str(binary), "serve", "--listen", "127.0.0.1:0", *args], stdout=subprocess.PIPE, text=True
        )
        line = self.proc.stdout.readline()
        assert "listening on" in line, line
        self.address = line.split("listening on ")[1].split()[0]
        self.port = self.address.rsplit(":", 1)[1]
        self.channel = grpc.insecure_channel(self.address, options=[("grpc.max_receive_message_length", 256 << 20)])
        self.stub = pb_grpc.DrivelineEnvStub(self.channel)

    def rss_mib(self) -> float:
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
        raise AssertionError("no VmRSS")

    def stop(self) -> int:
        self.channel.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=30)


@pytest.fixture
def make_server(driveline_bin: Path) -> Iterator:
    started: list[Server] = []

    def make(*args: str) -> Server:
        s = Server(driveline_bin, *args)
        started.append(s)
        return s

    yield make
    for s in started:
        if s.proc.poll() is None:
            s.proc.kill()
            s.proc.wait()
