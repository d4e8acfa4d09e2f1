"""Ray (extra ``[ray]``): the benchmark's cells as Ray tasks on a local cluster give the serial
run's table exactly."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from driveline_agents import benchmark, ray_utils

ROOT = Path(__file__).resolve().parents[1]

#: A tiny PPO iteration: fragments of 32 steps, one epoch, and episodes of 0.2 s (20 steps, from
#: env_config) so that every instance ends one within the steps it samples.
TINY_PPO = {"rollout_fragment_length": 32, "minibatch_size": 128, "num_epochs": 1, "episode_seconds": 0.2}

ray = pytest.importorskip("ray", reason="the [ray] extra is not installed")


def test_ray_benchmark_equals_the_serial_one(tmp_path: Path) -> None:
    tasks, names = ["TipIn-v0", "SpeedTrackingRobust-v0"], ["PassThrough", "PID", "ppo_tipin"]
    # Two seed blocks per cell: the (cell, block) tasks come back from Ray in any order.
    serial = benchmark.run(tasks, names, episodes=2, backend=None, progress=False, seeds=2)
    parallel = benchmark.run(tasks, names, episodes=2, backend=None, progress=False, ray_address="local", seeds=2)
    assert not ray.is_initialized(), "the local cluster started for the run is stopped afterwards"
    key = [(r["controller"], r["task"], r["compensator"]) for r in serial]
    assert key == [(r["controller"], r["task"], r["compensator"]) for r in parallel]
    assert len(key) == 2 * 2 * 2 + 1  # PassThrough and PID × 2 tasks × ±compensator; PPO: TipIn, off only
    for a, b in zip(serial, parallel, strict=True):
        # Through JSON: exact float reprs, and NaN (a metric a case does not define) equals NaN.
        keys = ("mean", "std", "named", "block_reward")
        same = [json.dumps(x[k], sort_keys=True) for x in (a, b) for k in keys]
        assert same[:4] == same[4:], (a["controller"], a["task"], a["compensator"])
    benchmark.write(serial, tmp_path / "serial")
    benchmark.write(parallel, tmp_path / "ray")
    assert (tmp_path / "serial" / "benchmark.md").read_text() == (tmp_path / "ray" / "benchmark.md").read_text()


def test_one_rllib_ppo_iteration_on_the_rust_batch() -> None:
    pytest.importorskip("ray.rllib", reason="the [rllib] extra is not installed")
    from driveline_agents import rllib

    # One EnvRunner stepping one batch of 8 instances through the vector entry point.
    cfg = rllib.ppo_config("TipIn-v0", env_runners=1, envs_per_runner=8, **TINY_PPO)
    rows = rllib.train(cfg, iterations=1, log=False)
    assert len(rows) == 1
    assert rows[0]["env_steps"] >= 256
    assert rows[0]["episode_return_mean"] < 0  # episodes completed, rewards are penalties


def test_tiny_tune_sweep_equals_the_serial_one(tmp_path: Path) -> None:
    pytest.importorskip("ray.tune", reason="the [rllib] extra (ray[tune]) is not installed")
    from driveline_agents import sweep

    trials = sweep.grid("TipIn-v0", ["ppo"], [0], [False, True], {"learning_rate": [3e-4, 1e-3]}, {"n_steps": 32})
    kw = {"n_envs": 8, "eval_episodes": 2, "report_freq": 64, "progress": False}
    serial = sweep.sweep("TipIn-v0", trials, 256, tmp_path / "serial", **kw)
    tuned = sweep.sweep("TipIn-v0", trials, 256, tmp_path / "tune", ray_address="local", **kw)
    assert not ray.is_initialized()
    assert [c["name"] for c in tuned] == [t["name"] for t in trials]
    for a, b in zip(serial, tuned, strict=True):
        assert json.dumps(a["evaluation"]) == json.dumps(b["evaluation"]), a["name"]
        assert a["hyperparameters"] == b["hyperparameters"] and a["options"] == b["options"]
    assert len({c["evaluation"]["reward"] for c in tuned}) == 4  # every grid point trained its own agent
    # Each Tune trial reported its progress (256 steps / every 64) before the final evaluation.
    for t, card in zip(trials, tuned, strict=True):
        path = tmp_path / "tune" / "tune" / "sweep" / t["name"] / "result.json"
        rows = [json.loads(line) for line in path.read_text().splitlines()]
        progress = [r for r in rows if "reward_per_step" in r]
        assert len(progress) >= 3 and all(r["reward_per_step"] < 0 for r in progress)
        assert rows[-1]["reward"] == card["evaluation"]["reward"]
    assert (tmp_path / "tune" / "sweep.md").read_text() == (tmp_path / "serial" / "sweep.md").read_text()


def test_rllib_env_runners_each_on_their_own_server(make_server) -> None:
    pytest.importorskip("ray.rllib", reason="the [rllib] extra is not installed")
    from driveline_agents import rllib
    from driveline_agents.rllib_runner import backend_for
    from driveline_env._proto import driveline_pb2 as pb

    assert [backend_for(["a", "b"], k) for k in range(5)] == ["a", "a", "b", "a", "b"]
    with pytest.raises(ValueError, match="not both"):
        rllib.ppo_config("TipIn-v0", backends=["grpc://x:1"], backend="grpc://y:1")
    with pytest.raises(ValueError, match="empty list"):
        rllib.ppo_config("TipIn-v0", backends=[])
    servers = [make_server("--idle-timeout", "60"), make_server("--idle-timeout", "60")]
    backends = [f"grpc://{s.address}" for s in servers]
    cfg = rllib.ppo_config("TipIn-v0", env_runners=2, envs_per_runner=4, backends=backends, **TINY_PPO)
    ray_utils.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        algo = cfg.build_algo()
        try:
            # Each runner's batch of 4 lives on its own server.
            assert [s.stub.ListBatches(pb.ListBatchesRequest()).total_envs for s in servers] == [4, 4]
            r = algo.train()
            assert r["env_runners"]["num_env_steps_sampled"] >= 2 * 4 * 32
            assert r["env_runners"]["episode_return_mean"] < 0
        finally:
            algo.stop()
    finally:
        ray.shutdown()


def test_local_start_is_retried_when_ray_misses_a_startup_wait(monkeypatch) -> None:
    # Ray's fixed 30 s startup waits cannot be provoked on purpose: the retries are checked
    # against ray.init raising that error (then anything else is passed on).
    calls = []
    timeout = "The current node timed out during startup. This could happen ..."
    failures = [Exception(timeout), None]

    def flaky_init(**kwargs):
        calls.append(kwargs)
        failure = failures.pop(0) if failures else RuntimeError("another failure")
        if failure is not None:
            raise failure

    monkeypatch.setattr(ray, "init", flaky_init)
    monkeypatch.setattr(ray, "shutdown", lambda: calls.append("shutdown"))
    monkeypatch.setattr(ray_utils.time, "sleep", lambda s: calls.append(f"sleep {s:g}"))
    ray_utils.init(num_cpus=1)
    assert calls == [{"num_cpus": 1}, "shutdown", "sleep 5", {"num_cpus": 1}]
    # The GCS server's port-file wait is retried the same way (seen in CI), and twice in a row.
    calls.clear()
    failures[:] = [
        RuntimeError("Timed out waiting for file /tmp/ray/session_x/gcs_server_port_y"),
        Exception(timeout),
        None,
    ]
    ray_utils.init(num_cpus=1)
    assert calls == [{"num_cpus": 1}, "shutdown", "sleep 5", {"num_cpus": 1}, "shutdown", "sleep 10", {"num_cpus": 1}]
    # A third miss is raised, as is any other failure at once.
    calls.clear()
    failures[:] = [Exception(timeout)] * 3
    with pytest.raises(Exception, match="timed out during startup"):
        ray_utils.init(num_cpus=1)
    assert len([c for c in calls if isinstance(c, dict)]) == 3
    calls.clear()
    with pytest.raises(RuntimeError, match="another failure"):
        ray_utils.init(num_cpus=1)
    assert calls == [{"num_cpus": 1}]


def _command(tmp_path: Path, module: str, *args: str) -> subprocess.CompletedProcess:
    """``python -m driveline_agents.MODULE ARGS`` as a user runs it (the module is ``__main__``)."""
    cmd = [sys.executable, "-m", f"driveline_agents.{module}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)


def test_ray_commands_run_through_their_entry_points(tmp_path: Path) -> None:
    # Run as __main__, the benchmark's remote cells once referred to __main__'s helpers, which a
    # Ray worker cannot resolve; importing the module (as the tests above do) hid it.
    p = _command(tmp_path, "benchmark", "--ray", "--tasks", "TipIn-v0", "--controllers", "PassThrough", "PID",
                 "--episodes", "2", "--no-bound", "--no-progress", "--out", str(tmp_path / "bench"))  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    rows = json.loads((tmp_path / "bench" / "benchmark.json").read_text())["rows"]
    assert {(r["controller"], r["compensator"]) for r in rows} == {
        (c, x) for c in ("PassThrough", "PID") for x in (0, 1)
    }
    p = _command(tmp_path, "train", "--ray", "--ray-workers", "2", "--seed", "0", "1", "--timesteps", "256",
                 "--n-envs", "8", "--eval-episodes", "2", "--hp", "n_steps=32",
                 "--out", str(tmp_path / "sweep"))  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    rows = json.loads((tmp_path / "sweep" / "sweep.json").read_text())
    assert [r["name"] for r in rows] == ["ppo_tipin_s0", "ppo_tipin_s1"]
