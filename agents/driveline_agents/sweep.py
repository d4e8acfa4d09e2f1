"""Training sweeps: the grid algorithm × compensator × hyper-parameters × seed of ``train``, serially
in this process or (``ray_address``) as Ray Tune trials (extra ``[ray]``), each trial one CPU.

``python -m driveline_agents.train --algo ppo sac --seed 0 1 2 --compensator both
--grid learning_rate=3e-4,1e-3 --timesteps 100000 [--ray [ADDRESS]] [--out results/sweep]``
trains every grid point, saves each agent under ``OUT/NAME/`` like ``train`` does, and writes
``OUT/sweep.md`` and ``OUT/sweep.json`` (each trial's configuration and held-out evaluation, best
first). Every trial is seeded and the engine's results do not depend on its thread count, so a
Ray run's evaluations equal the serial run's (Tune's own records go to ``OUT/tune/``). A Tune
trial reports ``reward_per_step`` every ``report_freq`` env steps, which Tune's schedulers (ASHA,
PBT) can act on; the final report holds the evaluation.
"""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path
from typing import Any

from driveline_agents.train import ALGOS, accepted_hp


def trial_name(task: str, algo: str, compensator: bool, seed: int, hp: dict[str, Any]) -> str:
    """``ppo_tipin_comp_lr=0.001_s0``: the algorithm, task family, compensator, the swept values and
    the seed (filesystem-safe)."""
    parts = [algo, task.split("-")[0].lower()] + (["comp"] if compensator else [])
    parts += [f"{k}={v}" for k, v in hp.items()] + [f"s{seed}"]
    return re.sub(r"[^A-Za-z0-9_.=+-]", "-", "_".join(parts))


def grid(
    task: str,
    algos: list[str],
    seeds: list[int],
    compensators: list[bool],
    hp_grid: dict[str, list[Any]] | None = None,
    hp: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """The trials, in a fixed order (algorithm, compensator, hyper-parameter point, seed): each
    ``{"name", "algo", "compensator", "seed", "hp"}``, ``hp`` the fixed overrides with one point
    of ``hp_grid``. Unknown algorithms, hyper-parameters an algorithm does not take and empty or
    repeated axes are refused here, before anything trains."""
    hp_grid, hp = dict(hp_grid or {}), dict(hp or {})
    axes = {"--algo": algos, "--seed": seeds, "--compensator": compensators, **hp_grid}
    for axis, values in axes.items():
        if not values:
            raise ValueError(f"{axis}: no values to sweep")
        if len({json.dumps(v) for v in values}) != len(values):
            raise ValueError(f"{axis}: repeated values {values}")
    bad = [a for a in algos if a not in ALGOS]
    if bad:
        raise ValueError(f"unknown algorithms {bad}; known: {', '.join(ALGOS)}")
    for a in algos:
        unknown = sorted((set(hp_grid) | set(hp)) - accepted_hp(a))
        if unknown:
            raise ValueError(f"{a} takes no hyper-parameters {unknown}")
    keys = list(hp_grid)
    trials = []
    for algo, comp, point in itertools.product(algos, compensators, itertools.product(*hp_grid.values())):
        swept = dict(zip(keys, point, strict=True))
        for seed in seeds:
            trials.append(
                {
                    "name": trial_name(task, algo, comp, seed, swept),
                    "algo": algo,
                    "compensator": comp,
                    "seed": seed,
                    "hp": {**hp, **swept},
                    "swept": swept,
                }
            )
    return trials


def run_trial(trial: dict[str, Any], fixed: dict[str, Any], report: Any = None) -> dict[str, Any]:
    """Trains one trial (``fixed``: the task, timesteps and the rest of ``train``'s arguments);
    returns its card."""
    from driveline_agents.train import train

    return train(
        fixed["task"],
        trial["algo"],
        fixed["timesteps"],
        seed=trial["seed"],
        n_envs=fixed["n_envs"],
        compensator=trial["compensator"],
        backend=fixed["backend"],
        out=Path(fixed["out"]),
        name=trial["name"],
        hp=trial["hp"],
        eval_episodes=fixed["eval_episodes"],
        options=fixed["options"],
        residual=fixed["residual"],
        threads=fixed["threads"],
        report=report,
        report_freq=fixed["report_freq"] if report is not None else 0,
    )


def _tune_trainable(config: dict[str, Any]) -> None:
    """A Ray Tune function trainable: one trial, progress and final evaluation through tune.report."""
    from ray import tune

    card = run_trial(config["trial"], config["fixed"], report=tune.report)
    tune.report(_metrics(card))


def _trial_label(trial: Any) -> str:
    return trial.config["trial"]["name"]


def _metrics(card: dict[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in card["evaluation"].items() if isinstance(v, (int, float))}


def fixed_args(
    task: str,
    timesteps: int | None,
    out: Path,
    n_envs: int | None = None,
    backend: str | None = None,
    eval_episodes: int = 32,
    options: dict[str, Any] | None = None,
    residual: float | None = None,
    report_freq: int = 10_000,
) -> dict[str, Any]:
    """What every trial of a sweep shares (``run_trial``'s second argument)."""
    return {
        "task": task,
        "timesteps": timesteps,
        "n_envs": n_envs,
        "backend": backend,
        "out": str(Path(out).resolve()),
        "eval_episodes": eval_episodes,
        "options": dict(options or {}),
        "residual": residual,
        # One engine thread per trial: a trial holds one CPU.
        "threads": 1,
        "report_freq": report_freq,
    }


def sweep(
    task: str,
    trials: list[dict[str, Any]],
    timesteps: int | None,
    out: Path,
    *,
    ray_address: str | None = None,
    ray_workers: int | None = None,
    progress: bool = True,
    **shared: Any,
) -> list[dict[str, Any]]:
    """Trains every trial and returns their cards in ``trials``' order; writes ``sweep.md`` and
    ``sweep.json`` into ``out``. Serially unless ``ray_address`` (``"local"``: a Ray cluster of
    ``ray_workers`` CPUs started on this machine for the sweep). ``shared``: the rest of
    ``fixed_args``' keywords (``n_envs``, ``backend``, ``eval_episodes``, ``options``,
    ``residual``, ``report_freq``)."""
    out = Path(out).resolve()
    fixed = fixed_args(task, timesteps, out, **shared)
    if ray_address is None:
        from tqdm import tqdm

        cards = [run_trial(t, fixed) for t in tqdm(trials, desc="sweep", disable=not progress)]
    else:
        cards = _tune(trials, fixed, out, ray_address, ray_workers, progress)
    write(trials, cards, out)
    return cards


def _tune(
    trials: list[dict[str, Any]],
    fixed: dict[str, Any],
    out: Path,
    address: str,
    workers: int | None,
    progress: bool,
) -> list[dict[str, Any]]:
    from ray import tune

    from driveline_agents.ray_utils import cluster, importable

    with cluster(address, workers):
        tuner = tune.Tuner(
            tune.with_resources(importable(_tune_trainable), {"cpu": 1}),
            param_space={"trial": tune.grid_search(trials), "fixed": fixed},
            # No metric here: progress reports carry reward_per_step, only the last the evaluation.
            tune_config=tune.TuneConfig(
                trial_name_creator=_trial_label, trial_dirname_creator=_trial_label, reuse_actors=True
            ),
            run_config=tune.RunConfig(name="sweep", storage_path=str(out / "tune"), verbose=1 if progress else 0),
        )
        grid_result = tuner.fit()
        failed = [(r.config["trial"]["name"], r.error) for r in grid_result if r.error is not None]
    if failed:
        why = "; ".join(f"{n}: {e}" for n, e in failed)
        raise RuntimeError(f"{len(failed)} of {len(trials)} trials failed: {why}")
    # The cards the trials saved, in the sweep's order (Tune finishes trials in any order).
    return [json.loads((out / t["name"] / "card.json").read_text()) for t in trials]


def write(trials: list[dict[str, Any]], cards: list[dict[str, Any]], out: Path) -> None:
    """``sweep.json`` (trial → configuration, evaluation) and ``sweep.md`` (best evaluation reward first)."""
    out.mkdir(parents=True, exist_ok=True)
    rows = [
        {"name": t["name"], "algo": t["algo"], "compensator": t["compensator"], "seed": t["seed"], "hp": t["hp"],
         "timesteps": c["timesteps"], "wall_seconds": c["wall_seconds"], "evaluation": c["evaluation"]}
        for t, c in zip(trials, cards, strict=True)
    ]  # fmt: skip
    (out / "sweep.json").write_text(json.dumps(rows, indent=1) + "\n")
    swept = sorted({k for t in trials for k in t["swept"]})
    cols = ["reward", "rms_jerk", "tracking_rmse"]
    lines = [
        "# Training sweep\n",
        f"Held-out evaluation ({cards[0]['evaluation']['episodes']} episodes from seed "
        f"{cards[0]['evaluation']['seed']}) of every trial, best reward first.\n",
        "| trial | algo | compensator | " + "".join(f"{k} | " for k in swept) + "seed | " + " | ".join(cols) + " |",
        "|---|---|---|" + "---|" * len(swept) + "---|" + "---|" * len(cols),
    ]
    for r, t in sorted(zip(rows, trials, strict=True), key=lambda x: -x[0]["evaluation"]["reward"]):
        vals = [f"{r['evaluation'][c]:.4g}" if c in r["evaluation"] else "—" for c in cols]
        lines.append(
            f"| {r['name']} | {r['algo']} | {'on' if r['compensator'] else 'off'} | "
            + "".join(f"{t['swept'][k]} | " for k in swept)
            + f"{r['seed']} | "
            + " | ".join(vals)
            + " |"
        )
    (out / "sweep.md").write_text("\n".join(lines) + "\n")


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """``["learning_rate=3e-4,1e-3", "n_steps=128,256"]`` → ``{"learning_rate": [0.0003, 0.001], ...}``
    (values read as JSON, else kept as strings)."""
    out: dict[str, list[Any]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        if not sep or not key or not values:
            raise SystemExit(f"--grid expects KEY=V1,V2,..., got {item!r}")
        parsed = []
        for v in values.split(","):
            try:
                parsed.append(json.loads(v))
            except json.JSONDecodeError:
                parsed.append(v)
        out[key] = parsed
    return out
