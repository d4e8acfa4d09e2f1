"""Every command a user is shown works: each command line of the shell blocks of README.md and
docs/*.md (```sh lines; ```text / ```console lines starting with ``$ ``; backslash continuations
joined, trailing ``# comments`` dropped) is covered by an entry of ``COVERAGE``, and the entries
that can run here run at a reduced size through the command's real entry point:

- ``Run``: run here, the shown command rewritten (``prepare``): ``driveline`` is the release binary,
  ``python`` this interpreter, ``grpcurl`` the venv's, outputs into a temporary directory, the
  docs' address and batch id the test server's, plus the entry's substitutions and extra arguments;
- ``Help``: where a real reduced run is impossible here (RLlib's or two Ray clusters' start-up
  take most of a minute), every ``--flag`` shown is checked against the entry point's ``--help``;
- ``Elsewhere``: run by another test or by ``make test`` (named, and the name must exist);
- ``Package``: ``pip install`` into a user's environment cannot run in a test: the package and
  the extras shown must exist;
- ``Make``: a ``make`` target: it must exist, and each line of its recipe (the Makefile's, as
  written) is covered by a step entry.

A command added to the pages without an entry fails ``test_every_shown_command_is_covered``.
To extend: add the command's prefix to ``COVERAGE`` (the longest prefix, at a word boundary,
wins). ``SKIP_PAGES`` lists the pages left out, with the reason.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: Pages whose commands are not checked (yet), with the reason.
SKIP_PAGES: dict[str, str] = {}
SHELL_BLOCKS = {"sh", "console", "text"}
#: The address and batch id the pages show; a run here uses its own server's.
DOCS_ADDRESS = "127.0.0.1:50051"
DOCS_BATCH = "b-BATCH-ID"
BIN = ROOT / "target" / "release" / "driveline"


@dataclass(frozen=True)
class Shown:
    page: str
    line: int
    command: str

    @property
    def id(self) -> str:
        return f"{self.page}:{self.line}"


@dataclass(frozen=True)
class Run:
    """Run here. ``replace``: (old, new) substitutions of the command's text; ``append``: extra
    arguments; ``serve``: a server, started, checked for ``listening on`` and stopped;
    ``fails_with``: the shown command is an error example, its output must hold this text;
    ``output``: the lines shown after a ``$`` command must appear in its output, in order."""

    replace: tuple[tuple[str, str], ...] = ()
    append: tuple[str, ...] = ()
    serve: bool = False
    fails_with: str | None = None
    output: bool = False
    why: str = ""


@dataclass(frozen=True)
class Help:
    """Only the ``--flags`` shown are checked, against ``ENTRY --help`` (ENTRY: the command's
    first ``words`` words, or ``entry``); ``why`` says why no reduced run is possible, ``runs``
    which test runs the real thing."""

    why: str
    runs: str
    words: int = 3
    entry: str | None = None


@dataclass(frozen=True)
class Elsewhere:
    """Run by another test (``tests/FILE.py::NAME``), a Rust test file, or ``.ci/run``."""

    where: str
    why: str = ""


@dataclass(frozen=True)
class Package:
    """``pip install`` of a package directory: it must be a valid package with these extras."""

    paths: tuple[str, ...]
    extras: tuple[str, ...] = ()
    why: str = "installs into the user's environment (and builds the extension for minutes)"


@dataclass(frozen=True)
class Make:
    """A make target; ``steps``: recipe-line prefix → its coverage (``Here``, ``Elsewhere`` or
    ``Help``)."""

    steps: dict[str, Here | Elsewhere | Help] = field(default_factory=dict)
    why: str = ""


@dataclass(frozen=True)
class Here:
    """A step run by this test: the command (a shown one, or one of ``EXTRA``)."""

    command: str


SERVE = Run(serve=True, append=("--listen", "127.0.0.1:0"))
BENCHMARK_REDUCED = ("--tasks", "TipIn-v0", "--controllers", "PassThrough", "--episodes", "1", "--no-bound")

#: Command prefix → coverage.
COVERAGE: dict[str, Run | Help | Elsewhere | Package | Make] = {
    # The README's two commands.
    "make benchmark": Make(
        {
            "mkdir -p $(RESULTS)": Elsewhere("Makefile", "makes the output directory: nothing to run"),
            "$(BIN) paper --out": Here("driveline paper --out results"),
            "$(BIN) compensator --out": Here("driveline compensator --out results"),
            "$(BIN) identify --out": Here("driveline identify --out results --levels 3"),
            "$(PY) -m driveline_agents.paper_figures": Here("python -m driveline_agents.paper_figures results"),
            "$(PY) -m driveline_agents.driver --out": Elsewhere("tests/test_driver.py::test_cli_writes_the_margins"),
            "$(PY) -m driveline_agents.benchmark --out": Here("python -m driveline_agents.benchmark --out results"),
            "test ! -f $(RESULTS)/bound.json || $(PY) -m driveline_agents.bound --markdown-only": Here(
                "python -m driveline_agents.bound --markdown-only --out results"
            ),
        },
        why="minutes: each step runs here or elsewhere at a reduced size",
    ),
    "make test": Elsewhere(".ci/run", "make test is the CI entry point itself"),
    "pip install ./py_env": Package(("py_env",)),
    "pip install './py_env[sb3,plot,grpc]' ./agents": Package(("py_env", "agents"), ("sb3", "plot", "grpc")),
    "pip install './py_env[sb3,plot,grpc]'": Package(("py_env",), ("sb3", "plot", "grpc")),
    "pip install ./agents": Package(("agents",)),
    # The CLI (cwd: a temporary directory holding torque.csv and car.toml).
    "driveline simulate": Run(),
    "driveline params": Run(output=True),
    "driveline paper": Run(),
    "driveline compensator": Run(),
    "driveline identify": Run(),
    "driveline serve": SERVE,
    "target/release/driveline serve": SERVE,
    "driveline serve [": Help(
        "a synopsis of the options (the server itself runs above)",
        "tests/test_faults.py::test_tls_server_serves_grpcs_clients",
        words=2,
    ),
    # The gRPC service, through grpcurl against a server of this test.
    "grpcurl": Run(),
    'grpcurl -plaintext -d \'{"batch_id": "b-BATCH-ID", "actions": {"shape": [3, 1]': Run(
        fails_with="does not match num_envs 2"
    ),
    "cargo run --release -p driveline --example client --": Run(
        replace=(
            ("cargo run --release -p driveline --example client --", "target/release/examples/client"),
            (" TipIn-v0 64", " TipIn-v0 4"),
        ),
        why="the example make bench-perf builds, run from target/ (no cargo in pytest); 4 envs, not 64",
    ),
    "cargo test --release -p driveline --test ident": Elsewhere("server/tests/ident.rs", "make test's cargo test"),
    "make accuracy": Make(
        {"cargo run --release -p driveline --example accuracy_table": Elsewhere("server/tests/accuracy.rs")},
        why="the accuracy table's example; cargo test runs server/tests/accuracy.rs, which holds its bounds",
    ),
    # The benchmark's other targets.
    "make bound": Make(
        {
            "$(PY) -m driveline_agents.bound --out": Elsewhere(
                "tests/test_bound.py::test_a_tiny_budget_beats_passthrough_on_a_named_tip_in"
            )
        },
        why="about 10 min; the planner runs at a tiny budget elsewhere, --markdown-only here",
    ),
    "make designs": Make(
        {
            "$(PY) -m driveline_agents.qft design": Here(
                "python -m driveline_agents.qft design --task TipIn-v0 --out agents/designs"
            ),
            "$(PY) -m driveline_agents.qft binding": Elsewhere(
                "tests/test_qft.py::test_binding_comparison_runs_at_a_reduced_size"
            ),
            "$(PY) -m driveline_agents.robust_templates": Elsewhere(
                "tests/test_robust_templates.py::test_shrinkage_holds_on_the_nominal_plant_and_weakens_over_the_family"
            ),
        },
        why="about 15 min",
    ),
    "make bench-perf": Make(
        {
            "cargo build --release -p driveline --example client": Elsewhere(
                ".ci/run", "make test's cargo test builds every example; the client runs here (grpc.md)"
            ),
            "$(PY) py_env/benchmarks/bench_perf.py": Here(
                ".venv/bin/python py_env/benchmarks/bench_perf.py --quick --out /tmp/perf.md"
            ),
        },
        why="about 3 min",
    ),
    ".venv/bin/python py_env/benchmarks/bench_perf.py": Run(
        replace=(("--quick", "--smoke"),), why="--quick takes most of a minute; --smoke runs every row briefly"
    ),
    # Ray.
    "python -m driveline_agents.benchmark --ray auto": Elsewhere(
        "tests/test_ray.py::test_ray_commands_run_through_their_entry_points",
        "needs a running cluster; the same entry point with --ray (a local one) runs there",
    ),
    "python -m driveline_agents.benchmark --ray": Elsewhere(
        "tests/test_ray.py::test_ray_commands_run_through_their_entry_points", "a reduced --ray run"
    ),
    # The whole command: training.md's (skipped for now) are not a Ray sweep.
    "python -m driveline_agents.train --algo ppo sac --seed 0 1 2 --compensator both "
    "--grid learning_rate=3e-4,1e-3 --timesteps 200000 --ray": Elsewhere(
        "tests/test_ray.py::test_ray_commands_run_through_their_entry_points", "train --ray at 256 steps"
    ),
    "python -m driveline_agents.rllib": Help(
        "RLlib's start-up takes most of a minute",
        "tests/test_ray.py::test_rllib_env_runners_each_on_their_own_server",
    ),
    "make bench-ray": Make(
        {
            "$(PY) -m driveline_agents.ray_scaling": Help(
                "a reduced run starts Ray clusters of 1 and 2 workers (about 50 s)",
                "tests/test_ray.py::test_ray_benchmark_equals_the_serial_one",
                entry="python -m driveline_agents.ray_scaling --out",
            )
        }
    ),
    # Training.
    "make train": Make(
        {
            "$(PY) -m driveline_agents.campaign": Elsewhere(
                "tests/test_campaign.py::test_make_train_smoke_run", "the campaign at TRAIN_SCALE=0.0003"
            )
        },
        why="about an hour; its entry point runs elsewhere at a smoke scale",
    ),
    "python -m driveline_agents.train": Run(
        replace=(("--timesteps 200000", "--timesteps 300 --curve-points 1"),),
        append=("--out", "train"),
        why="300 steps (one rollout), into the temporary directory",
    ),
    "python -m driveline_agents.hpo": Elsewhere(
        "tests/test_hpo.py::test_search_writes_a_zoo_entry_through_the_command", "2 trials of 200 steps"
    ),
    "make fuzz": Make(
        {"": Elsewhere("fuzz/tests/corpus.rs", "cargo-fuzz needs minutes; make test replays the corpus")},
    ),
}

#: Commands run here that no page shows: steps of the make targets above.
EXTRA = [
    Shown("Makefile", 0, "python -m driveline_agents.paper_figures results"),
    Shown("Makefile", 0, "python -m driveline_agents.benchmark --out results"),
    Shown("Makefile", 0, "python -m driveline_agents.bound --markdown-only --out results"),
    Shown("Makefile", 0, "python -m driveline_agents.qft design --task TipIn-v0 --out agents/designs"),
]
#: Reduced arguments of the extra commands (``Run`` entries of their own).
EXTRA_RUNS = {
    "python -m driveline_agents.paper_figures": Run(),  # reads driveline paper's CSVs, written first
    "python -m driveline_agents.benchmark": Run(append=BENCHMARK_REDUCED + ("--no-progress",)),
    # The benchmark's own rows as the reference (no reduced run's).
    "python -m driveline_agents.bound --markdown-only": Run(
        append=("--reference", str(ROOT / "results" / "benchmark.json"))
    ),
    "python -m driveline_agents.qft design": Run(append=("--source", "parametric", "--starts", "1", "--episodes", "1")),
}


def strip_comment(line: str) -> str:
    """The line without a trailing ``# comment`` (a ``#`` after whitespace, outside quotes)."""
    quote = None
    for i, c in enumerate(line):
        if quote:
            quote = None if c == quote else quote
        elif c in "'\"":
            quote = c
        elif c == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i].rstrip()
    return line.rstrip()


def shown_commands() -> Iterator[Shown]:
    for page in PAGES:
        if page.name in SKIP_PAGES:
            continue
        lang, pending, start = None, "", 0
        for no, raw in enumerate(page.read_text().splitlines(), 1):
            s = raw.strip()
            if s.startswith("```"):
                lang = s[3:].strip() if lang is None else None
                continue
            if lang not in SHELL_BLOCKS:
                continue
            if lang != "sh" and not pending:
                if not s.startswith("$ "):
                    continue
                s = s[2:]
            s = strip_comment(s)
            if not s:
                continue
            if not pending:
                start = no
            if s.endswith("\\"):
                pending += s[:-1] + " "
                continue
            yield Shown(page.name, start, " ".join((pending + s).split()))
            pending = ""


def output_after(shown: Shown) -> list[str]:
    """The lines a page shows after a ``$`` command, up to the next one or the block's end."""
    lines = (ROOT / shown.page if shown.page == "README.md" else ROOT / "docs" / shown.page).read_text().splitlines()
    if not lines[shown.line - 1].strip().startswith("$ "):
        return []
    out = []
    for line in lines[shown.line :]:
        if line.strip().startswith(("$ ", "```")):
            break
        out.append(line.rstrip())
    return out


def coverage(command: str, table: dict = COVERAGE):
    """The entry of the longest key that starts ``command`` at a word boundary (or ends in a
    character that is none, such as ``[``), else None."""
    keys = [
        k for k in table if command.startswith(k) and (command == k or command[len(k)] == " " or not k[-1].isalnum())
    ]
    return table[max(keys, key=len)] if keys else None


SHOWN = list(shown_commands())
RUNS = [s for s in SHOWN if isinstance(coverage(s.command), Run)] + EXTRA


def test_the_pages_show_commands() -> None:
    # The extraction itself: a few commands every reader meets.
    commands = {s.command for s in SHOWN}
    assert {"make benchmark", "make test", "driveline simulate --step 100 > tipin.csv"} <= commands
    assert any(c.startswith("python -m driveline_agents.rllib --task TipIn-v0") and "--backends" in c for c in commands)
    assert not any("#" in c and "'" not in c for c in commands), "a comment was not stripped"


def test_every_shown_command_is_covered() -> None:
    missing = [f"{s.id}: {s.command}" for s in SHOWN if coverage(s.command) is None]
    assert not missing, "commands shown without an entry in COVERAGE:\n" + "\n".join(missing)
    for s in EXTRA:
        assert coverage(s.command, EXTRA_RUNS) is not None, s.command


def _check_help(h: Help, command: str) -> None:
    _check_elsewhere(Elsewhere(h.runs))
    argv = prepare(h.entry or command, Path("."), "", "")[0]
    entry = argv[: h.words] if h.entry is None else argv[: len(argv) - 1]
    done = subprocess.run([*entry, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    for flag in re.findall(r"(?<![\w-])--[\w-]+", command):
        assert flag in done.stdout, f"{flag} is not an option of {' '.join(entry)}"


def _check_elsewhere(e: Elsewhere) -> None:
    path, _, name = e.where.partition("::")
    text = (ROOT / path).read_text()
    if name:
        assert re.search(rf"^def {re.escape(name)}\(", text, re.M), f"{e.where} is gone"
    if path == ".ci/run":
        assert "make test" in text


def _makefile_recipe(target: str) -> list[str]:
    lines = (ROOT / "Makefile").read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if re.match(rf"^{re.escape(target)}\s*:", line))
    recipe = []
    for line in lines[start + 1 :]:
        if not line.startswith("\t"):
            break
        recipe.append(line.strip().lstrip("@"))
    return recipe


@pytest.mark.parametrize("shown", [s for s in SHOWN if not isinstance(coverage(s.command), Run)], ids=lambda s: s.id)
def test_commands_covered_elsewhere(shown: Shown) -> None:
    entry = coverage(shown.command)
    if isinstance(entry, Elsewhere):
        _check_elsewhere(entry)
    elif isinstance(entry, Package):
        for path in entry.paths:
            meta = tomllib.loads((ROOT / path / "pyproject.toml").read_text())
            assert meta["project"]["name"] and "build-backend" in meta["build-system"], path
        extras = set()
        for path in entry.paths:
            extras |= set(
                tomllib.loads((ROOT / path / "pyproject.toml").read_text())["project"].get("optional-dependencies", {})
            )
        assert set(entry.extras) <= extras, set(entry.extras) - extras
    elif isinstance(entry, Make):
        words = shown.command.split()
        target = words[1]
        makefile = (ROOT / "Makefile").read_text()
        for assignment in words[2:]:
            assert re.search(rf"^{assignment.split('=')[0]}\s*\?=", makefile, re.M), assignment
        recipe = _makefile_recipe(target)
        assert recipe, f"make {target}: no recipe"
        for step in recipe:
            matches = [k for k in entry.steps if step.startswith(k)]
            assert matches, f"make {target}: the step `{step}` has no coverage in COVERAGE"
            cover = entry.steps[max(matches, key=len)]
            if isinstance(cover, Elsewhere):
                _check_elsewhere(cover)
            elif isinstance(cover, Help):
                _check_help(cover, cover.entry or "")
            else:
                assert any(s.command == cover.command for s in SHOWN + EXTRA), cover.command
    elif isinstance(entry, Help):
        _check_help(entry, shown.command)
    else:
        raise AssertionError(f"unknown coverage {entry!r}")


def prepare(command: str, work: Path, address: str, batch: str) -> tuple[list[str], str | None, Path]:
    """The argv of a shown command as run here, its stdout file (``> FILE``) and its cwd."""
    entry = coverage(command) or coverage(command, EXTRA_RUNS)
    if not isinstance(entry, Run):
        entry = coverage(command, EXTRA_RUNS) or Run()
    for old, new in entry.replace:
        command = command.replace(old, new)
    command = command.replace(DOCS_ADDRESS, address or DOCS_ADDRESS).replace(DOCS_BATCH, batch or DOCS_BATCH)
    argv = shlex.split(command)
    if argv and argv[-1] == "&":
        argv.pop()
    stdout = None
    if ">" in argv:
        k = argv.index(">")
        stdout, argv = argv[k + 1], argv[:k]
    argv += list(entry.append)
    cwd = ROOT
    head = argv[0]
    if head in ("driveline", "target/release/driveline"):
        argv[0], cwd = str(BIN), work
    elif head == "target/release/examples/client":
        argv[0] = str(ROOT / head)
    elif head in ("python", ".venv/bin/python"):
        argv[0] = sys.executable
        # Outputs into the temporary directory (the command runs in the repository root).
        for k in range(1, len(argv)):
            if argv[k - 1] in ("--out", "driveline_agents.paper_figures"):
                argv[k] = str(work / argv[k].lstrip("/"))
    elif head == "grpcurl":
        argv[0] = str(Path(sys.executable).parent / "grpcurl")
    return argv, stdout, cwd


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """The commands' working directory: a torque profile and a parameter file, as cli.md assumes,
    and the paper's CSVs (`driveline paper`, which paper_figures reads)."""
    path = tmp_path_factory.mktemp("commands")
    (path / "torque.csv").write_text("t,te\n0,0\n0.5,100\n1.5,-50\n")
    (path / "car.toml").write_text(
        subprocess.run([str(BIN), "params"], check=True, capture_output=True, text=True).stdout
    )
    subprocess.run([str(BIN), "paper", "--out", str(path / "results")], check=True, capture_output=True)
    shutil.copy(ROOT / "results" / "bound.json", path / "results" / "bound.json")
    return path


@pytest.fixture(scope="module")
def grpc_server(work: Path) -> Iterator[tuple[str, str]]:
    """A server of the release binary and a reset batch of 2 on it (the pages' examples)."""
    proc = subprocess.Popen(
        [str(BIN), "serve", "--listen", "127.0.0.1:0", "--idle-timeout", "120"], stdout=subprocess.PIPE, text=True
    )
    address = proc.stdout.readline().strip().rsplit(" ", 1)[-1]
    grpcurl = str(Path(sys.executable).parent / "grpcurl")
    done = subprocess.run(
        [grpcurl, "-plaintext", "-d", '{"task": "TipIn-v0", "num_envs": 2, "seed": "7"}', address,
         "driveline.v1.DrivelineEnv/CreateBatch"], capture_output=True, text=True, check=True, timeout=30,
    )  # fmt: skip
    batch = re.search(r'"batchId": "([^"]+)"', done.stdout).group(1)
    subprocess.run(
        [grpcurl, "-plaintext", "-d", f'{{"batch_id": "{batch}"}}', address, "driveline.v1.DrivelineEnv/Reset"],
        capture_output=True, check=True, timeout=30,
    )  # fmt: skip
    yield address, batch
    proc.terminate()
    proc.wait(timeout=10)


@pytest.mark.parametrize("shown", RUNS, ids=lambda s: f"{s.id}:{s.command[:40]}")
def test_shown_commands_run(shown: Shown, work: Path, grpc_server: tuple[str, str]) -> None:
    entry = coverage(shown.command) if shown.page != "Makefile" else coverage(shown.command, EXTRA_RUNS)
    address, batch = grpc_server
    argv, stdout, cwd = prepare(shown.command, work, address, batch)
    assert Path(argv[0]).exists() or shutil.which(argv[0]), argv[0]
    if entry.serve:
        proc = subprocess.Popen(argv, cwd=cwd, stdout=subprocess.PIPE, text=True)
        try:
            line = proc.stdout.readline()
            assert "listening on" in line, line
            # It serves: the service is listed (reflection), as grpc.md shows.
            listed = subprocess.run(
                [str(Path(sys.executable).parent / "grpcurl"), "-plaintext", line.split()[-1], "list"],
                capture_output=True, text=True, timeout=30,
            )  # fmt: skip
            assert "driveline.v1.DrivelineEnv" in listed.stdout, listed.stderr
        finally:
            proc.terminate()
            assert proc.wait(timeout=10) == 0
        return
    env = {**os.environ, "MPLBACKEND": "Agg"}
    done = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=300, env=env)
    if entry.fails_with:
        assert done.returncode != 0 and entry.fails_with in done.stdout + done.stderr, done.stderr
        return
    assert done.returncode == 0, f"{' '.join(argv)}\n{done.stderr[-3000:]}"
    if stdout:
        (work / stdout).write_text(done.stdout)
        assert done.stdout
    shown_lines = [x for x in output_after(shown) if x] if entry.output else []
    if shown_lines:  # a `$` command with its output shown (an sh block shows none)
        lines = done.stdout.splitlines()
        assert all(x in lines for x in shown_lines), set(shown_lines) - set(lines)
