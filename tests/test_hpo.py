"""``python -m driveline_agents.hpo`` through its real entry point at a tiny budget: the search
records every trial and its budget, and its best trial is an RL Zoo entry the trainer reads."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from driveline_agents import zoo
from driveline_agents.train import check_hp

ROOT = Path(__file__).resolve().parents[1]


def test_search_writes_a_zoo_entry_through_the_command(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "driveline_agents.hpo", "--algo", "sac", "--task", "TipIn-v0", "--trials", "2",
           "--timesteps", "200", "--out", str(tmp_path)]  # fmt: skip
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "budget: 2 trials × 200 steps" in p.stdout
    result = json.loads((tmp_path / "sac_TipIn-v0.json").read_text())
    assert result["budget"]["trials"] == 2 and result["budget"]["timesteps_per_trial"] == 200
    assert len(result["trials"]) == 2 and result["best"]["trial"] in (0, 1)
    best = next(t for t in result["trials"] if t["number"] == result["best"]["trial"])
    assert best["state"] == "COMPLETE" and best["value"] == result["best"]["value"]
    entries = zoo.read(tmp_path / "sac_TipIn-v0.yml")
    entry = zoo.parse("sac", "driveline_env/TipIn-v0", entries["driveline_env/TipIn-v0"])
    check_hp("sac", entry.hp)
    assert entry.residual in (50.0, 100.0, 200.0, 400.0) and entry.n_timesteps >= 200


def test_a_task_without_an_entry_is_a_clear_error() -> None:
    import pytest

    from driveline_agents import hpo

    with pytest.raises(SystemExit, match="ppo.yml has no entry 'driveline_env/Nope-v0'"):
        hpo.main(["--task", "Nope-v0", "--trials", "1", "--timesteps", "10"])
