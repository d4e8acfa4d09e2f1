"""Shared fixtures: the repository root and the release `driveline` binary that `make test` builds."""

from __future__ import annotations

import os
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
