"""Does the compensator's template shrinkage survive parameter uncertainty? The paper identifies
templates of its one nominal plant over a set of inputs and finds them far smaller behind the
inverse-simulation compensator between the crossover frequencies. Here the templates are taken over
a robust task's own family: the same paper inputs (tip-ins of 100–400 N·m from rest through the
pedal filter), applied to the nominal plant and to random parameter sets of the task's
``randomize`` ranges (the lash gap among them), identified in the environment as the task builds
the plant (``qft.environment_templates``: open loop, no delay, lag or noise, which would shift
every point alike). The compensator is the task's own: built on the nominal parameters with the
narrowest gap of the family.

``python -m driveline_agents.robust_templates [--task TipInRobust-v0] [--samples 12] [--out results]``
writes ``templates_robust.md`` and ``.json``: per design frequency, the template's area and
minimum covering radius in the Nichols plane (dB × degrees) without and with the compensator, for
the nominal plant alone and for the whole family, behind the paper's compensator and the task's.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from driveline_agents import cli
from driveline_agents.qft import environment_templates
from driveline_env import ident, task_spec_dict

#: The paper's Fig. 9 frequencies [rad/s].
FREQUENCIES = (0.5, 1.0, 2.0, 5.0, 12.0, 15.0, 18.0, 20.0)


def family_factors(task: str, samples: int, seed: int = 0) -> list[dict[str, float]]:
    """The nominal plant (no factors) and ``samples`` sets of uniform random factors over ``task``'s
    ``randomize`` ranges."""
    ranges = task_spec_dict(task)["config"]["randomize"]
    if not ranges:
        raise ValueError(f"{task} randomises no parameter: use a robust task")
    rng = np.random.default_rng(seed)
    return [{}] + [{k: float(rng.uniform(lo, hi)) for k, (lo, hi) in ranges.items()} for _ in range(samples)]


def sizes(points: np.ndarray) -> tuple[float, float]:
    """(area [dB·deg], covering radius [dB-deg units]) of one template in the Nichols plane."""
    return ident.template_area(points, "nichols"), ident.covering_radius(points, "nichols")


#: The compensators compared: the paper's (``TipIn-v0``'s: the nominal model, ωb = 45 rad/s) and
#: the robust task's own (its narrowest gap, ωb capped at 1/lag_tau).
COMPENSATORS = ("paper", "task")


def study(
    task: str = "TipInRobust-v0",
    samples: int = 12,
    seed: int = 0,
    freqs: Any = FREQUENCIES,
    levels: int = 3,
    record_samples: int = 1000,
) -> dict[str, Any]:
    """Template sizes per frequency without a compensator and behind each of ``COMPENSATORS``, for
    the nominal plant and for the family (nominal + ``samples`` random parameter sets), over
    ``ident.paper_inputs(levels)``."""
    w = np.asarray(freqs, dtype=float)
    inputs = ident.paper_inputs(levels)
    factors = family_factors(task, samples, seed)
    run = lambda t, comp: environment_templates(t, w, inputs, factors, compensator=comp, samples=record_samples)  # noqa: E731
    pts = {"off": run(task, False), "paper": run("TipIn-v0", True), "task": run(task, True)}
    nominal = slice(0, len(inputs))  # rows: factor sets slowest, the nominal first
    rows = []
    for k, wk in enumerate(w):
        row: dict[str, float] = {"omega": float(wk)}
        for which, sel in (("nominal", nominal), ("family", slice(None))):
            for tag, p in pts.items():
                row[f"{which}_area_{tag}"], row[f"{which}_radius_{tag}"] = sizes(p[sel, k])
            for tag in COMPENSATORS:
                for m in ("area", "radius"):
                    off, on = row[f"{which}_{m}_off"], row[f"{which}_{m}_{tag}"]
                    row[f"{which}_{m}_reduction_{tag}_pct"] = 100.0 * (1.0 - on / off) if off > 0 else 0.0
        rows.append(row)
    return {"task": task, "inputs": [list(i) for i in inputs], "factors": factors, "rows": rows}


def _span(rows: list[dict[str, float]], key: str) -> str:
    v = [r[key] for r in rows if 1.0 <= r["omega"] <= 15.0]
    return f"{min(v):.0f} to {max(v):.0f} %"


def write(result: dict[str, Any], out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    n_sets, task, rows = len(result["factors"]), result["task"], result["rows"]
    lines = [
        f"# Templates over {task}'s family, without and with the compensator\n",
        f"`python -m driveline_agents.robust_templates --task {task} --samples {n_sets - 1}`: the paper's "
        f"{len(result['inputs'])} inputs on the nominal plant and on {n_sets - 1} random parameter sets of the "
        "task's ranges (the lash gap ×0.5–1.5 among them); engine-torque command → wheel speed, identified in the "
        "environment. Template area [dB·deg] in the Nichols plane and, in parentheses, the reduction by the "
        "compensator (1 − with/without): the paper's (nominal model, ωb = 45 rad/s) and the task's own (the "
        "family's narrowest gap, ωb = 20 rad/s under the 50 ms lag).\n",
        "| ω [rad/s] | nominal plant | + paper's comp. | + task's comp. | family | + paper's comp. | + task's comp. |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cells = []
        for which in ("nominal", "family"):
            cells.append(f"{r[f'{which}_area_off']:.3g}")
            cells += [
                f"{r[f'{which}_area_{t}']:.3g} ({r[f'{which}_area_reduction_{t}_pct']:.0f} %)" for t in COMPENSATORS
            ]
        lines.append(f"| {r['omega']:g} | " + " | ".join(cells) + " |")
    lines.append(
        "\nBetween 1 and 15 rad/s the paper's compensator shrinks the nominal plant's templates by "
        f"{_span(rows, 'nominal_area_reduction_paper_pct')} and the family's by "
        f"{_span(rows, 'family_area_reduction_paper_pct')}; the task's compensator the nominal plant's by "
        f"{_span(rows, 'nominal_area_reduction_task_pct')} and the family's by "
        f"{_span(rows, 'family_area_reduction_task_pct')}."
    )
    md = out / "templates_robust.md"
    md.write_text("\n".join(lines) + "\n")
    js = out / "templates_robust.json"
    js.write_text(json.dumps(result, indent=1) + "\n")
    return [md, js]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m driveline_agents.robust_templates", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--task", default="TipInRobust-v0")
    ap.add_argument("--samples", type=cli.count(1), default=12, help="random parameter sets besides the nominal")
    ap.add_argument("--levels", type=cli.count(1), default=3, help="levels of the paper's input grid")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("results"))
    a = ap.parse_args(argv)
    result = study(a.task, a.samples, a.seed, levels=a.levels)
    for p in write(result, a.out):
        print(f"wrote {p}")
    print("\n".join((a.out / "templates_robust.md").read_text().splitlines()[-1:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "python -m driveline_agents.robust_templates"))
