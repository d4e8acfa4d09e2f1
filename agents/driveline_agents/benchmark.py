"""The controller benchmark: every controller (and committed agent) on a fixed, seeded scenario suite
per task, with and without the compensator, scored on ride quality and tracking.

``python -m driveline_agents.benchmark [--tasks ...] [--controllers ...] [--episodes N] [--seeds N]
[--backend grpc://...] [--ray [ADDRESS]] [--out results]`` writes ``benchmark.md`` (tables, best per
column in bold), ``benchmark.csv``, ``benchmark.json`` and PNGs (tip-in responses of every
controller on one axis; jerk vs tracking trade-off). Suite per task: ``seeds`` blocks of
``episodes`` random scenarios (seeds ``SUITE_SEED``, ``SUITE_SEED + 1``, ...: held out from the
controllers' tuning, which uses seeds below 10 000) plus named cases (TipIn: the paper's 50/100/400
N·m step tip-ins from rest, a tip-out and a coast → drive lash crossing; SpeedTracking: a
stop-and-go cycle), each run batched through one ``DrivelineVectorEnv``. Controllers that time
their steps (the MPCs) also report the time of a control step, per instance of the batch of random
episodes and alone (the named cases run one instance at a time).
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from driveline_agents import cli, metrics
from driveline_env import DrivelineVectorEnv

#: The first seed of the random scenarios (tuning uses seeds below it).
SUITE_SEED = 10_000
#: The tasks of the benchmark: each family's latest version, nominal and robust.
TASKS = ("TipIn-v0", "TipInRobust-v0", "SpeedTracking-v1", "SpeedTrackingRobust-v1")
#: A step tip-in: the pedal filter fast enough to be a step at the 10 ms control period.
STEP = {"zeta": 1.0, "omega_n": 60.0}
NAMED: dict[str, dict[str, dict[str, Any]]] = {
    "TipIn": {
        "tip-in 50 N·m": {"t0": 0.0, "t1": 50.0, "onset": 0.2, **STEP},
        "tip-in 100 N·m": {"t0": 0.0, "t1": 100.0, "onset": 0.2, **STEP},
        "tip-in 400 N·m": {"t0": 0.0, "t1": 400.0, "onset": 0.2, **STEP},
        "tip-out 150 → −50 N·m": {"t0": 150.0, "t1": -50.0, "onset": 0.5, "zeta": 1.0, "omega_n": 8.0},
        "coast → drive −40 → 150 N·m": {"t0": -40.0, "t1": 150.0, "onset": 0.5, "zeta": 0.8, "omega_n": 5.0},
    },
    "SpeedTracking": {
        "stop-and-go": {
            "points": [[0, 0], [1, 0], [5, 5], [9, 5], [12, 0], [15, 0], [20, 7], [24, 7], [28, 2], [30, 2]]
        },
    },
}
#: The named case whose acceleration the response plot shows, per family.
PLOT_CASE = {"TipIn": "tip-in 100 N·m", "SpeedTracking": "stop-and-go"}
#: Columns of the result, in order (mean and std over scenarios of each).
METRICS = (
    "reward",
    "rms_jerk",
    "peak_jerk",
    "vdv",
    "tracking_rmse",
    "response_time",
    "overshoot",
    "rms_torque_rate",
)
#: Higher is better only for the reward (and the normalised score).
HIGHER_IS_BETTER = {"reward", "score"}
#: The achievable bound's row (``driveline_agents.bound``): the tables' reference, never their best.
BOUND = "Bound (MPPI, true plant)"


def family(task: str) -> str:
    return "TipIn" if task.startswith("TipIn") else "SpeedTracking"


@dataclass
class Episode:
    """Per-period signals of one episode."""

    t: np.ndarray
    accel: np.ndarray
    reference: np.ndarray
    jerk_rms_sq: np.ndarray
    jerk_peak: np.ndarray
    command: np.ndarray
    reward: float
    track_error_sq: np.ndarray


def run_batch(
    make: Callable[[DrivelineVectorEnv], Any],
    task: str,
    n: int,
    seed: int,
    timings: list[float] | None = None,
    **opts: Any,
) -> list[Episode]:
    """``n`` episodes (one per instance) of ``task``; returns their traces. A controller that times
    its steps (``solve_times``, seconds per instance-step) adds them to ``timings``."""
    venv = DrivelineVectorEnv(task, n, **opts)
    try:
        ctrl = make(venv)
        obs, _ = venv.reset(seed=seed)
        ctrl.reset(obs)
        lo, hi = venv.spec_dict["action"]["torque_limits"]
        rows: dict[str, list[np.ndarray]] = {
            k: [] for k in ("accel", "reference", "jerk_rms_sq", "jerk_peak", "cmd", "track")
        }
        rew = np.zeros(n)
        done = np.zeros(n, dtype=bool)
        steps = np.zeros(n, dtype=int)
        while not done.all():
            a = ctrl.act(obs)
            obs, r, term, trunc, info = venv.step(a)
            live = ~done
            rew[live] += r[live]
            steps[live] += 1
            rows["accel"].append(info["accel"])
            rows["reference"].append(info["reference"])
            rows["jerk_rms_sq"].append(info["jerk_rms_sq"])
            rows["jerk_peak"].append(info["jerk_peak"])
            rows["cmd"].append(lo + (np.clip(a[:, 0], -1, 1) + 1) * 0.5 * (hi - lo))
            rows["track"].append(info["track_error_sq"])
            done |= term | trunc
        if timings is not None:
            timings.extend(getattr(ctrl, "solve_times", ()))
        period = float(venv.spec_dict["control_period"])
    finally:
        venv.close()
    arr = {k: np.stack(v, axis=1) for k, v in rows.items()}
    out = []
    for i in range(n):
        m = steps[i]
        out.append(
            Episode(
                np.arange(1, m + 1) * period,
                arr["accel"][i, :m],
                arr["reference"][i, :m],
                arr["jerk_rms_sq"][i, :m],
                arr["jerk_peak"][i, :m],
                arr["cmd"][i, :m],
                float(rew[i]),
                arr["track"][i, :m],
            )
        )
    return out


def score(ep: Episode, fam: str, period: float) -> dict[str, float]:
    """The metrics of one episode (TipIn response time and overshoot of the acceleration towards the
    reference's extreme after the pedal moves; NaN for SpeedTracking)."""
    out = {
        "reward": ep.reward,
        "rms_jerk": float(np.sqrt(np.mean(ep.jerk_rms_sq))),
        "peak_jerk": float(np.max(ep.jerk_peak)),
        "vdv": metrics.vdv(ep.accel, period),
        "tracking_rmse": float(np.sqrt(np.mean(ep.track_error_sq))),
        "rms_torque_rate": metrics.rms_rate(ep.command, period),
        "response_time": float("nan"),
        "overshoot": float("nan"),
    }
    if fam == "TipIn":
        ref = ep.reference
        k = int(np.argmax(np.abs(ref - ref[0])))
        y0, y1 = float(ref[0]), float(ref[k])
        if abs(y1 - y0) > 0.05:
            out["response_time"] = metrics.response_time(ep.t, ep.accel, y0, y1)
            out["overshoot"] = metrics.overshoot(ep.accel, y0, y1)
    return out


def controllers(
    designs: str = "agents/designs", models: str = "agents/models"
) -> dict[str, tuple[Callable, bool | None, str | None]]:
    """Name → (factory, the compensator setting it is bound to or None for both, the task family it
    is bound to or None for all). A trained agent runs on its task's family (nominal and robust)
    with the compensator setting it was trained with."""
    from driveline_agents.evaluate import controller_factories
    from driveline_agents.qft import Design

    # A design made for one family's plant runs on that family's tasks only.
    design_family = {d.name: d.family for d in map(Design.load, sorted(Path(designs).glob("*.json")))}
    out: dict[str, tuple[Callable, bool | None, str | None]] = {}
    for name, make in controller_factories(designs).items():
        out[name] = (make, None, design_family.get(name))
    for card in sorted(Path(models).glob("*/card.json")):
        from driveline_agents.train import load_agent

        c = json.loads(card.read_text())
        agent = load_agent(card.parent)
        bound = bool(c["options"].get("compensator", False))
        out[c["name"]] = (lambda v, agent=agent: agent, bound, family(c["task"]))
    return out


def cells(tasks: list[str], names: list[str] | None) -> list[tuple[str, str, bool]]:
    """The (controller, task, compensator) cells of a run, in table order."""
    table = controllers()
    if names:
        unknown = [n for n in names if n not in table]
        if unknown:
            raise SystemExit(f"unknown controllers {unknown}; known: {', '.join(table)}")
        table = {n: table[n] for n in names}
    return [
        (name, task, comp)
        for task in tasks
        for name, (_, bound, fam) in table.items()
        for comp in (False, True)
        if (bound is None or bound == comp) and (fam is None or fam == family(task))
    ]


@functools.lru_cache(maxsize=4)
def _table(designs: str, models: str) -> dict[str, tuple[Callable, bool | None, str | None]]:
    # Loaded once per process (a Ray worker runs many cells).
    return controllers(designs, models)


def run_cell(
    name: str,
    task: str,
    comp: bool,
    episodes: int,
    block: int,
    backend: str | None,
    designs: str = "agents/designs",
    models: str = "agents/models",
) -> dict[str, Any]:
    """One cell: seed block ``block`` of a (controller, task, compensator) suite, i.e. the random
    scenarios seeded ``SUITE_SEED + block * episodes`` … ``SUITE_SEED + (block + 1) * episodes - 1``,
    plus the named cases in block 0. A pure function of its arguments (every episode is seeded), so any process, local
    or on a Ray worker, gives the same numbers; ``combine`` pools the blocks."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        make = _table(designs, models)[name][0]
        fam = family(task)
        opts: dict[str, Any] = {"compensator": comp, "backend": backend}
        batch_times: list[float] = []
        single_times: list[float] = []
        eps = run_batch(make, task, episodes, SUITE_SEED + block * episodes, batch_times, **opts)
        named = []
        if block == 0:
            for case, scenario in NAMED[fam].items():
                named += [(case, e) for e in run_batch(make, task, 1, 0, single_times, scenario=scenario, **opts)]
    period = 0.01
    trace = next(((e.t, e.accel, e.reference) for c, e in named if c == PLOT_CASE[fam]), None)
    return {
        "controller": name,
        "task": task,
        "compensator": comp,
        "block": block,
        "random": [score(e, fam, period) for e in eps],
        "named": {case: score(e, fam, period) for case, e in named},
        "solve_time": _timing(batch_times, single_times, period),
        "_trace": None if trace is None else tuple(np.asarray(x) for x in trace),
    }


def _timing(batch: list[float], single: list[float], period: float) -> dict[str, Any] | None:
    """Median and p99 of a control step's time per instance [s] in the batch of random episodes
    and alone (the named cases), and whether the single instance's p99 fits the period."""
    if not batch:
        return None
    out: dict[str, Any] = {}
    for key, t in (("batch", batch), ("single", single)):
        if t:
            out[key] = {"median": float(np.median(t)), "p99": float(np.percentile(t, 99)), "steps": len(t)}
    out["fits_period"] = bool(out.get("single", out["batch"])["p99"] < period)
    return out


def combine(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """One table row from a cell's seed blocks (in block order): metrics mean and std over all
    their random scenarios and the named cases; with several blocks also the blocks' mean rewards
    (their spread shows how much the suite's size matters)."""
    first = parts[0]
    rows = [r for p in parts for r in p["random"]] + list(first["named"].values())

    def stat(f: Callable[[list[float]], float], m: str) -> float:
        return float(f([r[m] for r in rows])) if any(np.isfinite(r[m]) for r in rows) else float("nan")

    out = {
        "controller": first["controller"],
        "task": first["task"],
        "compensator": first["compensator"],
        "scenarios": len(rows),
        "mean": {m: stat(np.nanmean, m) for m in METRICS},
        "std": {m: stat(np.nanstd, m) for m in METRICS},
        "named": first["named"],
        "solve_time": first.get("solve_time"),
        # Per scenario, random then named: the normalised score pairs them episode by episode.
        "rewards": [float(r["reward"]) for r in rows],
        # The trace the response plot shows (left out of the JSON).
        "_trace": first["_trace"],
    }
    if len(parts) > 1:
        out["block_reward"] = [float(np.mean([r["reward"] for r in p["random"]])) for p in parts]
    return out


def run(
    tasks: list[str],
    names: list[str] | None,
    episodes: int,
    backend: str | None,
    progress: bool = True,
    ray_address: str | None = None,
    ray_workers: int | None = None,
    seeds: int = 1,
) -> list[dict[str, Any]]:
    """Every (controller, task, compensator) cell over ``seeds`` seed blocks of ``episodes`` random
    scenarios each, serially or (``ray_address``) with every (cell, block) a Ray task: ``"local"``
    starts a Ray cluster on this machine, anything else is a cluster address."""
    from tqdm import tqdm

    if seeds < 1 or episodes < 1:
        raise ValueError(f"episodes and seeds must be at least 1, got {episodes} and {seeds}")
    todo = cells(tasks, names)
    # Absolute paths: Ray workers need not share the driver's working directory.
    where = (str(Path("agents/designs").resolve()), str(Path("agents/models").resolve()))
    args = [(*c, episodes, b, backend, *where) for c in todo for b in range(seeds)]
    if ray_address is None:
        parts = [run_cell(*a) for a in tqdm(args, desc="benchmark", disable=not progress)]
    else:
        from driveline_agents.ray_utils import ray_map

        # Longest cells first (by episode length), so that no long cell starts last and runs alone.
        cost = {t: _episode_steps(t) for t in tasks}
        order = sorted(range(len(args)), key=lambda i: -cost[args[i][1]])
        done = ray_map(
            run_cell, [args[i] for i in order], ray_address, desc="benchmark", progress=progress, workers=ray_workers
        )
        parts = [None] * len(args)
        for i, part in zip(order, done, strict=True):
            parts[i] = part
    return [combine(parts[k * seeds : (k + 1) * seeds]) for k in range(len(todo))]


def _episode_steps(task: str) -> int:
    from driveline_env.options import task_spec_dict

    return int(task_spec_dict(task)["episode_steps"])


def plot(results: list[dict[str, Any]], out: Path) -> list[Path]:
    """Per task: the named case's acceleration for every controller on one axis, and the jerk vs
    tracking trade-off of every cell."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for task in dict.fromkeys(r["task"] for r in results):
        rows = [r for r in results if r["task"] == task]
        fig, ax = plt.subplots(figsize=(8, 4.5), dpi=110)
        ref_drawn = False
        for r in rows:
            if r.get("_trace") is None:
                continue
            t, a, ref = r["_trace"]
            if not ref_drawn:
                ax.plot(t, ref, "k--", lw=1.2, label="reference")
                ref_drawn = True
            ax.plot(t, a, lw=0.9, label=f"{r['controller']} ({'comp' if r['compensator'] else 'no comp'})")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("vehicle acceleration [m/s²]")
        ax.set_title(f"{task}: {PLOT_CASE[family(task)]}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, ncol=2)
        fig.tight_layout()
        p = out / f"benchmark_{task.split('-')[0].lower()}_response.png"
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)
        fig, ax = plt.subplots(figsize=(6.5, 4.5), dpi=110)
        for r in rows:
            ax.plot(r["mean"]["tracking_rmse"], r["mean"]["rms_jerk"], "o" if r["compensator"] else "s")
            ax.annotate(
                f"{r['controller']}{'+c' if r['compensator'] else ''}",
                (r["mean"]["tracking_rmse"], r["mean"]["rms_jerk"]),
                fontsize=6,
            )
        ax.set_xlabel("tracking RMSE")
        ax.set_ylabel("RMS jerk [m/s³]")
        ax.set_title(f"{task}: jerk vs tracking (o: with compensator, □: without)")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        p = out / f"benchmark_{task.split('-')[0].lower()}_tradeoff.png"
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)
    return paths


def load_bound(path: Path) -> dict[str, dict[str, Any]]:
    """The achievable bound's row per task from its cache (``python -m driveline_agents.bound``,
    too slow to recompute in every benchmark run), in ``combine``'s form; empty if absent."""
    return load_bound_data(json.loads(path.read_text())) if path.exists() else {}


def load_bound_data(data: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """``load_bound`` of the cache's parsed JSON."""
    rows = {}
    for cell in data["cells"]:
        tr = cell.get("trace")
        trace = None
        if tr is not None:
            t = tr["period"] * np.arange(1, len(tr["accel"]) + 1)
            trace = (t, np.asarray(tr["accel"]), np.asarray(tr["reference"]))
        row = combine([{**cell, "_trace": trace}])
        row["suite"] = {"first_seed": cell["first_seed"], "passthrough": cell["passthrough"]}
        rows[cell["task"]] = row
    return rows


def add_bound(results: list[dict[str, Any]], bound: dict[str, dict[str, Any]], episodes: int) -> list[dict[str, Any]]:
    """``results`` with the bound's row after each task's rows where the cache has the run's suite
    (``episodes`` random scenarios from ``SUITE_SEED`` and the same named cases: the scores pair
    episodes), and every row's normalised score where the task has the bound."""
    out: list[dict[str, Any]] = []
    for task in dict.fromkeys(r["task"] for r in results):
        rows = [r for r in results if r["task"] == task]
        b = bound.get(task)
        if b is not None and (
            b["suite"]["first_seed"] != SUITE_SEED
            or b["scenarios"] != rows[0]["scenarios"]
            or set(b["named"]) != set(rows[0]["named"])
        ):
            warnings.warn(
                f"{task}: the cached bound is of another suite ({b['scenarios']} scenarios); left out", stacklevel=2
            )
            b = None
        if b is not None:
            rows = [*rows, b]
            for r in rows:
                r["score"] = normalised(r["rewards"], b["suite"]["passthrough"], b["rewards"], len(b["named"]))
        out += rows
    return out


def normalised(rewards: list[float], passthrough: list[float], bound: list[float], named: int) -> float:
    """The normalised score, averaged over the suite: each episode's ``(r − P) / (B − P)`` with
    ``P`` and ``B`` PassThrough's and the bound's references (0 = PassThrough, 1 = the bound).
    Rewards run random episodes then the ``named`` cases, paired with ``passthrough`` and
    ``bound`` by seed and case. The references are per task for the random episodes (their means
    over the suite, as Atari's human-normalised score takes one reference per game) and per case
    for each named one: per random episode they would be ill-posed, as a calm episode leaves
    nothing to gain (TipIn-v0's suite has two with |B − P| < 0.01, where any controller's ratio is
    noise)."""
    r, p, b = (np.asarray(x, dtype=float) for x in (rewards, passthrough, bound))
    if not r.shape == p.shape == b.shape:
        raise ValueError(f"scores need the same episodes: {len(r)}, {len(p)} and {len(b)} rewards")
    k = len(r) - named
    p_ref = np.concatenate([np.full(k, p[:k].mean()), p[k:]])
    b_ref = np.concatenate([np.full(k, b[:k].mean()), b[k:]])
    return float(np.mean((r - p_ref) / (b_ref - p_ref)))


def summary(results: list[dict[str, Any]]) -> list[str]:
    """The summary table (markdown lines): each controller's mean episode reward per task, without /
    with the compensator, the best of each task in bold (the README quotes it)."""
    tasks = list(dict.fromkeys(r["task"] for r in results))
    cell_names = {r["controller"] for r in results}
    cell = {(r["controller"], r["task"], r["compensator"]): r["mean"]["reward"] for r in results}
    best = {t: max(v for (n, tt, _), v in cell.items() if tt == t and n != BOUND) for t in tasks}

    def fmt(name: str, task: str, comp: bool) -> str:
        v = cell.get((name, task, comp))
        if v is None:
            return "—"
        return f"**{v:.3g}**" if v == best[task] else f"{v:.3g}"

    lines = [
        "Mean episode reward over each task's suite (higher is better), without / with the compensator; "
        "the best of each task in bold"
        + (f" (the {BOUND} row, the achievable reference, apart).\n" if BOUND in cell_names else ".\n"),
        "| controller | " + " | ".join(tasks) + " |",
        "|---|" + "---|" * len(tasks),
    ]
    for name in dict.fromkeys(r["controller"] for r in results):
        lines.append(f"| {name} | " + " | ".join(f"{fmt(name, t, False)} / {fmt(name, t, True)}" for t in tasks) + " |")
    return lines


def write(results: list[dict[str, Any]], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    plain = [{k: v for k, v in r.items() if not k.startswith("_")} for r in results]
    (out / "benchmark.json").write_text(json.dumps(plain, indent=1) + "\n")
    with (out / "benchmark.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["controller", "task", "compensator", "scenarios"]
            + [f"{m}_{s}" for m in METRICS for s in ("mean", "std")]
            + ["normalised_score"]
        )
        for r in results:
            w.writerow(
                [r["controller"], r["task"], r["compensator"], r["scenarios"]]
                + [f"{r[s][m]:.6g}" for m in METRICS for s in ("mean", "std")]
                + ["" if r.get("score") is None else f"{r['score']:.6g}"]
            )
    lines = ["# Benchmark\n", *summary(results), "\nMean ± std over each task's suite; best per column in **bold**.\n"]
    if any(r["controller"] == BOUND for r in results):
        lines.append(
            f"{BOUND}: the achievable reference (`python -m driveline_agents.bound`, cached in bound.json), "
            "not a controller: it is left out of the bold. score: the normalised score, per episode "
            "(r − P) / (B − P) averaged over the suite, with P and B PassThrough's and the bound's mean "
            "reward over the random episodes (for a named case: on the case) (0 = PassThrough "
            "without the compensator, 1 = the bound).\n"
        )
    for task in dict.fromkeys(r["task"] for r in results):
        rows = [r for r in results if r["task"] == task]
        scored = any(r.get("score") is not None for r in rows)
        cols = ["reward", *(["score"] if scored else []), *METRICS[1:]]
        lines.append(f"\n## {task}\n")
        lines.append("| controller | compensator | " + " | ".join(cols) + " |")
        lines.append("|---|---|" + "---|" * len(cols))

        def value(r: dict[str, Any], m: str) -> tuple[float, str]:
            if m == "score":
                v = r.get("score")
                # + 0.0 after rounding: PassThrough's score is 0 up to rounding, shown without a sign.
                return (float("nan"), "—") if v is None else (v, f"{round(v, 3) + 0.0:.3f}")
            v, s = r["mean"][m], r["std"][m]
            return v, ("—" if not np.isfinite(v) else f"{v:.3g} ± {s:.2g}")

        best = {}
        for m in cols:
            vals = [v for r in rows if r["controller"] != BOUND for v, _ in [value(r, m)] if np.isfinite(v)]
            if vals:
                best[m] = max(vals) if m in HIGHER_IS_BETTER else min(vals)
        for r in rows:
            cells = []
            for m in cols:
                v, txt = value(r, m)
                cells.append(f"**{txt}**" if r["controller"] != BOUND and m in best and v == best[m] else txt)
            lines.append(f"| {r['controller']} | {'on' if r['compensator'] else 'off'} | " + " | ".join(cells) + " |")
    timed = [r for r in results if r.get("solve_time")]
    if timed:
        lines += [
            "\n## Time of a control step\n",
            "Per instance: in the batch of random episodes (the solver's work spread over the batch) and "
            "alone (the named cases, one instance per env); fits: the single instance's p99 within the "
            "10 ms control period.\n",
            "| controller | task | compensator | batch median [ms] | batch p99 [ms] | single median [ms] "
            "| single p99 [ms] | fits 10 ms |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in timed:
            t = r["solve_time"]
            b, one = t["batch"], t.get("single", {"median": float("nan"), "p99": float("nan")})
            lines.append(
                f"| {r['controller']} | {r['task']} | {'on' if r['compensator'] else 'off'} | "
                f"{1e3 * b['median']:.3f} | {1e3 * b['p99']:.3f} | {1e3 * one['median']:.3f} | "
                f"{1e3 * one['p99']:.3f} | {'yes' if t['fits_period'] else 'no'} |"
            )
    (out / "benchmark.md").write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m driveline_agents.benchmark", description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", nargs="+", default=list(TASKS))
    ap.add_argument("--controllers", nargs="+", default=None)
    ap.add_argument("--episodes", type=cli.count(1), default=32, help="random scenarios per seed block")
    ap.add_argument(
        "--seeds", type=cli.count(1), default=1, metavar="N",
        help="seed blocks per cell: N × EPISODES random scenarios, seeds 0, 1, ...; each block its own (Ray) task",
    )  # fmt: skip
    ap.add_argument("--backend", default=None)
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument(
        "--bound", type=Path, default=Path("results/bound.json"), metavar="PATH",
        help="the achievable bound's cache (python -m driveline_agents.bound): its row and the normalised "
        "score join every task's table if the file exists and has the run's suite",
    )  # fmt: skip
    ap.add_argument("--no-bound", dest="bound", action="store_const", const=None, help="leave the bound out")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument(
        "--ray",
        nargs="?",
        const="local",
        default=None,
        metavar="ADDRESS",
        help="run the cells as Ray tasks: on a local Ray cluster started for the run, or on the cluster at "
        "ADDRESS (e.g. ray://head:10001 or auto); extra [ray]",
    )
    a = ap.parse_args(argv)
    results = run(
        a.tasks, a.controllers, a.episodes, a.backend, progress=not a.no_progress, ray_address=a.ray, seeds=a.seeds
    )
    if a.bound is not None:
        results = add_bound(results, load_bound(a.bound), a.episodes * a.seeds)
    write(results, a.out)
    pngs = plot(results, a.out)
    print(f"wrote {a.out}/benchmark.md, .csv, .json and {len(pngs)} PNGs")
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "python -m driveline_agents.benchmark"))
