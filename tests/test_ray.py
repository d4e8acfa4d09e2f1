"""Ray (extra ``[ray]``): the benchmark's cells as Ray tasks on a local cluster give the serial
run's table exactly."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from driveline_agents import benchmark

ray = pytest.importorskip("ray", reason="the [ray] extra is not installed")


def test_ray_benchmark_equals_the_serial_one(tmp_path: Path) -> None:
    tasks, names = ["TipIn-v0", "SpeedTrackingRobust-v0"], ["PassThrough", "PID", "ppo_tipin_s0"]
    serial = benchmark.run(tasks, names, episodes=2, backend=None, progress=False)
    parallel = benchmark.run(tasks, names, episodes=2, backend=None, progress=False, ray_address="local")
    assert not ray.is_initialized(), "the local cluster started for the run is stopped afterwards"
    key = [(r["controller"], r["task"], r["compensator"]) for r in serial]
    assert key == [(r["controller"], r["task"], r["compensator"]) for r in parallel]
    assert len(key) == 2 * 2 * 2 + 1  # PassThrough and PID × 2 tasks × ±compensator; PPO: TipIn, off only
    for a, b in zip(serial, parallel, strict=True):
        # Through JSON: exact float reprs, and NaN (a metric a case does not define) equals NaN.
        same = [json.dumps(x[k], sort_keys=True) for x in (a, b) for k in ("mean", "std", "named")]
        assert same[:3] == same[3:], (a["controller"], a["task"], a["compensator"])
    benchmark.write(serial, tmp_path / "serial")
    benchmark.write(parallel, tmp_path / "ray")
    assert (tmp_path / "serial" / "benchmark.md").read_text() == (tmp_path / "ray" / "benchmark.md").read_text()
