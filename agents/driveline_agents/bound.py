"""The achievable bound: a sampling MPC (MPPI) whose model is the engine itself.

At every control step each real instance is forked (``DrivelineVectorEnv.fork``) into ``K`` lanes
of a planner env of the same task and options, the lanes roll out ``K`` sampled action sequences
over ``H`` steps, and the real instance applies the first action of the MPPI weighted mean. The
lanes are the true plant in the true state with the scenario's own future (the forked RNG even
gives the true sensor noise ahead), so a lane's return is exactly what the real instance gets
under the same sequence (``tests/test_bound.py``): the planner's only errors are its finite
horizon and sample budget. That makes its reward the benchmark's upper reference, the ``1`` of
the normalised score (0 = PassThrough).

Design choices (why):

- Actions are a residual on the driver's demand, read from each lane's own observation at each
  rollout step (``a = (demand − 150)/250 + u``): the zero residual is PassThrough, so the planner
  never predicts the pedal (SpeedTracking's driver closes a loop on each lane's own speed), and
  the samples explore corrections, not the whole torque.
- Sampling noise is low-pass (white noise through two first-order filters, time constant
  ``tau``, started from rest at the current step): the reward charges the torque rate (1e-5 per
  (N·m)² per step), and white noise would mostly sample that term; from rest, each step's fresh
  draw barely moves the action about to be applied, which comes from the earlier plans.
- Noise only over the first half of the horizon (``explore``); beyond it the plan stays what it
  was when shifted in, PassThrough's zero: a plan that postpones a lash crossing (the demand held
  off, no jerk within the horizon) then pays for the crossing inside the horizon. Driven over the
  whole horizon, SpeedTracking's plans held the demand off until the driver's loop wound up (far
  worse than PassThrough); H too short gives the same trap (TipIn at H = 40, 1 episode of 8).
- A ladder of noise scales (``levels``: σ, σ·ratio, σ·ratio², … over the lanes): large samples
  for the step tip-ins, small ones for the fine corrections of calm stretches.
- The previous plan, shifted by one step (its last residual held), is the warm start and lane 0
  of each block rolls it out unperturbed.
- Temperature relative to the spread of the block's returns, ``λ = temperature · (max R −
  median R)``: the weights depend on how the samples rank, not on the reward's scale (TipIn's and
  SpeedTracking's differ by an order of magnitude, and so do a calm and a tip-in instant). A low one (0.03, near
  the best sample): on the tuning seeds 0.1 cost 5-25 % of the reward (the average of many
  samples carries their noise into the applied actions), 0.01 was no better than 0.03.
- Returns stop at a lane's first terminated/truncated step: with next-step autoreset the lane
  then restarts an episode, whose rewards must not count (at the episode's end the horizon is
  the remaining episode, exactly).
- Without the compensator only: the compensator is a causal function of the commands, so any
  torque sequence it can produce the plant alone can be commanded; what is achievable with it
  is achievable without it.

``python -m driveline_agents.bound [--out results]`` computes the bound row of every task (the
benchmark's 32 random episodes at seeds ``SUITE_SEED`` … and the named scenarios), the
convergence table (the named scenarios and a subset of random episodes with ``K`` and ``H``
doubled), the fork + rollout throughput against plain stepping, and writes ``bound.json`` (the
cells in the benchmark's format, read by ``driveline_agents.benchmark``) and ``bound.md``.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import trim_mean

from driveline_agents import benchmark, cli
from driveline_agents.controllers import PassThrough
from driveline_env import DrivelineVectorEnv

#: The row's name in the benchmark's tables.
NAME = benchmark.BOUND
#: Control steps between two timings of plain stepping in the committed run (the throughput's reference).
PROBE = 25


@dataclass(frozen=True)
class Budget:
    """The planner's settings: ``samples`` K lanes per instance, ``horizon`` H steps, MPPI
    ``iterations`` per control step; noise std ``sigma`` (action units, 1 = 250 N·m) with time
    constant ``tau`` [s], driven over the first ``explore`` of the horizon, in ``levels`` scales
    ``sigma · ratio**i``; ``temperature`` λ / (best − median return of a block); ``seed`` of the sampling
    noise (mixed with each instance's episode seed)."""

    samples: int = 16
    horizon: int = 80
    iterations: int = 1
    sigma: float = 0.05
    tau: float = 0.1
    explore: float = 0.5
    temperature: float = 0.03
    levels: int = 1
    ratio: float = 0.33
    seed: int = 0


#: The committed run's budget per task family (the convergence table backs it; chosen on tuning
#: seeds 0-7 and the named cases). TipIn: its named step tip-ins need fast, large corrections
#: (τ = 30 ms, σ = 25 N·m) and its calm stretches fine ones (the ladder: σ/3, σ/9); H = 40 fell
#: into the postponed-crossing trap on one episode of eight. SpeedTracking: slower (τ = 0.1 s), with
#: the longer horizon its driver's loop (the speed's response to the pedal) needs.
BUDGET = {
    "TipIn": Budget(samples=32, horizon=60, sigma=0.1, tau=0.03, levels=3),
    "SpeedTracking": Budget(samples=16, horizon=80, sigma=0.05, tau=0.1),
}


class Planner:
    """MPPI over a real ``DrivelineVectorEnv`` of N instances and a planner env of N·K lanes.

    It follows ``run_batch``'s ``reset(obs)`` / ``act(obs)`` protocol, but it is not a
    ``Controller``: it forks the real env's current state, so ``obs`` must be that env's latest
    observation. ``stats`` counts the env-steps and times the forks and rollouts."""

    def __init__(
        self, real: DrivelineVectorEnv, budget: Budget, episode_seed: int, probe: int = 0, **opts: Any
    ) -> None:
        self.real = real
        self.probe = probe
        self.calls = 0
        self.b = budget
        self.n = real.num_envs
        k = budget.samples
        self.lanes = DrivelineVectorEnv(real.task, self.n * k, info_fields=(), **opts)
        self.lanes.reset(seed=0)
        self.source = np.repeat(np.arange(self.n), k)
        lo, hi = real.spec_dict["action"]["torque_limits"]
        self.mid, self.half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        self.demand = real.observation_names.index("demand")
        period = float(real.spec_dict["control_period"])
        self.alpha = a = float(np.exp(-period / budget.tau))
        # The filters' stationary gain: Σ g_h² of the impulse response g_h = (1 − a)² (h + 1) aʰ.
        h = np.arange(20_000)
        self.gain = 1.0 / np.sqrt(np.sum(((1.0 - a) ** 2 * (h + 1) * a**h) ** 2))
        self.active = min(budget.horizon, max(1, round(budget.explore * budget.horizon)))
        self.scale = budget.sigma * self.gain * budget.ratio ** (np.arange(k) % budget.levels)
        # One noise stream per instance (seeded like the env's instances): an episode's result does
        # not depend on the batch it runs in, so a subset of the suite reproduces its episodes.
        self.rngs = [np.random.default_rng([budget.seed, episode_seed + i]) for i in range(self.n)]
        self.plan = np.zeros((self.n, budget.horizon))
        self.stats = {"fork_s": 0.0, "rollout_s": 0.0, "env_steps": 0, "forks": 0, "plain_s": 0.0, "plain_steps": 0}

    def close(self) -> None:
        self.lanes.close()

    def demand_action(self, obs: np.ndarray) -> np.ndarray:
        """The driver's demand as an action (PassThrough's)."""
        return (np.asarray(obs[:, self.demand], dtype=float) - self.mid) / self.half

    def reset(self, obs: np.ndarray, mask: np.ndarray | None = None) -> None:
        self.plan[slice(None) if mask is None else np.asarray(mask, dtype=bool)] = 0.0

    def noise(self) -> np.ndarray:
        """(N, K, H) smooth perturbations: white noise through two first-order low-pass filters
        (time constant ``tau``) started from rest, scaled to a stationary std ``sigma`` (times
        ``ratio`` to the power lane mod ``levels``: a ladder of scales, the small ones for the
        fine corrections of calm stretches), driven over the first ``explore`` · H steps only and
        then decaying. Started from rest, the perturbation of the first action is small (0.06 σ
        at τ = 10 periods): the applied actions come mostly from earlier plans, not from each
        step's fresh draw, which the torque-rate term would charge. Lane 0 of each block: none
        (the plan itself).

        Why the undriven tail: there the plan stays what it was when shifted in, PassThrough's
        zero residual, so a plan that postpones a lash crossing (no jerk within the horizon, the
        demand held off) pays for the crossing within the horizon and postponing does not look
        free, as it does at a horizon's end (with the whole horizon driven, SpeedTracking's plans
        held the demand off until the driver's loop wound up, far worse than PassThrough)."""
        shape = (self.n, self.b.samples)
        w = np.stack([g.standard_normal((self.b.samples, self.active)) for g in self.rngs])
        w *= self.scale[None, :, None]
        x = np.zeros(shape)
        y = np.zeros(shape)
        e = np.empty((*shape, self.b.horizon))
        a = self.alpha
        for h in range(self.b.horizon):
            x = a * x + (1.0 - a) * (w[..., h] if h < self.active else 0.0)
            y = a * y + (1.0 - a) * x
            e[..., h] = y
        e[:, 0] = 0.0
        return e

    def rollout(self, residuals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forks every real instance into its K lanes and rolls out ``residuals`` (N, K, H) on the
        lanes' own demand; returns the returns (N, K) up to each lane's episode end and the
        residuals as applied (after the action's clipping)."""
        n, k, horizon = residuals.shape
        t0 = time.perf_counter()
        obs = self.lanes.fork(self.source, source=self.real)
        t1 = time.perf_counter()
        u = residuals.reshape(n * k, horizon)
        applied = u.copy()
        ret = np.zeros(n * k)
        alive = np.ones(n * k, dtype=bool)
        for h in range(horizon):
            d = self.demand_action(obs)
            a = np.clip(d + u[:, h], -1.0, 1.0)
            applied[:, h] = a - d
            obs, r, term, trunc, _ = self.lanes.step(a.astype(np.float32).reshape(-1, 1))
            ret += np.where(alive, r, 0.0)
            alive &= ~(term | trunc)
            if not alive.any():
                break
        t2 = time.perf_counter()
        self.stats["fork_s"] += t1 - t0
        self.stats["rollout_s"] += t2 - t1
        self.stats["env_steps"] += n * k * (h + 1)
        self.stats["forks"] += 1
        return ret.reshape(n, k), applied.reshape(n, k, horizon)

    def plain(self) -> None:
        """Plain stepping of the lanes (H steps, constant actions, no fork) between two control
        steps: the throughput reference measured under the same conditions as the rollouts. The
        next control step's fork overwrites every lane, so the plan's results do not change."""
        a = np.zeros((self.lanes.num_envs, 1), dtype=np.float32)
        t0 = time.perf_counter()
        for _ in range(self.b.horizon):
            self.lanes.step(a)
        self.stats["plain_s"] += time.perf_counter() - t0
        self.stats["plain_steps"] += self.lanes.num_envs * self.b.horizon

    def weights(self, ret: np.ndarray) -> np.ndarray:
        """MPPI weights per block (N, K), λ = temperature · (best − median return of the block):
        a scale of how much the samples differ that one disastrous sample (a large one of the
        ladder crossing the lash) does not inflate, as it does the std (the weights then spread
        over the near-best samples and their average drifted into the lash)."""
        best = ret.max(axis=1, keepdims=True)
        lam = self.b.temperature * np.maximum(best - np.median(ret, axis=1, keepdims=True), 1e-12)
        w = np.exp((ret - best) / lam)
        return w / w.sum(axis=1, keepdims=True)

    def act(self, obs: np.ndarray) -> np.ndarray:
        for _ in range(self.b.iterations):
            residuals = self.plan[:, None, :] + self.noise()
            if self.b.samples > 1:
                residuals[:, 1] = 0.0
            ret, applied = self.rollout(residuals)
            self.plan = np.einsum("nk,nkh->nh", self.weights(ret), applied)
        a = np.clip(self.demand_action(obs) + self.plan[:, 0], -1.0, 1.0)
        self.calls += 1
        if self.probe and self.calls % self.probe == 0:
            self.plain()
        # Warm start: shifted by one step, the last residual held.
        self.plan = np.concatenate([self.plan[:, 1:], self.plan[:, -1:]], axis=1)
        return a.astype(np.float32).reshape(-1, 1)


def run_bound(
    task: str,
    n: int,
    seed: int,
    budget: Budget | None = None,
    scenario: dict[str, Any] | None = None,
    stats: dict[str, float] | None = None,
    probe: int = 0,
    **opts: Any,
) -> list[Episode]:
    """``n`` episodes of ``task`` (seeds ``seed`` …, or ``scenario``) under the MPPI bound, as
    ``benchmark.run_batch`` traces (so ``benchmark.score`` scores them); ``opts`` go to both envs
    (e.g. ``episode_seconds``). ``stats`` (if given) receives the planner's counters, with plain
    stepping of the lanes timed every ``probe`` control steps (0: never)."""
    budget = budget or BUDGET[benchmark.family(task)]
    if opts.get("compensator"):
        raise ValueError("the bound runs without the compensator (what it can do, the plant alone can)")
    opts = {**opts, "compensator": False}
    if scenario is not None:
        opts["scenario"] = scenario
    planners: list[Planner] = []

    def make(venv: DrivelineVectorEnv) -> Planner:
        planners.append(Planner(venv, budget, seed, probe, **opts))
        return planners[-1]

    try:
        eps = benchmark.run_batch(make, task, n, seed, **opts)
    finally:
        for p in planners:
            p.close()
    if stats is not None:
        for key, v in planners[0].stats.items():
            stats[key] = stats.get(key, 0) + v
    return eps


def bound_cell(task: str, episodes: int = 32, budget: Budget | None = None) -> dict[str, Any]:
    """The bound's cell in ``benchmark.run_cell``'s format (block 0: ``episodes`` random scenarios
    from ``SUITE_SEED`` and the named cases), plus what the cache needs: the first seed, the
    PassThrough rewards of the same episodes in the same order (the normalised score's zero),
    the budget, the wall time and the planner's counters."""
    fam = benchmark.family(task)
    budget = budget or BUDGET[fam]
    t0 = time.perf_counter()
    stats: dict[str, float] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        eps = run_bound(task, episodes, benchmark.SUITE_SEED, budget, stats=stats, probe=PROBE)
        t_random = time.perf_counter() - t0
        named = {case: run_bound(task, 1, 0, budget, scenario=sc)[0] for case, sc in benchmark.NAMED[fam].items()}
        pt = [e.reward for e in benchmark.run_batch(PassThrough.for_env, task, episodes, benchmark.SUITE_SEED)]
        pt += [
            benchmark.run_batch(PassThrough.for_env, task, 1, 0, scenario=sc)[0].reward
            for sc in benchmark.NAMED[fam].values()
        ]
    period = 0.01
    plotted = named[benchmark.PLOT_CASE[fam]]
    return {
        "controller": NAME,
        "task": task,
        "compensator": False,
        "block": 0,
        "random": [benchmark.score(e, fam, period) for e in eps],
        "named": {case: benchmark.score(e, fam, period) for case, e in named.items()},
        "solve_time": None,
        "_trace": (plotted.t, plotted.accel, plotted.reference),
        "first_seed": benchmark.SUITE_SEED,
        "passthrough": pt,
        "budget": asdict(budget),
        "wall_s": {"random": t_random, "total": time.perf_counter() - t0},
        "planner": stats,
    }


def convergence(task: str, cell: dict[str, Any], subset: int) -> list[dict[str, Any]]:
    """The bound with K and with H doubled on the named cases and the first ``subset`` random
    episodes, against the committed budget's results on the same episodes (the cell's: each
    instance has its own noise stream, so a subset reproduces the suite's episodes)."""
    fam = benchmark.family(task)
    base = BUDGET[fam]
    cases = list(benchmark.NAMED[fam])
    ref = {"random": [r["reward"] for r in cell["random"][:subset]], **{c: cell["named"][c]["reward"] for c in cases}}
    pt = cell["passthrough"]
    pt_sub = float(np.mean(pt[:subset] + pt[len(cell["random"]) :]))
    rows = [_conv_row("K, H", base, ref, pt_sub, None)]
    for label, b in (
        ("2K, H", replace(base, samples=2 * base.samples)),
        ("K, 2H", replace(base, horizon=2 * base.horizon)),
    ):
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = {"random": [e.reward for e in run_bound(task, subset, benchmark.SUITE_SEED, b)]}
            for c in cases:
                res[c] = run_bound(task, 1, 0, b, scenario=benchmark.NAMED[fam][c])[0].reward
        rows.append(_conv_row(label, b, res, pt_sub, rows[0], time.perf_counter() - t0))
    return rows


def _conv_row(
    label: str, b: Budget, res: dict[str, Any], pt: float, base: dict[str, Any] | None, wall: float | None = None
) -> dict[str, Any]:
    rewards = list(res["random"]) + [v for k, v in res.items() if k != "random"]
    row = {
        "budget": label,
        "K": b.samples,
        "H": b.horizon,
        "mean": float(np.mean(rewards)),
        "random_mean": float(np.mean(res["random"])),
        "named": {k: v for k, v in res.items() if k != "random"},
        "wall_s": wall,
    }
    if base is not None:
        gap = base["mean"] - pt
        row["change"] = row["mean"] - base["mean"]
        row["change_rel"] = row["change"] / abs(base["mean"])
        # As a fraction of PassThrough → bound: what it moves the normalised score by.
        row["change_gap"] = row["change"] / gap
    return row


Episode = benchmark.Episode


def run(tasks: list[str], episodes: int, subset: int, progress: bool = True) -> dict[str, Any]:
    """Every task's bound cell, the fork + rollout throughput against plain stepping of the same
    number of lanes (measured in the same run), and (``subset`` > 0) the convergence table."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {
        "controller": NAME,
        "episodes": episodes,
        "first_seed": benchmark.SUITE_SEED,
        "budget": {fam: asdict(b) for fam, b in BUDGET.items()},
        "cells": [],
        "throughput": {},
        "convergence": {},
        "wall_s": {},
    }
    cells = {}
    for task in tasks:
        cell = bound_cell(task, episodes)
        cells[task] = cell
        st = cell["planner"]
        busy = st["fork_s"] + st["rollout_s"]
        lanes = episodes * BUDGET[benchmark.family(task)].samples
        plain = st["plain_steps"] / st["plain_s"]
        out["throughput"][task] = {
            "lanes": lanes,
            "env_steps": st["env_steps"],
            "fork_rollout_steps_per_s": st["env_steps"] / busy,
            "plain_steps_per_s": plain,
            "ratio": st["env_steps"] / busy / plain,
            "fork_share": st["fork_s"] / busy,
        }
        out["wall_s"][task] = cell["wall_s"]
        out["cells"].append(_plain_cell(cell))
        if progress:
            print(f"{task}: bound {np.mean([r['reward'] for r in cell['random']]):.4g} "
                  f"({cell['wall_s']['total']:.0f} s)", flush=True)  # fmt: skip
    out["wall_s"]["bound"] = time.perf_counter() - t0
    if subset:
        t1 = time.perf_counter()
        for task in tasks:
            out["convergence"][task] = convergence(task, cells[task], subset)
            if progress:
                print(f"{task}: convergence done ({time.perf_counter() - t1:.0f} s)", flush=True)
        out["convergence_subset"] = subset
        out["wall_s"]["convergence"] = time.perf_counter() - t1
    return out


def _plain_cell(cell: dict[str, Any]) -> dict[str, Any]:
    """The cell for JSON: the plotted trace as its period and 6-digit values."""
    t, accel, ref = cell["_trace"]
    out = {k: v for k, v in cell.items() if not k.startswith("_")}
    out["trace"] = {
        "period": float(t[1] - t[0]),
        "accel": [float(f"{x:.6g}") for x in accel],
        "reference": [float(f"{x:.6g}") for x in ref],
    }
    return out


def markdown(data: dict[str, Any], reference: list[dict[str, Any]]) -> list[str]:
    """``bound.md``: per task the bound against PassThrough and the best other row of the
    benchmark (``reference``: ``results/benchmark.json``), the named cases, the convergence
    table and the throughput."""
    rows = benchmark.load_bound_data(data)
    lines = [
        f"# {NAME}\n",
        "`python -m driveline_agents.bound --out results`: an MPPI planner whose model is the engine "
        "itself (each instance forked into K lanes every control step, H steps rolled out, the weighted "
        "mean's first action applied), on each task's benchmark suite "
        f"({data['episodes']} random episodes from seed {data['first_seed']} and the named cases), "
        "without the compensator. Budget per family (K samples, H steps; the rest in bound.json): "
        + ", ".join(f"{fam} K = {b['samples']}, H = {b['horizon']}" for fam, b in data["budget"].items())
        + f". Wall time of the bound over all tasks: {data['wall_s']['bound']:.0f} s"
        + (
            f" (the convergence runs: {data['wall_s']['convergence']:.0f} s more)."
            if "convergence" in data["wall_s"]
            else "."
        )
        + "\n",
        "Reward: the episode reward over the suite (random + named, higher is better). best: the best "
        "mean reward of the other rows of results/benchmark.json (any compensator setting); cost ratio: "
        "its mean reward / the bound's (how many times the bound's cost it pays); score of the means: "
        "(best − PassThrough) / (bound − PassThrough) with PassThrough without the compensator; IQM: the "
        "interquartile mean of the episode rewards (random + named), the best other row's by it.\n",
        "| task | bound mean | bound median | PassThrough mean | PassThrough median | best (row) | best mean "
        "| cost ratio | score of the means | bound IQM | best IQM (row) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task, b in rows.items():
        others = [r for r in reference if r["task"] == task and r["controller"] not in (NAME, "PassThrough")]
        pt = np.asarray(b["suite"]["passthrough"])
        bm, ptm = b["mean"]["reward"], float(pt.mean())
        best = max(others, key=lambda r: r["mean"]["reward"], default=None)
        if best is None:
            extra = "— | — | — | —"
        else:
            v = best["mean"]["reward"]
            name = _row_name(best)
            extra = f"{name} | {v:.4g} | {v / bm:.2f} | {(v - ptm) / (bm - ptm):.3f}"
        # The interquartile mean (the 25 % trimmed mean, rliable's IQM) of the rows that keep their
        # episodes' rewards.
        iqms = [(trim_mean(r["rewards"], 0.25), r) for r in others if "rewards" in r]
        best_iqm = max(iqms, key=lambda x: x[0], default=None)
        iqm_txt = "—" if best_iqm is None else f"{best_iqm[0]:.4g} ({_row_name(best_iqm[1])})"
        lines.append(
            f"| {task} | {bm:.4g} | {np.median(b['rewards']):.4g} | {ptm:.4g} | {np.median(pt):.4g} | {extra} "
            f"| {trim_mean(b['rewards'], 0.25):.4g} | {iqm_txt} |"
        )
    lines += [
        "\n## Named scenarios\n",
        "Episode reward; best: the best other row of results/benchmark.json on the case.\n",
        "| task | case | bound | PassThrough | best (row) | best | bound beats every row |",
        "|---|---|---|---|---|---|---|",
    ]
    for task, b in rows.items():
        n_random = len(b["rewards"]) - len(b["named"])
        for i, (case, m) in enumerate(b["named"].items()):
            others = [r for r in reference if r["task"] == task and r["controller"] != NAME and case in r["named"]]
            best = max(others, key=lambda r: r["named"][case]["reward"], default=None)
            v = m["reward"]
            p = b["suite"]["passthrough"][n_random + i]
            if best is None:
                lines.append(f"| {task} | {case} | {v:.4g} | {p:.4g} | — | — | — |")
                continue
            bv = best["named"][case]["reward"]
            name = _row_name(best)
            lines.append(f"| {task} | {case} | {v:.4g} | {p:.4g} | {name} | {bv:.4g} | {'yes' if v > bv else 'no'} |")
    if data.get("convergence"):
        lines += [
            "\n## Convergence\n",
            f"The bound with K and with H doubled, on the named cases and the first {data['convergence_subset']} "
            "random episodes of each suite (mean reward over them); change: against K, H on the same "
            "episodes, relative to |bound| and as a fraction of the PassThrough → bound gap (what it "
            "would move the normalised score by).\n",
            "| task | budget | K | H | mean reward | change | change / gap | named cases | wall [s] |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for task, conv in data["convergence"].items():
            for r in conv:
                ch = "—" if "change" not in r else f"{100 * r['change_rel']:+.1f} %"
                cg = "—" if "change" not in r else f"{100 * r['change_gap']:+.1f} %"
                named = ", ".join(f"{v:.4g}" for v in r["named"].values())
                wall = "—" if r["wall_s"] is None else f"{r['wall_s']:.0f}"
                head = f"| {task} | {r['budget']} | {r['K']} | {r['H']} | {r['mean']:.4g}"
                lines.append(f"{head} | {ch} | {cg} | {named} | {wall} |")
    lines += [
        "\n## Throughput of the planner\n",
        "Env-steps/s of the fork + rollout path (the forks, the lanes' steps and the planner's array work "
        "between them, over the random episodes' batch) against plain stepping of the same lanes (constant "
        f"actions, no fork: H steps every {PROBE} control steps, between two control steps of the same run, so "
        "under the same machine load).\n",
        "| task | lanes | fork + rollout [M steps/s] | plain [M steps/s] | ratio | fork's share of the time |",
        "|---|---|---|---|---|---|",
    ]
    for task, t in data["throughput"].items():
        lines.append(
            f"| {task} | {t['lanes']} | {t['fork_rollout_steps_per_s'] / 1e6:.2f} | {t['plain_steps_per_s'] / 1e6:.2f} "
            f"| {t['ratio']:.2f} | {100 * t['fork_share']:.2f} % |"
        )
    return lines


def _row_name(row: dict[str, Any]) -> str:
    return f"{row['controller']} ({'on' if row['compensator'] else 'off'})"


def write(data: dict[str, Any], out: Path, reference: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "bound.json").write_text(json.dumps(data, indent=1) + "\n")
    from driveline_agents.benchmark import load_results

    ref = load_results(reference) if reference.exists() else []
    (out / "bound.md").write_text("\n".join(markdown(data, ref)) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m driveline_agents.bound", description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", nargs="+", default=list(benchmark.TASKS))
    ap.add_argument("--episodes", type=cli.count(1), default=32, help="random scenarios (the benchmark's suite)")
    ap.add_argument(
        "--convergence", type=cli.count(0), default=8, metavar="N",
        help="random episodes (with the named cases) of the convergence runs; 0: none",
    )  # fmt: skip
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--reference", type=Path, default=Path("results/benchmark.json"), help="the benchmark's rows")
    ap.add_argument(
        "--markdown-only", action="store_true",
        help="rewrite OUT/bound.md from OUT/bound.json against the current reference (after make benchmark)",
    )  # fmt: skip
    a = ap.parse_args(argv)
    if a.markdown_only:
        data = json.loads((a.out / "bound.json").read_text())
        write(data, a.out, a.reference)
        print(f"wrote {a.out}/bound.md")
        return 0
    data = run(a.tasks, a.episodes, a.convergence)
    write(data, a.out, a.reference)
    print(f"wrote {a.out}/bound.json and bound.md ({data['wall_s']['bound']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "python -m driveline_agents.bound"))
