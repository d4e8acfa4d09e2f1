"""``make train``: every committed agent, reproduced. Each run of ``RUNS`` trains its seeds with
its algorithm's entry in ``agents/hyperparams`` (``python -m driveline_agents.train``'s code, with
learning curves), keeps every seed's model in ``results/training/NAME/sS``, and commits the
median seed by held-out evaluation reward (never the best) into ``agents/models/NAME`` with a
card that lists every seed's evaluation and learning curve; the other seeds' models go to
``agents/models/NAME/seeds/sS`` so that the benchmark scores every seed.

``python -m driveline_agents.campaign [--only NAME ...] [--scale S] [--jobs 2]`` (``--scale`` or
``$TRAIN_SCALE``: the fraction of each entry's ``n_timesteps``, for a smoke run) also writes
``results/training.md``, ``results/training.json`` and ``results/learning_curves.png`` (per
task, the held-out reward against env steps and against wall time, mean over seeds with the
seeds' range).
"""

from __future__ import annotations

import argparse
import json
import shutil
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from driveline_agents import cli


@dataclass(frozen=True)
class Run:
    """One committed agent: ``algo`` on ``task`` (with the compensator in the loop if
    ``compensator``), trained once per seed."""

    name: str
    task: str
    algo: str
    seeds: tuple[int, ...] = (0, 1, 2)
    compensator: bool = False


#: The committed agents.
RUNS: tuple[Run, ...] = (
    Run("ppo_tipin", "TipIn-v0", "ppo"),
    Run("ppo_tipin_comp", "TipIn-v0", "ppo", seeds=(0,), compensator=True),
    Run("sac_tipin", "TipIn-v0", "sac", seeds=(0,)),
    Run("td3_tipin", "TipIn-v0", "td3", seeds=(0,)),
    Run("tqc_tipin", "TipIn-v0", "tqc", seeds=(0,)),
    Run("ppo_tipinrobust", "TipInRobust-v0", "ppo"),
    Run("ppo_tipinrobust_comp", "TipInRobust-v0", "ppo", seeds=(0,), compensator=True),
    Run("recurrentppo_tipinrobust", "TipInRobust-v0", "recurrentppo", seeds=(0,)),
    Run("ppo_speedtracking", "SpeedTracking-v1", "ppo"),
    Run("ppo_speedtracking_comp", "SpeedTracking-v1", "ppo", seeds=(0,), compensator=True),
    Run("ppo_speedtrackingrobust", "SpeedTrackingRobust-v1", "ppo"),
    Run("ppo_speedtrackingrobust_comp", "SpeedTrackingRobust-v1", "ppo", seeds=(0,), compensator=True),
)
#: The classical row a learning curve is read against (the time to beat it).
REFERENCE = "PID"


def _train_one(run: Run, seed: int, work: str, scale: float, torch_threads: int, kw: dict[str, Any]) -> dict[str, Any]:
    from driveline_agents.train import train

    return train(
        run.task, run.algo, seed=seed, compensator=run.compensator, out=Path(work) / run.name, name=f"s{seed}",
        scale=scale, torch_threads=torch_threads, threads=1, **kw,
    )  # fmt: skip


def median_seed(cards: list[dict[str, Any]]) -> dict[str, Any]:
    """The card of the median seed by held-out evaluation reward (the lower middle of an even
    count: never the best of two)."""
    ranked = sorted(cards, key=lambda c: c["evaluation"]["reward"])
    return ranked[(len(ranked) - 1) // 2]


#: What the committed card keeps of each seed's.
_SEED_KEYS = ("seed", "evaluation", "timesteps", "wall_seconds", "plateau", "learning_curve")


def commit(run: Run, cards: list[dict[str, Any]], work: Path, models: Path) -> dict[str, Any]:
    """Copies the median seed into ``models/NAME`` and the others into ``models/NAME/seeds``;
    returns the committed card (the median's, renamed, with every seed's record)."""
    chosen = median_seed(cards)
    target = models / run.name
    if target.exists():
        shutil.rmtree(target)
    (target / "seeds").mkdir(parents=True)
    for c in cards:
        src = work / run.name / f"s{c['seed']}"
        dst = target if c is chosen else target / "seeds" / f"s{c['seed']}"
        dst.mkdir(parents=True, exist_ok=True)
        for f in ("model.zip", "vecnormalize.pkl"):
            shutil.copy2(src / f, dst / f)
    if len(cards) == 1:
        (target / "seeds").rmdir()
    card = {
        **chosen,
        "name": run.name,
        "selection": "median training seed by held-out evaluation reward",
        "seeds": [{k: c[k] for k in _SEED_KEYS if k in c} for c in sorted(cards, key=lambda c: c["seed"])],
    }
    card.pop("learning_curve", None)
    (target / "card.json").write_text(json.dumps(card, indent=2) + "\n")
    return card


def reference_rewards(tasks: list[str]) -> dict[str, float]:
    """``REFERENCE``'s mean reward on the learning curves' held-out episodes, per task."""
    from driveline_agents.controllers import CONTROLLERS
    from driveline_agents.evaluate import evaluate
    from driveline_agents.train import CURVE_EPISODES, CURVE_SEED

    make = CONTROLLERS[REFERENCE].for_env
    return {t: evaluate(make, t, CURVE_EPISODES, seed=CURVE_SEED).reward for t in tasks}


def time_to_beat(card: dict[str, Any], reference: float) -> dict[str, float] | None:
    """The first learning-curve point of the median seed whose reward beats ``reference``:
    its env steps and training wall time (None if none does)."""
    curve = next(s for s in card["seeds"] if s["seed"] == card["seed"]).get("learning_curve")
    if not curve:
        return None
    for n, w, r in zip(curve["timesteps"], curve["wall_seconds"], curve["reward"], strict=True):
        if r > reference:
            return {"timesteps": n, "wall_seconds": w}
    return None


def summary(cards: list[dict[str, Any]], reference: dict[str, float]) -> dict[str, Any]:
    rows = []
    for c in cards:
        rows.append(
            {
                "name": c["name"],
                "task": c["task"],
                "algo": c["algo"],
                "compensator": bool(c["options"].get("compensator")),
                "action": c["action"],
                "committed_seed": c["seed"],
                "seeds": {s["seed"]: s["evaluation"]["reward"] for s in c["seeds"]},
                "plateau": {s["seed"]: s.get("plateau", {}).get("plateau") for s in c["seeds"]},
                "improvement_last_20pct": {
                    s["seed"]: s.get("plateau", {}).get("improvement_last_20pct") for s in c["seeds"]
                },
                "timesteps": c["timesteps"],
                "wall_seconds": [s["wall_seconds"] for s in c["seeds"]],
                "time_to_beat_reference": time_to_beat(c, reference[c["task"]]),
            }
        )
    return {"reference": REFERENCE, "reference_reward": reference, "agents": rows}


def markdown(data: dict[str, Any]) -> str:
    lines = [
        "# Training\n",
        "Every committed agent (`make train`): its seeds' held-out evaluation reward (32 episodes from seed "
        "1 000 000; the committed seed, the median, in bold), whether each seed's learning curve reached its "
        "plateau (the mean held-out reward over the last 20 % of steps improves by less than 2 % on the mean over "
        "the 20 % before), the "
        f"training wall time per seed, and the env steps and wall time at which the committed seed's curve first "
        f"beat {data['reference']} on the curve's held-out episodes.\n",
        f"| agent | task | algo | compensator | action | seeds' reward | plateau (gain in the last 20 %) | "
        f"steps | wall [s] per seed | beats {data['reference']} at |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in data["agents"]:
        seeds = ", ".join(
            f"**{v:.3g}**" if int(k) == r["committed_seed"] else f"{v:.3g}" for k, v in r["seeds"].items()
        )
        plat = ", ".join(
            f"{'yes' if r['plateau'][k] else 'no'} ({100 * (g or 0):+.1f} %)"
            for k, g in r["improvement_last_20pct"].items()
        )
        beat = r["time_to_beat_reference"]
        when = "never" if beat is None else f"{beat['timesteps']:,} steps, {beat['wall_seconds']:.0f} s"
        wall = ", ".join(f"{w:.0f}" for w in r["wall_seconds"])
        lines.append(
            f"| {r['name']} | {r['task']} | {r['algo']} | {'on' if r['compensator'] else 'off'} | {r['action']} | "
            f"{seeds} | {plat} | {r['timesteps']:,} | {wall} | {when} |"
        )
    ref = ", ".join(f"{t} {v:.3g}" for t, v in data["reference_reward"].items())
    lines.append(f"\n{data['reference']} on the curves' held-out episodes: {ref}.")
    return "\n".join(lines) + "\n"


def plot(cards: list[dict[str, Any]], reference: dict[str, float], out: Path) -> Path:
    """Per task: each agent's held-out reward against env steps and against training wall time,
    the mean over its seeds with the seeds' range shaded, and the reference row's level."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(dict.fromkeys(c["task"] for c in cards))
    fig, axes = plt.subplots(len(tasks), 2, figsize=(11, 3.2 * len(tasks)), dpi=100, squeeze=False)
    for row, task in zip(axes, tasks, strict=True):
        for c in (c for c in cards if c["task"] == task):
            curves = [s["learning_curve"] for s in c["seeds"] if s.get("learning_curve")]
            if not curves:
                continue
            n = min(len(k["reward"]) for k in curves)
            r = np.array([k["reward"][:n] for k in curves])
            for ax, key in zip(row, ("timesteps", "wall_seconds"), strict=True):
                x = np.mean([k[key][:n] for k in curves], axis=0)
                (line,) = ax.plot(x, r.mean(axis=0), lw=1.2, label=f"{c['name']} ({len(curves)} seeds)")
                ax.fill_between(x, r.min(axis=0), r.max(axis=0), color=line.get_color(), alpha=0.2)
        for ax, label in zip(row, ("env steps", "training wall time [s]"), strict=True):
            ax.axhline(reference[task], color="k", ls="--", lw=1, label=REFERENCE)
            ax.set_xlabel(label)
            ax.set_ylabel("held-out episode reward")
            ax.set_title(task)
            ax.grid(alpha=0.3)
            lo = min(reference[task], *(min(s["learning_curve"]["reward"]) for c in cards if c["task"] == task
                                        for s in c["seeds"] if s.get("learning_curve")))  # fmt: skip
            ax.set_ylim(max(lo, 4 * reference[task]), None)
        row[0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "learning_curves.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def write(cards: list[dict[str, Any]], results: Path) -> dict[str, Any]:
    results.mkdir(parents=True, exist_ok=True)
    ref = reference_rewards(list(dict.fromkeys(c["task"] for c in cards)))
    data = summary(cards, ref)
    (results / "training.json").write_text(json.dumps(data, indent=1) + "\n")
    (results / "training.md").write_text(markdown(data))
    plot(cards, ref, results)
    return data


def main(argv: list[str] | None = None) -> int:
    from driveline_agents.train import train_scale

    ap = argparse.ArgumentParser(prog="python -m driveline_agents.campaign", description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="+", default=None, metavar="NAME", help="these runs only")
    ap.add_argument("--scale", type=cli.finite(0.0), default=None, help="fraction of n_timesteps ($TRAIN_SCALE)")
    ap.add_argument("--jobs", type=cli.count(1), default=2, help="seeds trained at once (one torch thread each)")
    ap.add_argument("--models", type=Path, default=Path("agents/models"))
    ap.add_argument("--work", type=Path, default=Path("results/training"), help="every seed's model")
    ap.add_argument("--results", type=Path, default=Path("results"))
    ap.add_argument("--hyperparams", type=Path, default=None, metavar="DIR", help="default: agents/hyperparams")
    ap.add_argument("--curve-points", type=cli.count(1), default=20, help="learning-curve evaluations per seed")
    ap.add_argument("--curve-episodes", type=cli.count(1), default=None, help="held-out episodes per curve point")
    ap.add_argument("--report-only", action="store_true", help="train nothing: rewrite the report from the cards")
    a = ap.parse_args(argv)
    runs = list(RUNS)
    if a.only:
        unknown = sorted(set(a.only) - {r.name for r in runs})
        if unknown:
            raise SystemExit(f"unknown runs {unknown}; known: {', '.join(r.name for r in RUNS)}")
        runs = [r for r in runs if r.name in a.only]
    if a.report_only:
        runs = []
    scale = train_scale(a.scale)
    # The longest jobs first (recurrent, then more steps) so that the pool ends together.
    jobs = sorted(((r, s) for r in runs for s in r.seeds), key=lambda j: -_cost(j[0]))
    cards = []
    with ProcessPoolExecutor(max_workers=a.jobs) as pool:
        kw = {"hyperparams": a.hyperparams, "curve_points": a.curve_points}
        if a.curve_episodes is not None:
            kw["curve_episodes"] = a.curve_episodes
        futures = [pool.submit(_train_one, r, s, str(a.work), scale, 1, kw) for r, s in jobs]
        # Each run is committed as soon as its seeds are done: a cut-off campaign keeps them.
        pending = list(runs)
        while pending:
            for r in [
                r for r in pending if all(f.done() for (run, _), f in zip(jobs, futures, strict=True) if run is r)
            ]:
                pending.remove(r)
                mine = [f.result() for (run, _), f in zip(jobs, futures, strict=True) if run is r]
                cards.append(commit(r, mine, a.work, a.models))
                rewards = [round(c["evaluation"]["reward"], 3) for c in mine]
                print(f"{r.name}: seeds' rewards {rewards}, committed seed {cards[-1]['seed']}", flush=True)
            left = [f for f in futures if not f.done()]
            if left and pending:
                wait(left, return_when=FIRST_COMPLETED)
    # The table covers every committed run (those trained now and the others' cards).
    trained = {c["name"] for c in cards}
    for r in RUNS:
        path = a.models / r.name / "card.json"
        if r.name not in trained and path.exists():
            cards.append(json.loads(path.read_text()))
    order = {r.name: i for i, r in enumerate(RUNS)}
    cards.sort(key=lambda c: order.get(c["name"], len(order)))
    if not cards:
        raise SystemExit(f"no committed agents under {a.models} to report")
    print(markdown(write(cards, a.results)))
    return 0


def _cost(run: Run) -> float:
    """A rough relative cost of one seed of ``run`` (for the pool's order)."""
    from driveline_agents import zoo

    entry = zoo.entry(run.algo, run.task)
    return (
        float(entry.n_timesteps)
        * (4.0 if run.algo in ("recurrentppo",) else 1.0)
        * (20.0 if run.algo not in ("ppo", "recurrentppo") else 1.0)
    )


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "python -m driveline_agents.campaign"))
