"""The agents package uses driveline_env's public API only: no import of a private module
(``_core``, ``_proto``, ``options``), so the environment package can reshape its insides."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import driveline_env
from driveline_env import _core

AGENTS = sorted((Path(__file__).resolve().parents[1] / "agents" / "driveline_agents").glob("*.py"))
PRIVATE = ("driveline_env._", "driveline_env.options")


def _private_imports(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            if node.module.startswith(PRIVATE):
                found.append(node.module)
            elif node.module == "driveline_env":
                found += [f"driveline_env.{a.name}" for a in node.names if a.name.startswith("_")]
        elif isinstance(node, ast.Import):
            found += [a.name for a in node.names if a.name.startswith(PRIVATE)]
    return found


@pytest.mark.parametrize("path", AGENTS, ids=[p.name for p in AGENTS])
def test_agents_import_no_private_module(path: Path) -> None:
    assert _private_imports(path) == []


def test_the_public_model_and_spec_are_the_cores() -> None:
    ours = driveline_env.linear_model({"Jeq": 0.2})
    core = _core.linear_model('{"Jeq": 0.2}')
    np.testing.assert_array_equal(ours["A"], core["A"])
    with pytest.raises(ValueError, match="Jeq"):
        driveline_env.linear_model({"Jeq": -1.0})
    spec = driveline_env.task_spec_dict("driveline_env/TipIn-v0", {"compensator": True})
    assert spec["action"]["torque_limits"] and driveline_env.task_name("driveline_env/TipIn-v0") == "TipIn-v0"
    assert tuple(driveline_env.STATE_NAMES) == tuple(_core.STATE_NAMES)


def test_defaults_are_written_once_in_rust() -> None:
    """The Python wrappers' defaults are the core's constants, which the CLI shows too."""
    import inspect
    import subprocess

    from driveline_env import ident, sim

    sig = inspect.signature(sim.simulate).parameters
    assert (sig["duration"].default, sig["rate"].default) == (_core.DEFAULT_DURATION, _core.DEFAULT_RATE)
    for fn in (ident.frf, ident.identified_templates):
        assert inspect.signature(fn).parameters["nfft"].default == _core.DEFAULT_NFFT
    sig = inspect.signature(ident.identified_templates).parameters
    assert (sig["fs"].default, sig["samples"].default) == (_core.DEFAULT_FS, _core.DEFAULT_SAMPLES)
    binary = Path(__file__).resolve().parents[1] / "target" / "release" / "driveline"
    shown = subprocess.run([str(binary), "simulate", "--help"], capture_output=True, text=True, check=True).stdout
    assert f"[default: {_core.DEFAULT_DURATION:g}]" in shown and f"[default: {_core.DEFAULT_RATE:g}]" in shown
    assert _core.DEFAULT_OMEGA_B == driveline_env.task_spec_dict("TipIn-v0")["config"]["omega_b"]
