"""The documentation site builds without a warning, and its reference pages say what the code does:
the task cards are the engine's specification, the gRPC page lists every RPC and message of the
proto, the CLI page every subcommand and flag of the binary, and the pages' examples run."""

from __future__ import annotations

import doctest
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import gymnasium
import pytest

import driveline_env

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
BINARY = ROOT / "target" / "release" / "driveline"
PROTO = ROOT / "proto" / "driveline" / "v1" / "driveline.proto"


def _gen_docs():
    """``py_env/tools/gen_docs.py``, the generator of the pages' tables, as a module."""
    if "gen_docs" not in sys.modules:
        spec = importlib.util.spec_from_file_location("gen_docs", ROOT / "py_env" / "tools" / "gen_docs.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules["gen_docs"] = module  # its dataclasses look their module up there
        spec.loader.exec_module(module)
    return sys.modules["gen_docs"]


def test_the_site_builds_strictly(tmp_path) -> None:
    mkdocs = Path(sys.executable).parent / "mkdocs"
    if not mkdocs.exists():
        pytest.skip("mkdocs is not installed (extra docs of agents/)")
    done = subprocess.run(
        [str(mkdocs), "build", "--strict", "-f", str(ROOT / "mkdocs.yml"), "-d", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    site = tmp_path / "site"
    # The figures come from results/ through the hook, and the results' tables through snippets.
    assert (site / "results" / "benchmark_tipin_response.png").exists()
    benchmark = (site / "benchmark" / "index.html").read_text()
    assert "TipInRobust-v0" in benchmark and "--8&lt;--" not in benchmark
    api = (site / "api" / "index.html").read_text()
    for name in ("driveline_env.DrivelineVectorEnv", "driveline_env._core.BatchEnv", "driveline_env.sb3"):
        assert f'id="{name}"' in api, name


def test_generated_blocks_are_up_to_date() -> None:
    gen = _gen_docs()
    assert gen.stale() == [], "run .venv/bin/python py_env/tools/gen_docs.py"


def test_every_registered_task_has_a_card_with_the_specs_tables() -> None:
    tasks = [k.split("/", 1)[1] for k in gymnasium.registry if k.startswith("driveline_env/")]
    assert "TipIn-v0" in tasks
    page = (DOCS / "tasks.md").read_text()
    gen = _gen_docs()
    for task in tasks:
        assert f"\n## {task}\n" in page, f"docs/tasks.md has no card for {task}"
        spec = driveline_env.task_spec_dict(task, {})
        card = page.split(f"\n## {task}\n", 1)[1].split("\n## ", 1)[0]
        assert gen.task_block(task) in card
        # Independently of the generator: every channel with its unit and bounds, every option.
        for space in (spec["observation"], spec["action"]):
            for i, name in enumerate(space["names"]):
                row = f"| {i} | `{name}` |"
                line = next(x for x in card.splitlines() if x.startswith(row))
                cells = [c.strip() for c in line.strip("|").split("|")]
                assert float(cells[3]) == space["low"][i] and float(cells[4]) == space["high"][i], line
                assert cells[5] == space["units"][i], line
        for option in spec["config"]:
            assert f"| `{option}` |" in card, (task, option)
        assert f"| Episode | {spec['episode_steps']} steps" in card


def test_the_grpc_page_lists_every_rpc_and_message() -> None:
    proto = PROTO.read_text()
    page = (DOCS / "grpc.md").read_text()
    rpcs = re.findall(r"^\s*rpc (\w+)\(", proto, re.M)
    types = re.findall(r"^\s*(?:message|enum) (\w+)", proto, re.M)
    assert len(rpcs) >= 10 and len(types) >= 30
    for rpc in rpcs:
        assert f"| `{rpc}` |" in page, rpc
    for name in types:
        assert f"\n#### {name}\n" in page, name


def _subcommands(help_text: str) -> list[str]:
    block = help_text.split("Commands:", 1)[1].split("\n\n", 1)[0]
    return [line.split()[0] for line in block.splitlines() if line.strip() and line.split()[0] != "help"]


def test_the_cli_page_names_every_subcommand_and_flag() -> None:
    if not BINARY.exists():
        pytest.skip("target/release/driveline is not built")
    page = (DOCS / "cli.md").read_text()
    top = subprocess.run([str(BINARY), "--help"], capture_output=True, text=True, check=True).stdout
    subcommands = _subcommands(top)
    assert {"simulate", "serve"} <= set(subcommands)
    for sub in subcommands:
        assert f"\n## driveline {sub}\n" in page, sub
        section = page.split(f"\n## driveline {sub}\n", 1)[1].split("\n## ", 1)[0]
        sub_help = subprocess.run([str(BINARY), sub, "--help"], capture_output=True, text=True, check=True).stdout
        for flag in sorted(set(re.findall(r"^\s+(?:-\w, )?(--[\w-]+)", sub_help, re.M)) - {"--help"}):
            assert f"`{flag}" in section, f"driveline {sub} {flag}"


@pytest.mark.parametrize("page", sorted(p.name for p in DOCS.glob("*.md") if ">>> " in p.read_text()))
def test_the_pages_examples_run(page: str) -> None:
    result = doctest.testfile(str(DOCS / page), module_relative=False, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0
    assert result.failed == 0
