"""Python-path throughput of the environments, with baselines from the same run.

    .venv/bin/python py_env/benchmarks/bench_env.py [--quick]

For N = 1, 64, 1024, 4096 it times TipIn-v0 env-steps/s (one step = one 10 ms control period):
- ``DrivelineVectorEnv`` (one Rust batch, all cores),
- ``gymnasium.make`` with its default wrappers, N of them in a ``SyncVectorEnv``
  (``make_vec(..., vectorization_mode="sync")``),
- the NumPy baseline (``numpy_driveline.py``: same plant equations, vectorised over N, RK4 at
  0.2 ms; plant only, no task logic, so the comparison flatters NumPy),
and prints the ratios. First it checks the NumPy baseline against the Rust simulation.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import gymnasium as gym
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from numpy_driveline import NumpyDriveline, accel  # noqa: E402

import driveline_env  # noqa: E402

TASK = "driveline_env/TipIn-v0"


def rate(fn, n_envs: int, min_time: float) -> float:
    """env-steps/s of `fn()` (one batch step of n_envs), timed for at least min_time seconds."""
    fn()
    steps, start = 0, time.perf_counter()
    while True:
        fn()
        steps += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_time:
            return steps * n_envs / elapsed


def check_numpy_baseline() -> float:
    """Max |accel| difference [% of peak] between the NumPy baseline and the Rust simulation."""
    sim = driveline_env.simulate(100.0, duration=1.0, rate=100.0)
    base = NumpyDriveline(1)
    got = [accel(base.x)[0]]
    for _ in range(100):
        got.append(accel(base.step(np.array([100.0])))[0])
    ref = sim["accel"]
    return float(np.max(np.abs(np.array(got) - ref)) / np.max(np.abs(ref)) * 100)


def actions(n: int) -> np.ndarray:
    return np.random.default_rng(0).uniform(-1, 1, (64, n, 1)).astype(np.float32)


def time_vector(n: int, t_min: float) -> tuple[float, int]:
    venv = driveline_env.DrivelineVectorEnv("TipIn-v0", n)
    venv.reset(seed=0)
    acts, k = actions(n), [0]

    def step() -> None:
        venv.step(acts[k[0] % 64])
        k[0] += 1

    return rate(step, n, t_min), venv._batch.threads


def time_sync(n: int, t_min: float) -> float:
    sync = gym.make_vec(TASK, num_envs=n, vectorization_mode="sync")
    sync.reset(seed=0)
    acts, k = actions(n), [0]

    def step() -> None:
        sync.step(acts[k[0] % 64])
        k[0] += 1

    r = rate(step, n, t_min)
    sync.close()
    return r


def time_numpy(n: int, t_min: float) -> float:
    base = NumpyDriveline(n)
    te = np.random.default_rng(0).uniform(0, 300, n)
    return rate(lambda: base.step(te), n, t_min)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="shorter timings")
    ap.add_argument("--sizes", type=int, nargs="*", default=[1, 64, 1024, 4096])
    args = ap.parse_args()
    t_min = 0.3 if args.quick else 1.5
    err = check_numpy_baseline()
    print(f"NumPy baseline vs Rust simulation (100 N·m tip-in, 1 s): max accel difference {err:.1e} % of peak")
    print()
    print(
        "| N | DrivelineVectorEnv [steps/s] | gymnasium.make ×N, SyncVectorEnv [steps/s] | NumPy RK4 [steps/s] "
        "| vector / sync | vector / NumPy |"
    )
    print("|---|---|---|---|---|---|")
    threads = 0
    for n in args.sizes:
        r_vec, threads = time_vector(n, t_min)
        r_sync = time_sync(n, t_min if n <= 64 else t_min / 3)
        r_np = time_numpy(n, t_min if n >= 64 else t_min / 3)
        print(f"| {n} | {r_vec:,.0f} | {r_sync:,.0f} | {r_np:,.0f} | {r_vec / r_sync:.1f}× | {r_vec / r_np:.1f}× |")
    print(f"\nthreads used by the vector env: {threads}; machine: {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
