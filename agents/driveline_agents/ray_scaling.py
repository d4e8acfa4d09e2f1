"""Scaling on Ray, written to ``results/ray_scaling.md``:

- the benchmark: the same reduced suite serially in-process, then as Ray tasks on a local cluster
  of 1 and of 2 workers; cells per second, the speed-up over the serial run and the efficiency
  (speed-up / workers), and whether the tables are equal;
- a training sweep (PPO × 2 seeds × ± compensator) serially, on a plain pool of 2 processes and
  as Ray Tune trials on 2 workers: the wall time, speed-up, each trial's training time, and
  whether every trial's evaluation is equal;
- RLlib PPO: env steps per second sampled by 0 (the driver's own runner, in-process), 1 and 2
  EnvRunners of one Rust batch each, sampling alone and whole training iterations, against the
  batch stepped with random actions and no policy in this process.

``python -m driveline_agents.ray_scaling [--episodes 32] [--sweep-timesteps 200000]
[--envs-per-runner 64] [--no-sweep] [--no-rllib] [--out results]`` (``make bench-ray``).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

from driveline_agents import benchmark, cli, ray_utils

TASKS = ["TipIn-v0", "TipInRobust-v0", "SpeedTracking-v0"]
CONTROLLERS = ["PassThrough", "PID", "LQG", "QFT"]


def _key(results: list[dict]) -> str:
    return json.dumps([{k: r[k] for k in ("controller", "task", "compensator", "mean", "std")} for r in results])


def _steps(runner: Any, n: int) -> int:
    return sum(len(e) for e in runner.sample(num_timesteps=n))


def _pool_sweep(trials: list[dict[str, Any]], timesteps: int, out: Path) -> list[dict[str, Any]]:
    """The sweep on a plain pool of 2 processes (no Ray): what the machine's second core gives."""
    import multiprocessing

    from driveline_agents import sweep

    fixed = sweep.fixed_args("TipIn-v0", timesteps, out)
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        return pool.starmap(sweep.run_trial, [(t, fixed) for t in trials])


def sweep_scaling(timesteps: int) -> list[tuple[str, float, bool, list[float]]]:
    """(run, wall seconds, evaluations equal to the serial run's, each trial's training seconds) of
    a 4-trial PPO sweep: serially, on a plain pool of 2 processes, and as Ray Tune trials on 2
    workers."""
    import tempfile

    from driveline_agents import sweep

    trials = sweep.grid("TipIn-v0", ["ppo"], [0, 1], [False, True])
    rows, reference = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for label in ("serial, in-process", "2 plain processes (multiprocessing, no Ray)", "Ray Tune, 2 workers"):
            out = Path(tmp) / label[:3]
            t = time.perf_counter()
            if label.startswith("2 plain"):
                cards = _pool_sweep(trials, timesteps, out)
            else:
                address = "local" if label.startswith("Ray") else None
                cards = sweep.sweep(
                    "TipIn-v0", trials, timesteps, out, ray_address=address, ray_workers=2, progress=False
                )
            wall = time.perf_counter() - t
            evals = json.dumps([c["evaluation"] for c in cards])
            reference = reference or evals
            each = [c["wall_seconds"] for c in cards]
            rows.append((label, wall, evals == reference, each))
            print(f"sweep {label}: {len(trials)} trials in {wall:.1f} s (training of each: {each} s)")
    return rows


def _sweep_lines(rows: list[tuple[str, float, bool, list[float]]], timesteps: int) -> list[str]:
    out = [
        "",
        "## Training sweep through Ray Tune",
        "",
        f"`train --algo ppo --seed 0 1 --compensator both --timesteps {timesteps}` (4 trials, 16 envs each): "
        "serially, on a plain pool of 2 processes, and with `--ray` (a local cluster of 2 CPUs, one trial per "
        "CPU). Wall: the whole sweep, process and cluster start and every trial's evaluation included.",
        "",
        "| run | wall [s] | speed-up | efficiency | training of each trial [s] | evaluations equal to serial |",
        "|---|---|---|---|---|---|",
    ]
    base = rows[0][1]
    for k, (label, wall, same, each) in enumerate(rows):
        eff = f"{base / wall / 2:.0%}" if k else "—"
        times = ", ".join(f"{w:.1f}" for w in each)
        out.append(f"| {label} | {wall:.1f} | {base / wall:.2f}× | {eff} | {times} | {same} |")
    return out


def rllib_scaling(envs_per_runner: int, fragment: int = 64, rounds: int = 4) -> list[dict[str, Any]]:
    """Per setting (0, 1, 2 EnvRunners): env steps/s sampled (``rounds`` rounds of ``fragment``
    steps per env, all runners at once, after one warm-up round) and of whole PPO iterations."""
    import numpy as np

    from driveline_agents import rllib
    from driveline_agents.ray_utils import cluster
    from driveline_env import DrivelineVectorEnv

    # The batch alone: random actions, no policy, no Ray.
    venv = DrivelineVectorEnv("TipIn-v0", envs_per_runner, threads=1)
    venv.reset(seed=0)
    acts = np.random.default_rng(0).uniform(-1, 1, (rounds * fragment, envs_per_runner, 1)).astype(np.float32)
    t = time.perf_counter()
    for a in acts:
        venv.step(a)
    plain = rounds * fragment * envs_per_runner / (time.perf_counter() - t)
    venv.close()
    rows = [{"setting": "batch alone, random actions (no RLlib)", "runners": None, "sample": plain, "train": None}]
    for runners in (0, 1, 2):
        with cluster("local", 2):
            cfg = rllib.ppo_config(
                "TipIn-v0", env_runners=runners, envs_per_runner=envs_per_runner, rollout_fragment_length=fragment
            )
            algo = cfg.build_algo()
            try:
                group = algo.env_runner_group
                one_round = functools.partial(_steps, n=fragment * envs_per_runner)
                sample = functools.partial(group.foreach_env_runner, one_round, local_env_runner=runners == 0)
                sample()
                t = time.perf_counter()
                steps = sum(sum(sample()) for _ in range(rounds))
                sampled = steps / (time.perf_counter() - t)
                algo.train()
                t, steps = time.perf_counter(), 0.0
                for _ in range(2):
                    steps += float(algo.train()["env_runners"]["num_env_steps_sampled"])
                trained = steps / (time.perf_counter() - t)
            finally:
                algo.stop()
        label = "local runner (in the driver)" if runners == 0 else f"{runners} EnvRunner{'s' if runners > 1 else ''}"
        rows.append({"setting": label, "runners": runners, "sample": sampled, "train": trained})
        print(f"RLlib {label}: sampling {sampled:,.0f} env steps/s, training {trained:,.0f} env steps/s")
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m driveline_agents.ray_scaling", description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=cli.count(1), default=32)
    ap.add_argument("--envs-per-runner", type=cli.count(1), default=64)
    ap.add_argument("--sweep-timesteps", type=cli.count(1), default=200_000)
    ap.add_argument("--no-sweep", action="store_true", help="leave out the training sweep")
    ap.add_argument("--no-rllib", action="store_true", help="leave out RLlib")
    ap.add_argument("--out", type=Path, default=Path("results"))
    a = ap.parse_args(argv)
    runs = []
    reference = None
    for label, workers in [("in-process, serial", None), ("Ray, 1 worker", 1), ("Ray, 2 workers", 2)]:
        start = 0.0
        if workers is not None:
            import ray

            t = time.perf_counter()
            ray_utils.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, configure_logging=False)
            start = time.perf_counter() - t
        t = time.perf_counter()
        res = benchmark.run(
            TASKS, CONTROLLERS, a.episodes, None, progress=False, ray_address=None if workers is None else "local"
        )
        wall = time.perf_counter() - t
        if workers is not None:
            ray.shutdown()
        reference = reference or _key(res)
        runs.append((label, workers, len(res), wall, start, _key(res) == reference))
        print(f"{label}: {len(res)} cells in {wall:.1f} s (+ {start:.1f} s cluster start)")
    base = runs[0][3]
    lines = [
        "# Scaling on Ray",
        "",
        "## Benchmark cells as Ray tasks",
        "",
        f"`python -m driveline_agents.ray_scaling --episodes {a.episodes}` on {platform.machine()}, "
        f"{os.cpu_count()} cores: tasks {', '.join(TASKS)}; controllers {', '.join(CONTROLLERS)}; "
        "± compensator. Wall: from submitting the first cell to the last result (workers start and "
        "load the controllers inside it); the local cluster's start is apart.",
        "",
        "| run | cells | cluster start [s] | wall [s] | cells/s | speed-up | efficiency | table equal to serial |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, workers, cells, wall, start, same in runs:
        speed = base / wall
        eff = f"{speed / workers:.0%}" if workers else "—"
        st = f"{start:.1f}" if workers else "—"
        lines.append(f"| {label} | {cells} | {st} | {wall:.1f} | {cells / wall:.2f} | {speed:.2f}× | {eff} | {same} |")
    same = all(r[5] for r in runs)
    if not a.no_sweep:
        rows = sweep_scaling(a.sweep_timesteps)
        lines += _sweep_lines(rows, a.sweep_timesteps)
        same = same and all(r[2] for r in rows)
    if not a.no_rllib:
        lines += _rllib_lines(rllib_scaling(a.envs_per_runner), a.envs_per_runner)
    text = "\n".join(lines) + "\n"
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "ray_scaling.md").write_text(text)
    print(text)
    return 0 if same else 1


def _rllib_lines(rows: list[dict[str, Any]], envs: int) -> list[str]:
    one = next(r for r in rows if r["runners"] == 1)
    out = [
        "",
        "## RLlib PPO on the Rust batch",
        "",
        f"TipIn-v0, {envs} instances per EnvRunner (one `DrivelineVectorEnv` each, vector entry point), "
        "rollout fragments of 64 steps, a local cluster of 2 CPUs. Sampling: all runners sample at once "
        "(`foreach_env_runner`, 4 rounds after a warm-up); training: two whole `algo.train()` iterations "
        "(sampling, then the PPO update in the driver) after a warm-up one.",
        "",
        "| setting | sampling [env steps/s] | vs 1 runner | efficiency | training [env steps/s] |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        if r["runners"] is None:
            out.append(f"| {r['setting']} | {r['sample']:,.0f} | — | — | — |")
            continue
        ratio = r["sample"] / one["sample"]
        eff = f"{ratio / r['runners']:.0%}" if r["runners"] else "—"
        out.append(f"| {r['setting']} | {r['sample']:,.0f} | {ratio:.2f}× | {eff} | {r['train']:,.0f} |")
    return out


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "python -m driveline_agents.ray_scaling"))
