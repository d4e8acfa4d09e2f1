"""gRPC over loopback against the in-process engine, from one run.

    .venv/bin/python py_env/benchmarks/bench_grpc.py [--quick] [--binary target/release/driveline]

Starts ``driveline serve`` on 127.0.0.1 and a free port, then for N = 1, 64, 1024, 4096 times
TipIn-v0 batch steps (random actions) through the in-process ``BatchEnv``, unary ``Step`` and the
``StepStream`` stream, and prints env-steps/s with the median and 99th-percentile round trip.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from driveline_env import _core
from driveline_env.remote import RemoteBatch

ROOT = Path(__file__).resolve().parents[2]


def timed(step, n: int, min_time: float) -> tuple[float, float, float]:
    """(env-steps/s, median ms, p99 ms) of calling step(k)."""
    step(0)
    lat, start, k = [], time.perf_counter(), 0
    while time.perf_counter() - start < min_time or k < 20:
        t0 = time.perf_counter()
        step(k)
        lat.append(time.perf_counter() - t0)
        k += 1
    lat = np.array(lat) * 1e3
    return n * k / lat.sum() * 1e3, float(np.median(lat)), float(np.percentile(lat, 99))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--binary", default=str(ROOT / "target" / "release" / "driveline"))
    ap.add_argument("--sizes", type=int, nargs="*", default=[1, 64, 1024, 4096])
    args = ap.parse_args()
    t_min = 0.5 if args.quick else 2.0
    server = subprocess.Popen([args.binary, "serve", "--listen", "127.0.0.1:0"], stdout=subprocess.PIPE, text=True)
    address = server.stdout.readline().strip().rsplit(" ", 1)[-1]
    print(f"server {address}; one client, lock-step; latency = client-side round trip of one batch step")
    print()
    print("| N | path | env-steps/s | median RTT [ms] | p99 RTT [ms] | vs in-process |")
    print("|---|---|---|---|---|---|")
    try:
        for n in args.sizes:
            acts = np.random.default_rng(0).uniform(-1, 1, (64, n)).astype(np.float32)
            local = _core.BatchEnv("TipIn-v0", n, 0, "{}", None)
            local.reset(None, None)
            base = timed(lambda k, b=local, a=acts: b.step(a[k % 64]), n, t_min)
            rows = [("in-process", base)]
            for name, stream in (("gRPC Step", False), ("gRPC StepStream", True)):
                remote = RemoteBatch(address, "TipIn-v0", n, {}, seed=0, stream=stream)
                remote.reset()
                rows.append((name, timed(lambda k, b=remote, a=acts: b.step(a[k % 64]), n, t_min)))
                remote.close()
            for name, (rate, med, p99) in rows:
                print(f"| {n} | {name} | {rate:,.0f} | {med:.3f} | {p99:.3f} | {rate / base[0]:.2f} |")
    finally:
        server.terminate()
        server.wait(timeout=10)
    return 0


if __name__ == "__main__":
    sys.exit(main())
