"""The SpeedTracking driver model: v1's gain is the one its margin analysis picks over the robust
family, v0's loop has no margin there; the spec says which driver a task has, the same over gRPC."""

from __future__ import annotations

import subprocess
import sys

import pytest

from driveline_agents import driver
from driveline_env import DrivelineVectorEnv
from driveline_env.options import task_spec_dict


def test_v1_gain_is_the_analysis_choice_and_v0_has_no_margin() -> None:
    scan = driver.gain_scan()
    assert driver.chosen_gain(scan) == task_spec_dict("SpeedTracking-v1")["driver"]["gain"]
    responses = driver.family_responses()
    v1 = driver.task_margins("SpeedTracking-v1", responses)
    assert v1.meets() and v1.crossover_max < 3.0, v1
    v0 = driver.task_margins("SpeedTracking-v0", responses)
    assert not v0.meets() and v0.gain_margin_db < 1.0 and v0.phase_margin_deg < 5.0, v0


def test_driver_in_the_spec() -> None:
    assert task_spec_dict("TipIn-v0")["driver"] is None
    assert task_spec_dict("SpeedTracking-v0")["driver"] == {"gain": 100.0, "pedal": None, "preview": 0.0}
    v1 = task_spec_dict("SpeedTrackingRobust-v1")["driver"]
    assert v1["pedal"] == {"zeta": 1.0, "omega_n": 3.0} and v1["preview"] == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="no driver"):
        driver.task_margins("TipIn-v0")


def test_remote_spec_has_the_same_driver(server: str) -> None:
    for task in ("SpeedTracking-v1", "TipIn-v0"):
        local = DrivelineVectorEnv(task, 1)
        remote = DrivelineVectorEnv(task, 1, backend=f"grpc://{server}")
        assert remote.spec_dict["driver"] == local.spec_dict["driver"], task
        local.close()
        remote.close()


def test_cli_writes_the_margins(tmp_path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "driveline_agents.driver", "--out", str(tmp_path)], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert "SpeedTracking-v1" in done.stdout and (tmp_path / "driver_margins.json").exists()


def test_tasks_page_quotes_the_analysis() -> None:
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "tasks.md").read_text()
    responses = driver.family_responses()
    for task in ("SpeedTracking-v1", "SpeedTracking-v0"):
        m = driver.task_margins(task, responses)
        row = (
            f"{m.gain_margin_db:.2f} dB | {m.phase_margin_deg:.1f}° | {m.crossover_min:.2f}–{m.crossover_max:.2f} rad/s"
        )
        assert row.replace("-", "−") in text.replace("-", "−"), row
