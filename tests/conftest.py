"""Shared fixtures: the repository root and the release `driveline` binary that `make test` builds."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def driveline_bin() -> Path:
    path = Path(os.environ.get("DRIVELINE_BIN", ROOT / "target" / "release" / "driveline"))
    if not path.exists():
        pytest.fail(f"{path} is missing: build it with `cargo build --release` (make test does)")
    return path
