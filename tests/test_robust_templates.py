"""The template study over a robust family at a reduced size: the paper's shrinkage on its nominal
plant is reproduced, and over the family it is smaller (the result in results/templates_robust.md)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from driveline_agents import robust_templates


def test_shrinkage_holds_on_the_nominal_plant_and_weakens_over_the_family(tmp_path: Path) -> None:
    res = robust_templates.study("TipInRobust-v0", samples=2, freqs=(5.0, 12.0), levels=2)
    for r in res["rows"]:
        assert r["nominal_area_reduction_paper_pct"] > 90.0, r
        assert r["family_area_reduction_paper_pct"] < r["nominal_area_reduction_paper_pct"], r
        assert r["family_area_off"] > r["nominal_area_off"], r
    md, js = robust_templates.write(res, tmp_path)
    assert "| 5 |" in md.read_text() and js.exists()


def test_needs_a_randomised_task_and_the_cli_refuses_bad_counts() -> None:
    with pytest.raises(ValueError, match="randomises no parameter"):
        robust_templates.family_factors("TipIn-v0", 2)
    done = subprocess.run(
        [sys.executable, "-m", "driveline_agents.robust_templates", "--samples", "0"], capture_output=True, text=True
    )
    assert done.returncode == 2 and "at least 1" in done.stderr
