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

from driveline_agents import cli, metrics, stats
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
        for seed in other_seeds(c):
            other = load_agent(card.parent, seed)
            out[seed_variant(c["name"], seed)] = (lambda v, agent=other: agent, bound, family(c["task"]))
    return out


def other_seeds(card: dict[str, Any]) -> list[int]:
    """The training seeds of an agent besides its committed (median) one, whose models the
    benchmark also scores: a row pools every training seed's episodes."""
    return [int(s["seed"]) for s in card.get("seeds", []) if int(s["seed"]) != int(card["seed"])]


def seed_variant(name: str, seed: int) -> str:
    """The table key of an agent's other training seed (never a row of its own)."""
    return f"{name}#seed{seed}"


def _variants(name: str, table: dict[str, Any]) -> list[str | None]:
    """The models a row runs: its own (None), then its other training seeds'."""
    prefix = f"{name}#seed"
    return [None, *(k for k in table if k.startswith(prefix))]


def cells(
    tasks: list[str], names: list[str] | None, designs: str = "agents/designs", models: str = "agents/models"
) -> list[tuple[str, str, bool]]:
    """The (controller, task, compensator) cells of a run, in table order."""
    table = {k: v for k, v in _table(designs, models).items() if "#seed" not in k}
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
    variant: str | None = None,
) -> dict[str, Any]:
    """One cell: seed block ``block`` of a (controller, task, compensator) suite, i.e. the random
    scenarios seeded ``SUITE_SEED + block * episodes`` … ``SUITE_SEED + (block + 1) * episodes - 1``,
    plus the named cases in block 0 (``variant``: another training seed of an agent, see
    ``seed_variant``, on the random scenarios only). A pure function of its arguments (every
    episode is seeded), so any process, local or on a Ray worker, gives the same numbers;
    ``combine`` pools the blocks."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        make = _table(designs, models)[variant or name][0]
        fam = family(task)
        opts: dict[str, Any] = {"compensator": comp, "backend": backend}
        batch_times: list[float] = []
        single_times: list[float] = []
        eps = run_batch(make, task, episodes, SUITE_SEED + block * episodes, batch_times, **opts)
        named = []
        if block == 0 and variant is None:
            for case, scenario in NAMED[fam].items():
                named += [(case, e) for e in run_batch(make, task, 1, 0, single_times, scenario=scenario, **opts)]
    period = 0.01
    trace = next(((e.t, e.accel, e.reference) for c, e in named if c == PLOT_CASE[fam]), None)
    return {
        "controller": name,
        "task": task,
        "compensator": comp,
        "block": block,
        "variant": variant,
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

    random = [r for p in parts for r in p["random"]]

    def iqm(m: str) -> float:
        v = [r[m] for r in random if np.isfinite(r[m])]
        return stats.iqm(v) if v else float("nan")

    out = {
        "controller": first["controller"],
        "task": first["task"],
        "compensator": first["compensator"],
        "scenarios": len(rows),
        "mean": {m: stat(np.nanmean, m) for m in METRICS},
        "std": {m: stat(np.nanstd, m) for m in METRICS},
        # Over the random episodes only (the named cases have their own table).
        "iqm_metrics": {m: iqm(m) for m in METRICS},
        "named": first["named"],
        "solve_time": first.get("solve_time"),
        # Per scenario, random then named: the normalised score pairs them episode by episode.
        "rewards": [float(r["reward"]) for r in rows],
        # The trace the response plot shows, and the trade-off plot's per-episode metrics (left
        # out of the JSON).
        "_trace": first["_trace"],
        "_random": {m: [float(r[m]) for r in random] for m in ("rms_jerk", "tracking_rmse")},
    }
    own = [p for p in parts if p.get("variant") is None]
    if len(own) > 1:
        out["block_reward"] = [float(np.mean([r["reward"] for r in p["random"]])) for p in own]
    if len(own) < len(parts):
        # An agent's training seeds pooled: each seed's IQM reward on the suite, the row's own first.
        seeds: dict[str | None, list[float]] = {}
        for p in parts:
            seeds.setdefault(p.get("variant"), []).extend(r["reward"] for r in p["random"])
        out["training_seeds"] = len(seeds)
        out["seed_iqm_reward"] = [stats.iqm(v) for v in seeds.values()]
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
    models: str = "agents/models",
) -> list[dict[str, Any]]:
    """Every (controller, task, compensator) cell over ``seeds`` seed blocks of ``episodes`` random
    scenarios each, serially or (``ray_address``) with every (cell, block) a Ray task: ``"local"``
    starts a Ray cluster on this machine, anything else is a cluster address. An agent's row
    pools its training seeds (``models``: the committed agents' directory)."""
    from tqdm import tqdm

    if seeds < 1 or episodes < 1:
        raise ValueError(f"episodes and seeds must be at least 1, got {episodes} and {seeds}")
    # Absolute paths: Ray workers need not share the driver's working directory.
    where = (str(Path("agents/designs").resolve()), str(Path(models).resolve()))
    todo = cells(tasks, names, *where)
    table = _table(*where)
    # Per cell: its (training seed, seed block) parts, the row's own model first.
    per_cell = [
        [(*c, episodes, b, backend, *where, v) for v in _variants(c[0], table) for b in range(seeds)] for c in todo
    ]
    args = [a for cell in per_cell for a in cell]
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
    out, i = [], 0
    for cell in per_cell:
        out.append(combine(parts[i : i + len(cell)]))
        i += len(cell)
    return out


def _episode_steps(task: str) -> int:
    from driveline_env import task_spec_dict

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
        fig, ax = plt.subplots(figsize=(7, 5), dpi=110)
        for r in rows:
            # IQM over the random episodes with its 95 % bootstrap interval, on both axes.
            per = r.get("_random", {})
            if not per.get("rms_jerk"):
                continue
            (xm, xl, xh), (ym, yl, yh) = (stats.iqm_interval(per[m], reps=2000) for m in ("tracking_rmse", "rms_jerk"))
            ax.errorbar(xm, ym, xerr=[[xm - xl], [xh - xm]], yerr=[[ym - yl], [yh - ym]],
                        fmt="o" if r["compensator"] else "s", ms=4, lw=0.8, capsize=2)  # fmt: skip
            ax.annotate(f"{r['controller']}{'+c' if r['compensator'] else ''}", (xm, ym), fontsize=6)
        ax.set_xlabel("tracking RMSE (IQM, 95 % CI)")
        ax.set_ylabel("RMS jerk [m/s³] (IQM, 95 % CI)")
        ax.set_title(f"{task}: jerk vs tracking (o: with compensator, □: without)")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        p = out / f"benchmark_{task.split('-')[0].lower()}_tradeoff.png"
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)
        scored = [r for r in rows if "scores" in r and r["controller"] != BOUND]
        if scored:
            paths.append(_profile_plot(plt, task, scored, out))
    return paths


def _profile_plot(plt: Any, task: str, rows: list[dict[str, Any]], out: Path) -> Path:
    """The task's performance profiles (rliable's): per controller, at its better compensator setting
    by IQM score, the fraction of random episodes whose normalised score exceeds τ."""
    best: dict[str, dict[str, Any]] = {}
    for r in rows:
        if r["controller"] not in best or r["iqm"]["score"][0] > best[r["controller"]]["iqm"]["score"][0]:
            best[r["controller"]] = r
    taus = np.linspace(-1.0, 1.2, 221)
    prof = stats.profiles({_row(r): _random(r, "scores") for r in best.values()}, taus)
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for i, (name, y) in enumerate(sorted(prof.items(), key=lambda kv: -kv[1].sum())):
        # Ten colours, then the same ten dashed.
        ax.plot(taus, y, lw=1.1, ls="-" if i < 10 else "--", label=name)
    ax.set_xlabel("normalised score τ (0 = PassThrough, 1 = bound)")
    ax.set_ylabel("fraction of episodes with score > τ")
    ax.set_title(f"{task}: performance profiles ({len(_random(rows[0], 'scores'))} random episodes)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    p = out / f"benchmark_{task.split('-')[0].lower()}_profile.png"
    fig.savefig(p)
    plt.close(fig)
    return p


#: ``benchmark.json``'s format (``benchmark_schema.json``, a JSON Schema): its name, and its version,
#: which changes when a field changes meaning or goes away.
SCHEMA = "driveline_agents/benchmark"
SCHEMA_VERSION = 2
SCHEMA_FILE = Path(__file__).with_name("benchmark_schema.json")


def load_results(path: Path) -> list[dict[str, Any]]:
    """The rows of a ``benchmark.json`` (``ValueError`` if it is not this version's format)."""
    data = json.loads(Path(path).read_text())
    if not isinstance(data, dict) or data.get("schema") != SCHEMA or data.get("version") != SCHEMA_VERSION:
        got = data.get("version") if isinstance(data, dict) else "a bare list (version 1)"
        raise ValueError(f"{path}: not a {SCHEMA} version {SCHEMA_VERSION} file (got {got}): rerun make benchmark")
    return data["rows"]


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
                # A row pooling k training seeds has its random episodes k times over.
                k = r.get("training_seeds", 1)
                pt, bd = (_tiled(x, len(b["named"]), k) for x in (b["suite"]["passthrough"], b["rewards"]))
                r["scores"] = [float(x) for x in normalised(r["rewards"], pt, bd)]
        out += rows
    return out


def _tiled(rewards: list[float], named: int, k: int) -> list[float]:
    """Per-scenario rewards (random, then ``named`` named cases) with the random part ``k`` times."""
    cut = len(rewards) - named
    return list(rewards[:cut]) * k + list(rewards[cut:])


#: A random episode's PassThrough → bound gap is floored at this fraction of the suite's median gap.
GAP_FLOOR = 0.01


def normalised(rewards: Any, passthrough: Any, bound: Any) -> np.ndarray:
    """The normalised score of each episode, ``(r − P) / (B − P)`` with ``P`` and ``B``
    PassThrough's and the bound's rewards on the same episode (0 = PassThrough, 1 = the bound),
    the three paired by seed and named case. On a calm episode the bound gains almost nothing
    (TipIn-v0's suite has two episodes with |B − P| < 0.01, against a median of about 30), and
    the ratio would be noise: the gap is floored at ``GAP_FLOOR`` of the median gap. Rows are
    summarised by the IQM of their scores, which also trims such episodes."""
    r, p, b = (np.asarray(x, dtype=float) for x in (rewards, passthrough, bound))
    if not r.shape == p.shape == b.shape:
        raise ValueError(f"scores need the same episodes: {len(r)}, {len(p)} and {len(b)} rewards")
    gap = b - p
    return (r - p) / np.maximum(gap, GAP_FLOOR * np.median(gap))


def agent_names(models: Path = Path("agents/models")) -> set[str]:
    """The committed agents' row names (their cards'), without loading them."""
    return {json.loads(c.read_text())["name"] for c in models.glob("*/card.json")}


def _random(r: dict[str, Any], key: str) -> list[float]:
    """A row's per-episode ``key`` (rewards or scores) of its random episodes only."""
    v = r[key]
    return v[: len(v) - len(r["named"])]


def add_statistics(results: list[dict[str, Any]], agents: set[str]) -> list[dict[str, Any]]:
    """Each row's IQM of the reward (and of the normalised score where the task has the bound)
    over its random episodes with 95 % bootstrap intervals, and its probability of improvement
    (on the normalised score where the task has the bound, else on the reward) over PassThrough
    (without the compensator) and over the task's best classical row (by IQM reward; not an agent
    in ``agents``, not the bound), as ``[estimate, lower, upper]``."""
    for task in dict.fromkeys(r["task"] for r in results):
        rows = [r for r in results if r["task"] == task]
        for r in rows:
            r["iqm"] = {"reward": list(stats.iqm_interval(_random(r, "rewards")))}
            if "scores" in r:
                r["iqm"]["score"] = list(stats.iqm_interval(_random(r, "scores")))
        base = next((r for r in rows if r["controller"] == "PassThrough" and not r["compensator"]), None)
        classical = [r for r in rows if r["controller"] not in agents and r["controller"] != BOUND]
        best = max(classical, key=lambda r: r["iqm"]["reward"][0], default=None)
        # On the normalised score where the task has the bound (as rliable does on Atari's): it
        # takes each episode's difficulty out, which spreads the rewards over orders of magnitude.
        key = "scores" if all("scores" in r for r in rows) else "rewards"
        for r in rows:
            imp = {}
            for label, other in (("PassThrough", base), ("best_classical", best)):
                if other is not None:
                    p = stats.improvement(_random(r, key), _random(other, key))
                    imp[label] = {"row": _row(other), "on": key[:-1], "p": list(p)}
            r["improvement"] = imp
    return results


def _row(r: dict[str, Any]) -> str:
    return f"{r['controller']} ({'on' if r['compensator'] else 'off'})"


def headline(results: list[dict[str, Any]], agents: set[str]) -> str:
    """The results in one paragraph (the README quotes it, a test holds it): per task the best
    classical row by IQM reward with its normalised score, the best agent's row against it, and
    how the bound compares."""
    parts, agent_parts, bound_p = [], [], []
    for task in dict.fromkeys(r["task"] for r in results):
        rows = [r for r in results if r["task"] == task]
        # add_statistics chose the task's best classical row; every row names it.
        best_name = rows[0]["improvement"]["best_classical"]["row"]
        best = next(r for r in rows if _row(r) == best_name)
        score = f", score {best['iqm']['score'][0]:.2f}" if "score" in best["iqm"] else ""
        parts.append(f"{task} {_row(best)} {best['iqm']['reward'][0]:.3g}{score}")
        trained = [r for r in rows if r["controller"] in agents]
        if trained:
            a = max(trained, key=lambda r: r["iqm"]["reward"][0])
            p = a["improvement"]["best_classical"]["p"][0]
            agent_parts.append(f"{task} {a['controller']} {a['iqm']['reward'][0]:.3g} (P(> best classical) {p:.2f})")
        b = next((r for r in rows if r["controller"] == BOUND), None)
        if b is not None:
            bound_p.append(b["improvement"]["best_classical"]["p"][0])
    text = "Best classical controller by IQM episode reward (normalised score 0 = PassThrough, 1 = the bound): "
    text += "; ".join(parts) + "."
    if agent_parts:
        text += " Best committed agent: " + "; ".join(agent_parts) + "."
    if bound_p:
        text += f" The bound's probability of improvement over the best classical row: {min(bound_p):.2f}" + (
            f"–{max(bound_p):.2f}." if max(bound_p) > min(bound_p) else "."
        )
    return text


def summary(results: list[dict[str, Any]]) -> list[str]:
    """The summary table (markdown lines): each controller's IQM episode reward per task (random
    episodes), without / with the compensator, the best of each task in bold (the README quotes it)."""
    tasks = list(dict.fromkeys(r["task"] for r in results))
    cell_names = {r["controller"] for r in results}
    cell = {(r["controller"], r["task"], r["compensator"]): r["iqm"]["reward"][0] for r in results}
    best = {t: max(v for (n, tt, _), v in cell.items() if tt == t and n != BOUND) for t in tasks}

    def fmt(name: str, task: str, comp: bool) -> str:
        v = cell.get((name, task, comp))
        if v is None:
            return "—"
        return f"**{v:.3g}**" if v == best[task] else f"{v:.3g}"

    lines = [
        "Interquartile mean (IQM) of the episode reward over each task's random episodes (higher is "
        "better), without / with the compensator; the best of each task in bold"
        + (f" (the {BOUND} row, the achievable reference, apart).\n" if BOUND in cell_names else ".\n"),
        "| controller | " + " | ".join(tasks) + " |",
        "|---|" + "---|" * len(tasks),
    ]
    for name in dict.fromkeys(r["controller"] for r in results):
        lines.append(f"| {name} | " + " | ".join(f"{fmt(name, t, False)} / {fmt(name, t, True)}" for t in tasks) + " |")
    return lines


def write(results: list[dict[str, Any]], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    if any("iqm" not in r for r in results):
        add_statistics(results, agent_names())
    plain = [{k: v for k, v in r.items() if not k.startswith("_")} for r in results]
    data = {"schema": SCHEMA, "version": SCHEMA_VERSION, "rows": plain}
    (out / "benchmark.json").write_text(json.dumps(data, indent=1) + "\n")
    with (out / "benchmark.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["controller", "task", "compensator", "scenarios"]
            + [f"{m}_{s}" for m in METRICS for s in ("mean", "std")]
            + ["reward_iqm", "reward_iqm_low", "reward_iqm_high", "score_iqm", "score_iqm_low", "score_iqm_high"]
        )
        for r in results:
            score_iqm = r["iqm"].get("score")
            w.writerow(
                [r["controller"], r["task"], r["compensator"], r["scenarios"]]
                + [f"{r[s][m]:.6g}" for m in METRICS for s in ("mean", "std")]
                + [f"{x:.6g}" for x in r["iqm"]["reward"]]
                + (["", "", ""] if score_iqm is None else [f"{x:.6g}" for x in score_iqm])
            )
    lines = [
        "# Benchmark\n",
        *summary(results),
        "\n**Headline.** " + headline(results, agent_names()),
        "\nPer task: the interquartile mean (IQM, the mean of the middle half) over the random episodes "
        f"with its {stats.LEVEL:.0%} bootstrap interval ({stats.REPS} replications), the probability of "
        "improvement P(> X) that a random episode of the row has a higher normalised score (the reward where "
        "the task has no bound) than one of X, with its "
        "interval (X: PassThrough without the compensator, and the best classical row by IQM reward), and "
        "the IQM of each metric; best per column in **bold**. The named cases follow, one column each "
        "(rliable's estimators: `driveline_agents.stats`).\n",
    ]
    if any(r["controller"] == BOUND for r in results):
        lines.append(
            f"{BOUND}: the achievable reference (`python -m driveline_agents.bound`, cached in bound.json), "
            "not a controller: it is left out of the bold. score: the normalised score of an episode, "
            "(r − P) / (B − P) with P and B PassThrough's (without the compensator) and the bound's reward "
            f"on the same episode (0 = PassThrough, 1 = the bound; B − P floored at {GAP_FLOOR:.0%} of the "
            "suite's median, for the calm episodes where the bound gains nothing).\n"
        )

    def ci(v: list[float], digits: str = ".3g") -> str:
        return f"{v[0]:{digits}} [{v[1]:{digits}}, {v[2]:{digits}}]"

    for task in dict.fromkeys(r["task"] for r in results):
        rows = [r for r in results if r["task"] == task]
        others = [r for r in rows if r["controller"] != BOUND]
        scored = any("score" in r["iqm"] for r in rows)
        best_classical = next(
            (v["row"] for r in rows for k, v in r["improvement"].items() if k == "best_classical"), ""
        )
        head = ["reward (IQM)", *(["score (IQM)"] if scored else []), "P(> PassThrough)"]
        head += [f"P(> {best_classical})" if best_classical else "P(> best classical)", *METRICS[1:]]
        lines += [f"\n## {task}\n", "| controller | compensator | " + " | ".join(head) + " |"]
        lines.append("|---|---|" + "---|" * len(head))
        best_reward = max(r["iqm"]["reward"][0] for r in others)
        best_score = max((r["iqm"]["score"][0] for r in others if "score" in r["iqm"]), default=None)
        best_metric = {
            m: min(v for r in others for v in [r["iqm_metrics"][m]] if np.isfinite(v))
            for m in METRICS[1:]
            if any(np.isfinite(r["iqm_metrics"][m]) for r in others)
        }

        def bold(r: dict[str, Any], txt: str, hit: bool) -> str:
            return f"**{txt}**" if hit and r["controller"] != BOUND else txt

        for r in rows:
            cells = [bold(r, ci(r["iqm"]["reward"]), r["iqm"]["reward"][0] == best_reward)]
            if scored:
                sc = r["iqm"].get("score")
                # + 0.0 after rounding: PassThrough's score is 0 up to rounding, shown without a sign.
                txt = "—" if sc is None else ci([round(x, 3) + 0.0 for x in sc], ".3f")
                cells.append(bold(r, txt, sc is not None and sc[0] == best_score))
            for k in ("PassThrough", "best_classical"):
                v = r["improvement"].get(k)
                cells.append("—" if v is None else ci(v["p"], ".2f"))
            for m in METRICS[1:]:
                v = r["iqm_metrics"][m]
                cells.append("—" if not np.isfinite(v) else bold(r, f"{v:.3g}", v == best_metric.get(m)))
            lines.append(f"| {r['controller']} | {'on' if r['compensator'] else 'off'} | " + " | ".join(cells) + " |")
        cases = list(rows[0]["named"])
        if cases:
            lines += [
                f"\n### {task}: named cases (episode reward)\n",
                "| controller | compensator | " + " | ".join(cases) + " |",
                "|---|---|" + "---|" * len(cases),
            ]
            best_case = {c: max(r["named"][c]["reward"] for r in others) for c in cases}
            for r in rows:
                cells = [
                    bold(r, f"{r['named'][c]['reward']:.4g}", r["named"][c]["reward"] == best_case[c]) for c in cases
                ]
                lines.append(
                    f"| {r['controller']} | {'on' if r['compensator'] else 'off'} | " + " | ".join(cells) + " |"
                )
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
    add_statistics(results, agent_names())
    write(results, a.out)
    pngs = plot(results, a.out)
    print(f"wrote {a.out}/benchmark.md, .csv, .json and {len(pngs)} PNGs")
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "python -m driveline_agents.benchmark"))
