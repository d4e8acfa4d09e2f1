"""`make test` compiles the driveline library once (about 4 minutes on two cores): the binaries,
the extension and the Rust tests link the same build only while each of them sees every shared
crate with the same features. Cargo compiles a crate again for each set of features it is asked
for, so a dev-dependency that turns on one more feature of a shared crate, or an extension that
asks for other features of driveline, costs the whole library again."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(shutil.which("cargo") is None, reason="needs cargo")


def crates(*args: str) -> set[str]:
    """`name version features` of every crate in a `cargo tree` (host and target crates apart)."""
    out = subprocess.run(
        ["cargo", "tree", "--offline", "--locked", "-f", "{p} {f}", "--prefix", "none", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return {line.removesuffix(" (*)").strip() for line in out.splitlines() if line.strip()}


def test_dev_dependencies_turn_on_no_feature_of_a_shared_crate() -> None:
    build = crates("--workspace", "-e", "normal,build")
    with_dev = crates("--workspace", "-e", "normal,build,dev")
    assert build <= with_dev, f"features only the tests turn on: {sorted(build - with_dev)}"


def test_the_extension_asks_for_the_workspace_features() -> None:
    workspace = crates("--workspace", "-e", "normal,build")
    extension = crates("-p", "driveline_env", "-e", "normal,build")
    assert extension <= workspace, f"features the extension alone has: {sorted(extension - workspace)}"
