"""Every performance figure of the engine with its baseline from the same run, as one table.

    .venv/bin/python py_env/benchmarks/bench_perf.py [--quick | --smoke] [--out results/performance.md]

(`make bench-perf`). One env-step = one instance advanced by one 10 ms control period of
TipIn-v0 (compensator off unless stated), random actions in [−1, 1] (what exploration does;
they cross the lash often, the engine's slow path). Baselines, all in this process: the NumPy
env-step (``numpy_tipin.py``: the work of an env-step, the plant over the period by RK4 at
0.2 ms, its largest stable step, the ten 1 kHz reward samples and the observation, vectorised
over N; ``tests/test_bench_numpy.py`` holds it to the engine's rewards and observations), the
NumPy plant alone (``numpy_driveline.py``, the same RK4, context), a per-instance Python
Gymnasium env of the same model (``python_gym_driveline.py``) in Gymnasium's
``SyncVectorEnv``, and the in-process engine for the gRPC figures. The engine's ratios against
the NumPy baselines are reported without a target (the former ≥ 100× against the plant alone is
retired, docs/performance-log.md 2026-12-22).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from numpy_driveline import NumpyDriveline  # noqa: E402
from numpy_tipin import NumpyTipIn  # noqa: E402
from python_gym_driveline import PyTipInEnv  # noqa: E402

import driveline_env  # noqa: E402
from driveline_env import _core  # noqa: E402
from driveline_env.remote import RemoteBatch  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def rate(step, n: int, min_time: float) -> float:
    """env-steps/s of ``step(k)`` (one call = n env-steps), timed for at least ``min_time`` s."""
    step(0)
    k, start = 1, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < min_time or k < 4:
        step(k)
        k += 1
    return (k - 1) * n / elapsed


def best(measure, t: float, reps: int = 3) -> float:
    """The best of ``reps`` runs of ``measure(seconds)`` of ``t / reps`` s each (the host's
    neighbours take whole runs of seconds at times; one slow run must not set a figure)."""
    return max(measure(t / reps) for _ in range(reps))


def random_actions(n: int, shape_1: bool = True) -> np.ndarray:
    a = np.random.default_rng(0).uniform(-1, 1, (32, n)).astype(np.float32)
    return a[..., None] if shape_1 else a


def vector_rate(n: int, t: float, threads: int | None = None, **options) -> float:
    venv = driveline_env.DrivelineVectorEnv("TipIn-v0", n, threads=threads, **options)
    venv.reset(seed=0)
    acts = random_actions(n)
    try:
        return rate(lambda k: venv.step(acts[k % 32]), n, t)
    finally:
        venv.close()


def rollout_rate(sources: int, lanes: int, horizon: int, t: float, fork: bool) -> float:
    """env-steps/s of a sampling planner's inner loop on TipIn-v0: each cycle forks ``sources``
    instances of a real env into ``lanes`` lanes each (``fork``) and steps the planner batch
    ``horizon`` times, then steps the real env once; without ``fork`` the same loop without it
    (plain stepping of the same batch)."""
    real = driveline_env.DrivelineVectorEnv("TipIn-v0", sources)
    plan = driveline_env.DrivelineVectorEnv("TipIn-v0", sources * lanes)
    real.reset(seed=0)
    plan.reset(seed=1)
    index = np.repeat(np.arange(sources), lanes)
    acts, real_acts = random_actions(sources * lanes), random_actions(sources)

    def cycle(k: int) -> None:
        if fork:
            plan.fork(index, source=real)
        for h in range(horizon):
            plan.step(acts[(k + h) % 32])
        real.step(real_acts[k % 32])

    try:
        return rate(cycle, sources * lanes * horizon, t)
    finally:
        real.close()
        plan.close()


def numpy_rate(n: int, t: float) -> float:
    base = NumpyDriveline(n)
    te = np.random.default_rng(0).uniform(-100, 400, (32, n))
    return rate(lambda k: base.step(te[k % 32]), n, t)


def numpy_env_rate(n: int, t: float) -> float:
    """env-steps/s of the NumPy env-step peer (``numpy_tipin.py``) under the engine's actions."""
    peer = NumpyTipIn(n)
    peer.reset()
    acts = random_actions(n)
    return rate(lambda k: peer.step(acts[k % 32]), n, t)


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def memory_per_instance(n: int) -> float:
    before = rss_bytes()
    venv = driveline_env.DrivelineVectorEnv("TipIn-v0", n)
    venv.reset(seed=0)
    out = venv.step(np.zeros((n, 1), np.float32))
    used = rss_bytes() - before
    del out
    venv.close()
    return used / n


def median_rtt_us(address: str, stream: bool, steps: int) -> float:
    """Median client-side round trip [µs] of stepping a batch of one on the server at ``address``."""
    one = random_actions(1, shape_1=False)
    remote = RemoteBatch(address, "TipIn-v0", 1, {}, seed=0, stream=stream)
    remote.reset()
    lat = []
    for k in range(steps):
        t0 = time.perf_counter()
        remote.step(one[k % 32])
        lat.append(time.perf_counter() - t0)
    remote.close()
    return float(np.median(lat) * 1e6)


def start_server(*args: str) -> tuple[subprocess.Popen, str]:
    """A ``driveline serve`` on a free loopback port, and its address."""
    binary = ROOT / "target" / "release" / "driveline"
    server = subprocess.Popen(
        [str(binary), "serve", "--listen", "127.0.0.1:0", *args], stdout=subprocess.PIPE, text=True
    )
    return server, server.stdout.readline().strip().rsplit(" ", 1)[-1]


def grpc_figures(t: float) -> dict[str, float]:
    server, address = start_server()
    # Context: the same stream on a server whose async runtime has two threads (the default has
    # half the cores: one here).
    server_2, address_2 = start_server("--io-threads", "2")
    try:
        out: dict[str, float] = {}
        n = 1024
        acts = random_actions(n, shape_1=False)
        local = _core.BatchEnv("TipIn-v0", n, 0, "{}", None)
        local.reset(None, None)
        remotes = [RemoteBatch(a, "TipIn-v0", n, {}, seed=0, stream=True) for a in (address, address_2)]
        # Context: a client that reads no info (SB3's learners), whose responses carry none.
        remotes.append(RemoteBatch(address, "TipIn-v0", n, {}, seed=0, stream=True, info_fields=[]))
        for r in remotes:
            r.reset()
        # Interleaved, best of three each (see `best`).
        steps = [local.step] + [r.step for r in remotes]
        runs = [[rate(lambda k, step=step: step(acts[k % 32]), n, t / 2) for step in steps] for _ in range(3)]
        names = ("inproc_1024", "stream_1024", "stream_1024_io2", "stream_1024_noinfo")
        out.update({name: max(r[i] for r in runs) for i, name in enumerate(names)})
        for r in remotes:
            r.close()
        out["rtt_1_us"] = median_rtt_us(address, stream=True, steps=max(200, int(t * 1000)))
        # Context: a unary Step call through grpcio (``?stream=0``), as a plain Python gRPC client steps.
        out["rtt_1_us_grpcio"] = median_rtt_us(address, stream=False, steps=max(200, int(t * 500)))
        # The same round trip from a Rust (tonic) client: the examples/client.rs binary.
        client = ROOT / "target" / "release" / "examples" / "client"
        if client.exists():
            text = subprocess.run(
                [str(client), f"http://{address}", "TipIn-v0", "1"], capture_output=True, text=True, check=True
            ).stdout
            out["rtt_1_us_rust"] = float(text.split("median step round trip ")[1].split()[0])
        return out
    finally:
        for s in (server, server_2):
            s.terminate()
            s.wait(timeout=10)


def cpu_model() -> str:
    """The CPU's model name (`/proc/cpuinfo` on Linux): the host changes between runs, and the
    vector units behind a figure differ between CPU families (AVX-512 is one 512-bit pass on some,
    two 256-bit ones on others)."""
    fields = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                fields.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    name = fields.get("model name") or platform.processor() or platform.machine()
    if "cpu family" in fields and "model" in fields:
        # A VM may show only the vendor's line name; family and model tell the generation.
        name += f" (family {fields['cpu family']}, model {fields['model']})"
    return name


def machine_scaling(loops: int = 6_000_000) -> float:
    """Throughput of 2 compute-bound processes against 1 (a scalar pure-Python loop, no memory
    traffic, best of 3): the ceiling this machine's second core gives any workload."""
    code = f"import time\nt = time.perf_counter()\nx = 0.0\nfor i in range({loops}): x = x * 0.999999 + 1.0\n"
    code += "print(time.perf_counter() - t)"

    def wall(k: int) -> float:
        procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True) for _ in range(k)]
        return max(float(p.communicate()[0]) for p in procs)

    one = min(wall(1) for _ in range(3))
    two = min(wall(2) for _ in range(3))
    return 2 * one / two


def ppo_env_fraction(
    timesteps: int, info_fields: tuple[str, ...] | None = None, n_steps: int = 256
) -> tuple[float, float]:
    """(fraction of PPO's wall time spent inside the env, wall seconds) for 64 envs."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnvWrapper

    from driveline_env.sb3 import DrivelineVecEnv

    torch.set_num_threads(1)

    class Timed(VecEnvWrapper):
        spent = 0.0

        def reset(self):
            t0 = time.perf_counter()
            obs = self.venv.reset()
            Timed.spent += time.perf_counter() - t0
            return obs

        def step_wait(self):
            t0 = time.perf_counter()
            out = self.venv.step_wait()
            Timed.spent += time.perf_counter() - t0
            return out

        def step_async(self, actions):
            t0 = time.perf_counter()
            self.venv.step_async(actions)
            Timed.spent += time.perf_counter() - t0

    env = Timed(DrivelineVecEnv("TipIn-v0", n_envs=64, seed=0, info_fields=info_fields))
    model = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=1024, n_epochs=10, seed=0, device="cpu", verbose=0)
    start = time.perf_counter()
    model.learn(timesteps)
    wall = time.perf_counter() - start
    env.close()
    return Timed.spent / wall, wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="short timings, small PPO run, 100 k instances for memory")
    ap.add_argument(
        "--smoke", action="store_true", help="every row for a moment (a test of the script; the figures mean nothing)"
    )
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "performance.md")
    a = ap.parse_args()
    t = 0.02 if a.smoke else 0.5 if a.quick else 2.0
    rows: list[tuple[str, str, str, str, bool | None]] = []

    def row(figure: str, value: str, target: str, baseline: str, met: bool | None) -> None:
        rows.append((figure, value, target, baseline, met))
        print(f"{figure}: {value} (target {target}; {baseline}) {'' if met is None else ('met' if met else 'MISSED')}")

    for n in (1024, 4096):
        v = best(lambda each, n=n: vector_rate(n, each), 1.5 * t)
        e = best(lambda each, n=n: numpy_env_rate(n, each), 1.5 * t)
        b = best(lambda each, n=n: numpy_rate(n, each), 1.5 * t)
        row(
            f"DrivelineVectorEnv N={n}, both cores",
            f"{v / 1e6:.2f} M steps/s",
            "≥ 10 M",
            f"NumPy env-step {e / 1e6:.3f} M, NumPy plant only {b / 1e6:.3f} M",
            v >= 1e7,
        )
        # The like-for-like ratio: an env-step's work on both sides (no target: the former
        # ≥ 100× against the plant alone is retired).
        row(
            f"… vs NumPy env-step (plant, 1 kHz reward samples, observation), N={n}",
            f"{v / e:.0f}×",
            "—",
            "same run",
            None,
        )
        row(f"… vs NumPy RK4 plant only (context), N={n}", f"{v / b:.0f}×", "—", "same run", None)
    noop = best(lambda each: vector_rate(4096, each, noop_model=True), 1.5 * t)
    row(
        "framework overhead (noop_model), N=4096",
        f"{1e9 / noop:.1f} ns/step",
        "≤ 50 ns",
        f"{noop / 1e6:.1f} M steps/s",
        1e9 / noop <= 50,
    )
    for n in (16, 64, 1024, 4096):
        # Best of interleaved runs each: the ratio of two noisy rates is noisier still. Below the
        # engine's parallel threshold both run the same code on the calling thread, so their ratio
        # is pure noise: more, shorter runs there.
        reps, each = (3, t / 2) if n >= 1024 else (11, t / 4)
        runs = [(vector_rate(n, each, threads=1), vector_rate(n, each, threads=2)) for _ in range(reps)]
        one, two = max(r[0] for r in runs), max(r[1] for r in runs)
        target = "≥ 1.8×" if n >= 1024 else "no loss (≥ 0.95×)"
        ok = two / one >= (1.8 if n >= 1024 else 0.95)
        row(f"thread scaling 1 → 2, N={n}", f"{two / one:.2f}×", target, f"1 thread {one / 1e6:.2f} M/s", ok)
    ceiling = machine_scaling(100_000 if a.smoke else 6_000_000)
    row(
        "machine ceiling: 2 compute-bound processes vs 1 (scalar loop, no memory traffic)",
        f"{ceiling:.2f}×",
        "—",
        "what any 2-thread figure can reach here",
        None,
    )
    # A sampling planner (driveline_agents.bound): 32 instances forked into 64 lanes each, 50-step
    # rollouts; interleaved runs, the best of each.
    runs = [(rollout_rate(32, 64, 50, t / 2, True), rollout_rate(32, 64, 50, t / 2, False)) for _ in range(3)]
    forked, plain = max(r[0] for r in runs), max(r[1] for r in runs)
    row(
        "fork + rollout vs plain stepping, 32 × 64 lanes, 50-step rollouts",
        f"{forked / plain:.0%}",
        "≥ 50 %",
        f"fork + rollout {forked / 1e6:.2f} M steps/s, plain {plain / 1e6:.2f} M",
        forked / plain >= 0.5,
    )
    single = gym.make("driveline_env/TipIn-v0")
    single.reset(seed=0)
    acts = random_actions(1)

    def single_step(k: int) -> None:
        _, _, term, trunc, _ = single.step(acts[k % 32, 0])
        if term or trunc:
            single.reset()

    s = rate(single_step, 1, t)
    single.close()
    py = gym.vector.SyncVectorEnv([PyTipInEnv] * 16)
    py.reset(seed=0)
    pacts = random_actions(16)
    p = rate(lambda k: py.step(pacts[k % 32]), 16, t)
    py.close()
    row(
        "single env, gymnasium.make + default wrappers",
        f"{s / 1e3:.0f} k steps/s",
        "≥ 100 k",
        f"Python gym ×16 Sync {p:,.0f}/s",
        s >= 1e5,
    )
    vec = best(lambda each: vector_rate(1024, each), 1.5 * t)
    row("DrivelineVectorEnv N=1024 vs Python gym env ×16 in SyncVectorEnv", f"{vec / p:,.0f}×", "—", "same run", None)
    comp = best(lambda each: vector_rate(1024, each, compensator=True), 1.5 * t)
    row(
        "compensator on vs off, N=1024",
        f"{comp / vec:.0%}",
        "≥ 30 %",
        f"on {comp / 1e6:.2f} M/s, off {vec / 1e6:.2f} M/s",
        comp / vec >= 0.3,
    )
    g = grpc_figures(t)
    ratio = g["stream_1024"] / g["inproc_1024"]
    row(
        "gRPC StepStream N=1024 vs in-process",
        f"{ratio:.1%}",  # a decimal: "50%" that reads not met helps no one
        "≥ 50 %",
        f"in-process {g['inproc_1024'] / 1e6:.2f} M/s; server --io-threads 2: "
        f"{g['stream_1024_io2'] / g['inproc_1024']:.1%}; no info columns (info_fields=[]): "
        f"{g['stream_1024_noinfo'] / g['inproc_1024']:.1%}",
        ratio >= 0.5,
    )
    if "rtt_1_us_rust" in g:
        row(
            "gRPC N=1 median round trip (Rust tonic client, examples/client.rs)",
            f"{g['rtt_1_us_rust']:.0f} µs",
            "≤ 100 µs",
            "loopback, 500 steps",
            g["rtt_1_us_rust"] <= 100,
        )
    row(
        "gRPC N=1 median round trip (Python package: backend grpc://, native StepStream client)",
        f"{g['rtt_1_us']:.0f} µs",
        "≤ 100 µs",
        f"loopback; unary Step through grpcio (?stream=0) {g['rtt_1_us_grpcio']:.0f} µs",
        g["rtt_1_us"] <= 100,
    )
    n_mem = 10_000 if a.smoke else 100_000 if a.quick else 1_000_000
    per = memory_per_instance(n_mem)
    row(
        f"memory per instance (RSS growth, N={n_mem:,}, incl. step outputs)",
        f"{per:.0f} B",
        "1 M in ≤ 1 GiB",
        f"1 M → {per * 1e6 / 2**30:.2f} GiB",
        per * 1e6 <= 2**30,
    )
    steps, n_steps = (1_024, 16) if a.smoke else (20_000, 256) if a.quick else (200_000, 256)
    for fields, label in ((None, "all info fields"), ((), "info_fields=()")):
        frac, wall = ppo_env_fraction(steps, fields, n_steps)
        row(
            f"PPO {steps // 1000} k steps, 64 envs ({label}): time inside the env",
            f"{frac:.1%}",
            "≤ 5 %",
            f"PPO wall {wall:.1f} s",
            frac <= 0.05,
        )

    machine = f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    lines = [
        "# Performance",
        "",
        f"`make bench-perf` ({'--smoke, ' if a.smoke else '--quick, ' if a.quick else ''}{machine}; "
        f"{time.strftime('%Y-%m-%d')}).",
        "",
        "| figure | value | target | baseline / context (same run) | met |",
        "|---|---|---|---|---|",
    ]
    for fig, val, tgt, base, met in rows:
        lines.append(f"| {fig} | {val} | {tgt} | {base} | {'—' if met is None else ('yes' if met else 'no')} |")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines) + "\n")
    (a.out.with_suffix(".json")).write_text(
        json.dumps(
            [dict(zip(("figure", "value", "target", "baseline", "met"), r, strict=False)) for r in rows], indent=1
        )
        + "\n"
    )
    print(f"\nwrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
