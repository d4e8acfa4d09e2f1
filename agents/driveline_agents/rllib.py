"""RLlib (new API stack) on the Rust batch engine: each EnvRunner steps one ``DrivelineVectorEnv``
(Gymnasium's ``vector_entry_point``) instead of N Python copies of an env (extra ``[rllib]``).

``python -m driveline_agents.rllib --task TipIn-v0 --iterations 10 --env-runners 2
--envs-per-runner 64 [--backend grpc://HOST:PORT | --backends URL1 URL2 ...] [--ray ADDRESS]``
trains PPO and prints each iteration's sampled steps, throughput and mean episode return.
``ppo_config`` is the same configuration for your own scripts or Tune.

The env id is given as ``"driveline_env:driveline_env/TASK"`` so that every EnvRunner process
imports the package (which registers the tasks) before ``gym.make_vec``; the task's options go
through ``env_config`` as the env's keyword arguments (``backend="grpc://..."`` included: every
runner then steps its batch on that server; ``backends=[...]`` gives each runner its own, through
``driveline_agents.rllib_runner.DrivelineEnvRunner``).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from driveline_agents import cli


def env_id(task: str) -> str:
    """The Gymnasium id RLlib's EnvRunners can make without importing anything first."""
    from driveline_env import task_name

    return f"driveline_env:driveline_env/{task_name(task)}"


def ppo_config(
    task: str = "TipIn-v0",
    *,
    env_runners: int = 1,
    envs_per_runner: int = 64,
    rollout_fragment_length: int = 64,
    train_batch_size: int | None = None,
    minibatch_size: int = 256,
    num_epochs: int = 4,
    lr: float = 3e-4,
    seed: int | None = 0,
    backends: list[str] | None = None,
    **options: Any,
) -> Any:
    """A PPO configuration on ``task`` with ``env_runners`` EnvRunners, each stepping one Rust batch
    of ``envs_per_runner`` instances; ``options`` are the task's (``compensator=True``,
    ``backend="grpc://..."`` for every runner on one server, ...). ``backends``: one server per
    runner instead, runner k on ``backends[(k - 1) % len(backends)]``."""
    try:
        from ray.rllib.algorithms.ppo import PPOConfig

        from driveline_agents.rllib_runner import DrivelineEnvRunner, checked_backends
    except ImportError:  # pragma: no cover - depends on the installed extras
        raise SystemExit('RLlib is not installed: pip install "driveline_agents[rllib]"') from None

    if backends is not None:
        options["backends"] = list(backends)
    checked_backends(options)

    batch = train_batch_size or max(env_runners, 1) * envs_per_runner * rollout_fragment_length
    return (
        PPOConfig()
        .environment(env_id(task), env_config=dict(options))
        .env_runners(
            num_env_runners=env_runners,
            num_envs_per_env_runner=envs_per_runner,
            gym_env_vectorize_mode="vector_entry_point",
            rollout_fragment_length=rollout_fragment_length,
            num_cpus_per_env_runner=1,
            env_runner_cls=DrivelineEnvRunner,
        )
        .training(train_batch_size_per_learner=batch, minibatch_size=minibatch_size, num_epochs=num_epochs, lr=lr)
        .debugging(seed=seed)
        .framework("torch")
    )


def train(config: Any, iterations: int, address: str | None = None, log: bool = True) -> list[dict[str, float]]:
    """Builds the algorithm (starting a local Ray cluster unless one is running or ``address``
    names one), trains ``iterations`` iterations; returns per iteration the sampled env steps,
    the wall time and the mean episode return (NaN before the first episode ends)."""
    from driveline_agents.ray_utils import cluster

    with cluster(address or "local"):
        return _train(config, iterations, log)


def _train(config: Any, iterations: int, log: bool) -> list[dict[str, float]]:
    algo = config.build_algo()
    rows = []
    try:
        for k in range(iterations):
            t = time.perf_counter()
            r = algo.train()
            wall = time.perf_counter() - t
            runners = r.get("env_runners", {})
            steps = float(runners.get("num_env_steps_sampled", float("nan")))
            ret = runners.get("episode_return_mean")
            row = {
                "iteration": k + 1,
                "env_steps": steps,
                "seconds": wall,
                "steps_per_s": steps / wall,
                "episode_return_mean": float("nan") if ret is None else float(ret),
            }
            rows.append(row)
            if log:
                print(
                    f"iter {k + 1}: {steps:.0f} env steps in {wall:.1f} s ({row['steps_per_s']:.0f}/s), "
                    f"episode return {row['episode_return_mean']:.1f}"
                )
    finally:
        algo.stop()
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m driveline_agents.rllib", description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="TipIn-v0")
    ap.add_argument("--iterations", type=cli.count(1), default=10)
    ap.add_argument("--env-runners", type=cli.count(0), default=1)
    ap.add_argument("--envs-per-runner", type=cli.count(1), default=64)
    ap.add_argument("--compensator", action="store_true")
    ap.add_argument("--backend", default=None, help="grpc://HOST:PORT: every runner steps its batch on that server")
    ap.add_argument(
        "--backends", nargs="+", default=None, metavar="URL",
        help="one server per runner: runner k steps on the k-th URL (round robin)",
    )  # fmt: skip
    ap.add_argument("--ray", default=None, metavar="ADDRESS", help="an existing Ray cluster (default: a local one)")
    a = ap.parse_args(argv)
    opts: dict[str, Any] = {"compensator": a.compensator}
    if a.backend:
        opts["backend"] = a.backend
    cfg = ppo_config(a.task, env_runners=a.env_runners, envs_per_runner=a.envs_per_runner, backends=a.backends, **opts)
    train(cfg, a.iterations, a.ray)
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "python -m driveline_agents.rllib"))
