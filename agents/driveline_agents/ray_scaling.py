"""Scaling of the benchmark on Ray: the same reduced suite serially in-process, then as Ray tasks
on a local cluster of 1 and of 2 workers; prints cells per second, the speed-up over the serial
run and the efficiency (speed-up / workers), checks the tables are equal, and writes
``results/ray_scaling.md``.

``python -m driveline_agents.ray_scaling [--episodes 32] [--out results]`` (``make bench-ray``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

from driveline_agents import benchmark

TASKS = ["TipIn-v0", "TipInRobust-v0", "SpeedTracking-v0"]
CONTROLLERS = ["PassThrough", "PID", "LQG", "QFT"]


def _key(results: list[dict]) -> str:
    return json.dumps([{k: r[k] for k in ("controller", "task", "compensator", "mean", "std")} for r in results])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m driveline_agents.ray_scaling", description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=32)
    ap.add_argument("--out", type=Path, default=Path("results"))
    a = ap.parse_args(argv)
    runs = []
    reference = None
    for label, workers in [("in-process, serial", None), ("Ray, 1 worker", 1), ("Ray, 2 workers", 2)]:
        start = 0.0
        if workers is not None:
            import ray

            t = time.perf_counter()
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, configure_logging=False)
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
        "# Benchmark cells on Ray",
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
    text = "\n".join(lines) + "\n"
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "ray_scaling.md").write_text(text)
    print(text)
    return 0 if all(r[5] for r in runs) else 1


if __name__ == "__main__":
    raise SystemExit(main())
