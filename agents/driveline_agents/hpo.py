"""Hyper-parameter search with Optuna: ``python -m driveline_agents.hpo --algo ppo --task TipIn-v0
--trials 16 --timesteps 300000`` trains each trial on top of the algorithm's entry in
``agents/hyperparams`` (TPE sampler, seeded; median pruner on the training reward), scores it by
the mean reward on the learning curve's held-out episodes (seeds from ``train.CURVE_SEED``: apart
from the final evaluation's and the benchmark's), and writes ``results/hpo/{algo}_{task}.json``
(every trial) and ``.yml`` (the best trial as an entry in the RL Zoo's format, to copy into
``agents/hyperparams/{algo}.yml``). The budget of a search is its ``trials × timesteps``; the
closing line states it.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from driveline_agents import cli, zoo

#: The searched values per algorithm family (on-policy, off-policy); ``residual`` is the agent's
#: action scale [N·m] (``env_wrapper``), ``log_std_init`` and ``net`` go into ``policy_kwargs``.
SPACES: dict[str, dict[str, tuple[str, Any]]] = {
    "on": {
        "learning_rate": ("log", (3e-5, 1e-3)),
        "n_steps": ("cat", (64, 128, 256)),
        "batch_size": ("cat", (128, 256, 512, 1024)),
        "gamma": ("cat", (0.98, 0.99, 0.995)),
        "gae_lambda": ("cat", (0.9, 0.95, 0.98)),
        "n_epochs": ("cat", (5, 10, 20)),
        "clip_range": ("cat", (0.1, 0.2, 0.3)),
        "log_std_init": ("float", (-3.0, 0.0)),
        "residual": ("cat", (50.0, 100.0, 200.0, 400.0)),
    },
    "off": {
        "learning_rate": ("log", (1e-4, 3e-3)),
        "batch_size": ("cat", (128, 256, 512)),
        "gamma": ("cat", (0.98, 0.99, 0.995)),
        "gradient_steps": ("cat", (1, 2, 4, 8)),
        "net": ("cat", (64, 128, 256)),
        "residual": ("cat", (50.0, 100.0, 200.0, 400.0)),
    },
}


def suggest(trial: Any, algo: str, base: dict[str, Any] | None = None) -> tuple[dict[str, Any], float]:
    """A trial's hyper-parameters (over the entry's; ``base``: the entry's ``policy_kwargs``,
    which the trial's update rather than replace) and residual scale."""
    from driveline_agents.train import OFF_POLICY

    space = SPACES["off" if algo in OFF_POLICY else "on"]
    v: dict[str, Any] = {}
    for name, (kind, arg) in space.items():
        if kind == "log":
            v[name] = trial.suggest_float(name, *arg, log=True)
        elif kind == "float":
            v[name] = trial.suggest_float(name, *arg)
        else:
            v[name] = trial.suggest_categorical(name, list(arg))
    residual = float(v.pop("residual"))
    kwargs: dict[str, Any] = {}
    if "log_std_init" in v:
        kwargs["log_std_init"] = v.pop("log_std_init")
    if "net" in v:
        kwargs["net_arch"] = [v.pop("net")] * 2
    if kwargs:
        v["policy_kwargs"] = {**(base or {}), **kwargs}
    return v, residual


def entry_yaml(algo: str, task: str, hp: dict[str, Any], residual: float, timesteps: int) -> str:
    """The best trial as an RL Zoo entry (the base entry's keys with the trial's values)."""
    import yaml

    base = zoo.entry(algo, task).raw
    out = {**base, **{k: v for k, v in hp.items() if k != "policy_kwargs"}}
    if "policy_kwargs" in hp:
        out["policy_kwargs"] = "dict(" + ", ".join(f"{k}={v!r}" for k, v in hp["policy_kwargs"].items()) + ")"
    out["env_wrapper"] = [{zoo.RESIDUAL: {"scale": residual}}]
    out["n_timesteps"] = float(max(timesteps, int(float(base.get("n_timesteps", timesteps)))))
    return yaml.safe_dump({zoo.env_id(task): out}, sort_keys=False)


def search(
    algo: str, task: str, trials: int, timesteps: int, seed: int = 0, out: Path = Path("results/hpo")
) -> dict[str, Any]:
    import optuna

    from driveline_agents.train import CURVE_EPISODES, CURVE_SEED, train

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        direction="maximize",
        sampler=optuna.samplers.TPESampler(seed=seed, n_startup_trials=max(2, trials // 3)),
        pruner=optuna.pruners.MedianPruner(n_startup_trials=3, n_warmup_steps=timesteps // 3),
    )
    start = time.time()
    base = zoo.entry(algo, task).hp.get("policy_kwargs", {})

    def objective(trial: Any) -> float:
        hp, residual = suggest(trial, algo, base)

        def report(m: dict[str, float]) -> None:
            trial.report(m["reward_per_step"], int(m["timesteps"]))
            if trial.should_prune():
                raise optuna.TrialPruned()

        card = train(
            task, algo, timesteps, seed=seed, hp=hp, residual=residual, threads=1, eval_episodes=CURVE_EPISODES,
            report=report, report_freq=max(1, timesteps // 10), curve_points=1,
        )  # fmt: skip
        trial.set_user_attr("wall_seconds", card["wall_seconds"])
        return float(card["learning_curve"]["reward"][-1])

    study.optimize(objective, n_trials=trials, catch=(ValueError,))
    best = study.best_trial
    hp, residual = suggest(optuna.trial.FixedTrial(best.params), algo, base)
    result = {
        "algo": algo,
        "task": task,
        "budget": {"trials": trials, "timesteps_per_trial": timesteps, "wall_seconds": round(time.time() - start, 1)},
        "objective": f"mean reward of {CURVE_EPISODES} held-out episodes from seed {CURVE_SEED} after training",
        "best": {"value": best.value, "params": best.params, "trial": best.number},
        "trials": [
            {"number": t.number, "state": t.state.name, "value": t.value, "params": t.params} for t in study.trials
        ],
    }
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{algo}_{task.split('/')[-1]}"
    (out / f"{stem}.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / f"{stem}.yml").write_text(entry_yaml(algo, task, hp, residual, timesteps))
    return result


def main(argv: list[str] | None = None) -> int:
    from driveline_agents.train import ALGOS

    ap = argparse.ArgumentParser(prog="python -m driveline_agents.hpo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--algo", default="ppo", choices=ALGOS)
    ap.add_argument("--task", default="TipIn-v0")
    ap.add_argument("--trials", type=cli.count(1), default=16)
    ap.add_argument("--timesteps", type=cli.count(1), default=300_000)
    ap.add_argument("--seed", type=cli.count(0), default=0)
    ap.add_argument("--out", type=Path, default=Path("results/hpo"))
    a = ap.parse_args(argv)
    try:
        r = search(a.algo, a.task, a.trials, a.timesteps, a.seed, a.out)
    except (KeyError, FileNotFoundError) as e:  # no entry for the task, no file: say which
        raise SystemExit(str(e).strip("'\"")) from None
    done = sum(t["state"] == "COMPLETE" for t in r["trials"])
    print(
        f"{a.algo} on {a.task}: best {r['best']['value']:.4g} (trial {r['best']['trial']}) {r['best']['params']}\n"
        f"budget: {a.trials} trials × {a.timesteps} steps ({done} completed, the rest pruned or failed), "
        f"{r['budget']['wall_seconds']:.0f} s; entry in {a.out}/{a.algo}_{a.task}.yml"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "python -m driveline_agents.hpo"))
