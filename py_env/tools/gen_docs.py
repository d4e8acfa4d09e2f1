"""Regenerates the generated parts of the documentation site, so that they have one source each:

- ``docs/tasks.md``: every task card's tables (spaces, episode, reward weights, driver, arguments
  and their defaults) from ``driveline_env.task_spec_dict(task, {})``, for every task registered
  with Gymnasium under ``driveline_env/``, and the info fields;
- ``docs/grpc.md``: the reference of every RPC, message and enum, from the comments of
  ``proto/driveline/v1/driveline.proto``.

    .venv/bin/python py_env/tools/gen_docs.py           # rewrite the generated blocks
    .venv/bin/python py_env/tools/gen_docs.py --check   # exit 1 if a page is stale

A generated block sits between ``<!-- generated: KEY -->`` and ``<!-- end generated -->``; the text
around it is written by hand. A task without its block in ``docs/tasks.md`` is an error.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
TASKS_PAGE = ROOT / "docs" / "tasks.md"
GRPC_PAGE = ROOT / "docs" / "grpc.md"
PROTO = ROOT / "proto" / "driveline" / "v1" / "driveline.proto"
BLOCK = re.compile(r"<!-- generated: (?P<key>[^>]+?) -->\n.*?<!-- end generated -->", re.S)

#: Type and meaning of every task option (the defaults come from the spec). An option the engine
#: has and this table lacks is an error, so a new option cannot go undocumented.
OPTION_DOCS: dict[str, tuple[str, str]] = {
    "params": ("dict[str, float]", "plant parameters by the paper's symbols (see [the model](model.md#parameters))"),
    "randomize": ("dict[str, [low, high]]", "per-episode multiplicative factors on parameters, drawn uniformly"),
    "noise": ("float or dict[str, float]", "scale of the robust tasks' sensor noise, or a std per channel name"),
    "delay_steps": ("int", "control periods between a command and its effect"),
    "lag_tau": ("float [s]", "first-order actuator lag time constant"),
    "control_period": ("float [s]", "control period"),
    "episode_seconds": ("float [s]", "episode length (truncation)"),
    "reward_weights": ("dict[str, float]", "`track`, `jerk`, `torque_rate` (see [Reward](#reward))"),
    "observe": ("str", '`"full"` appends the true plant state to the observation'),
    "autoreset_mode": ("str or `AutoresetMode`", "vector env only: `next_step`, `same_step` or `disabled`"),
    "substep": ("float [s]", "integration and reward-sampling substep"),
    "compensator": ("bool", "actions command the inverse-simulation compensator ([the paper](paper.md#compensator))"),
    "omega_b": ("float [rad/s]", "the compensator's derivative-filter break frequency (capped at `1/lag_tau`)"),
    "scenario": (
        "dict or None",
        "fixed scenario for every episode: TipIn `{t0, t1, onset, zeta, omega_n}`, "
        'SpeedTracking `{"points": [[t, v], ...]}`',
    ),
    "noop_model": ("bool", "benchmarking only: skip the plant and task dynamics (a step costs only the framework)"),
}


def registered_tasks() -> list[str]:
    """The task names registered with Gymnasium under ``driveline_env/``, in registration order."""
    import gymnasium

    import driveline_env  # noqa: F401  (registers the tasks)

    return [key.split("/", 1)[1] for key in gymnasium.registry if key.startswith("driveline_env/")]


def _num(x: float) -> str:
    """A number as the spec holds it, without a trailing ``.0``."""
    return f"{x:g}" if float(x) == x else repr(x)


def _cell(text: str) -> str:
    """Text for a table cell: pipes escaped, and brackets outside code spans too (``t[i] [s]``
    would read as a reference link)."""
    parts = str(text).replace("|", "\\|").split("`")
    for i in range(0, len(parts), 2):
        parts[i] = parts[i].replace("[", "\\[").replace("]", "\\]")
    return "`".join(parts)


def _value(name: str, value: Any, nominal_params: dict[str, float]) -> str:
    """An option's default as a table cell."""
    if name == "params":
        return "the paper's table" if value == nominal_params else f"`{json.dumps(value)}`"
    if name == "noise":
        nonzero = {k: v for k, v in value.items() if v}
        if not nonzero:
            return "0 (none)"
        return ", ".join(f"`{k}` {_num(v)}" for k, v in nonzero.items())
    if name == "randomize":
        if not value:
            return "`{}` (none)"
        return ", ".join(f"`{k}` ×[{_num(lo)}, {_num(hi)}]" for k, (lo, hi) in value.items())
    if name == "reward_weights":
        return ", ".join(f"`{k}` {_num(v)}" for k, v in value.items())
    if value is None:
        return "`None` (random)" if name == "scenario" else "`None`"
    if isinstance(value, bool):
        return f"`{value}`"
    if isinstance(value, str):
        return f'`"{value}"`'
    if isinstance(value, (int, float)):
        return _num(value)
    return f"`{json.dumps(value)}`"


def _channels(space: dict[str, Any], first: int = 0) -> list[str]:
    rows = []
    for i in range(first, len(space["names"])):
        rows.append(
            f"| {i} | `{space['names'][i]}` | {_cell(space['docs'][i])} | {_num(space['low'][i])} | "
            f"{_num(space['high'][i])} | {space['units'][i]} |"
        )
    return rows


def task_block(task: str) -> str:
    """The generated tables of one task's card."""
    import driveline_env
    import driveline_env.options

    spec = driveline_env.task_spec_dict(task, {})
    config = spec["config"]
    full = driveline_env.task_spec_dict(task, {"observe": "full"})["observation"]
    obs, act = spec["observation"], spec["action"]
    lo, hi = act["torque_limits"]
    lines = [
        "| | |",
        "|---|---|",
        f"| Gymnasium id | `driveline_env/{task}` |",
        f"| Action space | `Box({_num(act['low'][0])}, {_num(act['high'][0])}, {tuple(act['shape'])}, "
        f"{act['dtype']})`: engine torque {_num(lo)} … {_num(hi)} N·m |",
        f"| Observation space | `Box({tuple(obs['shape'])}, {obs['dtype']})`, bounds below |",
        f"| Episode | {spec['episode_steps']} steps of {_num(spec['control_period'])} s "
        f"({_num(config['episode_seconds'])} s, then truncation) |",
        f"| Reward weights | {_value('reward_weights', config['reward_weights'], {})} |",
    ]
    driver = spec["driver"]
    if driver is not None:
        pedal = driver["pedal"]
        pedal_text = f"pedal ζ {_num(pedal['zeta'])}, ωn {_num(pedal['omega_n'])} rad/s" if pedal else "no pedal"
        lines.append(
            f"| Driver model | gain {_num(driver['gain'])} N·m per m/s, {pedal_text}, "
            f"feedforward preview {driver['preview']:.3g} s |"
        )
    header = ["| index | name | meaning | min | max | unit |", "|---|---|---|---|---|---|"]
    lines += ["", "**Action space**", "", *header, *_channels(act)]
    lines += ["", "**Observation space**", "", *header, *_channels(obs)]
    lines += ["", f'With `observe="full"` ({full["shape"][0]} channels) the true plant state follows:', ""]
    lines += [*header, *_channels(full, first=obs["shape"][0])]
    lines += ["", "**Arguments** (keyword arguments of `gym.make`, `gym.make_vec` and the env classes)", ""]
    lines += ["| argument | type | default | description |", "|---|---|---|---|"]
    nominal = driveline_env.params({})
    order = list(driveline_env.options.OPTION_NAMES)
    for name in sorted(config, key=lambda n: (order.index(n) if n in order else len(order), n)):
        if name not in OPTION_DOCS:
            raise KeyError(f"option {name!r} of {task} has no entry in OPTION_DOCS ({__file__})")
        kind, doc = OPTION_DOCS[name]
        lines.append(f"| `{name}` | {kind} | {_value(name, config[name], nominal)} | {doc} |")
    return "\n".join(lines)


def info_block(tasks: list[str]) -> str:
    """The info fields (the same for every task; an error otherwise)."""
    import driveline_env

    specs = [driveline_env.task_spec_dict(t, {}) for t in tasks]
    fields = specs[0]["info_fields"]
    for task, spec in zip(tasks, specs, strict=True):
        if spec["info_fields"] != fields:
            raise ValueError(f"{task} has other info fields than {tasks[0]}: give it its own table")
    lines = ["| field | meaning |", "|---|---|"]
    lines += [f"| `{n}` | {_cell(d)} |" for n, d in zip(fields, specs[0]["info_docs"], strict=True)]
    return "\n".join(lines)


# -- the proto ---------------------------------------------------------------------------------


@dataclass
class Field:
    name: str
    kind: str
    number: str
    doc: str
    oneof: str = ""


@dataclass
class Decl:
    keyword: str  # "message", "enum" or "rpc"
    name: str
    doc: str
    fields: list[Field] = field(default_factory=list)
    request: str = ""
    response: str = ""


def parse_proto(text: str) -> tuple[str, list[Decl]]:
    """The service's comment and its RPCs, messages and enums with their comments, in file order."""
    decls: list[Decl] = []
    comment: list[str] = []
    service_doc = ""
    current: Decl | None = None
    oneof = ""
    rpc = re.compile(r"rpc (\w+)\((stream )?(\w+)\) returns \((stream )?(\w+)\);")
    member = re.compile(r"(?:(optional|repeated) )?([\w.<>, ]+?) (\w+) = (\d+);")
    enum_value = re.compile(r"(\w+) = (\d+);")
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("//"):
            comment.append(line[2:].strip())
            continue
        doc = " ".join(comment)
        comment = []
        if not line:
            continue
        if m := re.match(r"service (\w+) \{", line):
            service_doc = doc
        elif m := rpc.match(line):
            req = ("stream " if m[2] else "") + m[3]
            resp = ("stream " if m[4] else "") + m[5]
            decls.append(Decl("rpc", m[1], doc, request=req, response=resp))
        elif m := re.match(r"(message|enum) (\w+) \{(\})?", line):
            current = Decl(m[1], m[2], doc)
            decls.append(current)
            if m[3]:
                current = None
        elif m := re.match(r"oneof (\w+) \{", line):
            oneof = m[1]
        elif line == "}":
            if oneof:
                oneof = ""
            else:
                current = None
        elif current is not None and current.keyword == "enum" and (m := enum_value.match(line)):
            current.fields.append(Field(m[1], "", m[2], doc))
        elif current is not None and (m := member.match(line)):
            kind = " ".join(x for x in (m[1], m[2]) if x)
            current.fields.append(Field(m[3], kind, m[4], doc, oneof))
        elif current is not None or line.startswith("rpc"):
            raise ValueError(f"{PROTO.name}: cannot read {raw!r}")
    return service_doc, decls


def _link(kind: str, names: set[str]) -> str:
    """A field type, linked to its message's section when it is one of the proto's."""
    base = kind.split()[-1]
    if m := re.fullmatch(r"map<(\w+), (\w+)>", kind.replace("repeated ", "")):
        value = m[2]
        inner = f"[`{value}`](#{value.lower()})" if value in names else f"`{value}`"
        return f"map<`{m[1]}`, {inner}>"
    prefix = kind[: -len(base)]
    return f"{prefix}[`{base}`](#{base.lower()})" if base in names else f"`{kind}`"


def grpc_block() -> str:
    """The reference of the service: one table of RPCs, one section per message and enum."""
    service_doc, decls = parse_proto(PROTO.read_text())
    names = {d.name for d in decls if d.keyword != "rpc"}
    lines = [f"Service `driveline.v1.DrivelineEnv`: {_cell(service_doc)}", "", "### RPCs", ""]
    lines += ["| RPC | request → response | what it does |", "|---|---|---|"]
    for d in decls:
        if d.keyword == "rpc":
            lines.append(f"| `{d.name}` | {_link(d.request, names)} → {_link(d.response, names)} | {_cell(d.doc)} |")
    for keyword, title in (("message", "Messages"), ("enum", "Enums")):
        lines += ["", f"### {title}"]
        for d in decls:
            if d.keyword != keyword:
                continue
            lines += ["", f"#### {d.name}", ""]
            if d.doc:
                lines += [_cell(d.doc), ""]
            if not d.fields:
                lines.append("No fields.")
            elif keyword == "enum":
                lines += ["| value | number | meaning |", "|---|---|---|"]
                lines += [f"| `{f.name}` | {f.number} | {_cell(f.doc)} |" for f in d.fields]
            else:
                lines += ["| field | type | number | meaning |", "|---|---|---|---|"]
                for f in d.fields:
                    doc = f"(oneof `{f.oneof}`) {f.doc}" if f.oneof else f.doc
                    lines.append(f"| `{f.name}` | {_link(f.kind, names)} | {f.number} | {_cell(doc)} |")
    return "\n".join(lines)


# -- pages -------------------------------------------------------------------------------------


def blocks() -> dict[Path, dict[str, str]]:
    """Every generated block's fresh content, by page and key."""
    tasks = registered_tasks()
    task_blocks = {f"task {t}": task_block(t) for t in tasks}
    task_blocks["info fields"] = info_block(tasks)
    return {TASKS_PAGE: task_blocks, GRPC_PAGE: {"grpc reference": grpc_block()}}


def render(text: str, fresh: dict[str, str], page: Path) -> str:
    """``text`` with each generated block replaced by its fresh content."""
    missing = set(fresh) - set(block_keys(text))
    if missing:
        raise KeyError(f"{page.relative_to(ROOT)} has no block for {sorted(missing)}")

    def replace(m: re.Match[str]) -> str:
        key = m["key"]
        if key not in fresh:
            raise KeyError(f"{page.relative_to(ROOT)}: unknown generated block {key!r}")
        return f"<!-- generated: {key} -->\n{fresh[key]}\n<!-- end generated -->"

    return BLOCK.sub(replace, text)


def block_keys(text: str) -> list[str]:
    """The keys of the generated blocks in a page."""
    return [m["key"] for m in BLOCK.finditer(text)]


def stale() -> list[Path]:
    """The pages whose generated blocks differ from a fresh generation."""
    return [page for page, fresh in blocks().items() if render(page.read_text(), fresh, page) != page.read_text()]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a page is stale, change nothing")
    args = parser.parse_args()
    for page, fresh in blocks().items():
        text = page.read_text()
        new = render(text, fresh, page)
        if new == text:
            continue
        if args.check:
            print(f"{page.relative_to(ROOT)} is stale: run {Path(__file__).relative_to(ROOT)}", file=sys.stderr)
            return 1
        page.write_text(new)
        print(f"wrote {page.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
