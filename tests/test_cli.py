"""The agents' command lines refuse bad arguments with ``error: ...`` and exit status 2: no
traceback, and no run that trains for no steps (``--timesteps -5`` trained 0 steps and saved the
model)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from driveline_agents.train import check_hp


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "--timesteps", "-5"], "argument --timesteps: must be at least 1, got -5"),
        (["train", "--n-envs", "0"], "argument --n-envs: must be at least 1, got 0"),
        (["train", "--seed", "1", "x"], "argument --seed: expected an integer, got 'x'"),
        (["train", "--residual", "nan"], "argument --residual: must be a finite number of at least 0.0, got nan"),
        (["train", "--timesteps", "64", "--hp", "nope=1"], "unknown ppo hyper-parameter(s) ['nope']; known: "),
        (["benchmark", "--episodes", "0"], "argument --episodes: must be at least 1, got 0"),
        (["benchmark", "--tasks", "Nope-v0", "--no-progress"], "unknown task `Nope-v0`"),
        (["evaluate", "--envs", "-3"], "argument --envs: must be at least 1, got -3"),
        (["tune", "--envs", "0"], "argument --envs: must be at least 1, got 0"),
        (["qft", "design", "--starts", "0"], "argument --starts: must be at least 1, got 0"),
    ],
)
def test_bad_arguments_are_usage_errors(args: list[str], message: str, tmp_path) -> None:
    cmd = [sys.executable, "-m", f"driveline_agents.{args[0]}", *args[1:]]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2, p.stderr
    assert f"python -m driveline_agents.{args[0]}" in p.stderr and "error: " in p.stderr
    assert message in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert not any(tmp_path.iterdir())  # nothing written


def test_hyper_parameters_are_checked_against_the_algorithm() -> None:
    check_hp("sac", {"learning_starts": 10, "buffer_size": 100})
    with pytest.raises(ValueError, match=r"unknown td3 hyper-parameter\(s\) \['n_epochs'\]"):
        check_hp("td3", {"n_epochs": 10})
    with pytest.raises(ValueError, match="algo must be one of ppo, sac, td3"):
        check_hp("dqn", {})
