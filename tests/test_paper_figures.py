"""End to end: `driveline paper` writes the figure CSVs and table; the plotting module draws them."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from driveline_agents import paper_figures

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_paper(driveline_bin: Path, out: Path) -> str:
    done = subprocess.run([str(driveline_bin), "paper", "--out", str(out)], check=True, capture_output=True, text=True)
    return done.stdout


def test_figures_and_table_agree(driveline_bin: Path, tmp_path: Path) -> None:
    table = run_paper(driveline_bin, tmp_path)
    assert paper_figures.main([str(tmp_path)]) == 0
    rows = [line.split("|")[1:-1] for line in table.splitlines() if line.startswith("| ") and "Fig." not in line]
    assert len(rows) == 6
    for fig, torque in [(3, 50), (4, 100), (5, 400)]:
        png = tmp_path / f"paper_fig{fig}_{torque}nm.png"
        assert png.read_bytes()[:8] == PNG_MAGIC
        assert png.stat().st_size > 20_000
        cols = paper_figures.load(tmp_path / f"paper_fig{fig}_{torque}nm.csv")
        assert len(cols["t"]) == 5001
        for model in ("linear", "nonlinear"):
            row = next(r for r in rows if r[0].strip() == str(fig) and r[2].strip() == model)
            peak_in_table = float(row[3])
            accel = cols[f"accel_{model}"]
            # The first peak is the first local maximum above 10 % of the record's peak.
            above = np.abs(accel) >= 0.1 * np.abs(accel).max()
            local_max = (accel[1:-1] >= accel[:-2]) & (accel[1:-1] > accel[2:]) & above[1:-1]
            first = accel[1:-1][local_max][0]
            assert first == pytest.approx(peak_in_table, abs=1e-3)
            # The paper's figure axis bounds the peak, as in Figs. 3-5.
            assert peak_in_table < float(row[5])
        # Backlash raises the first peak, much more (relatively) for the light tip-in.
    peaks = {(int(r[0]), r[2].strip()): float(r[3]) for r in rows}
    rel = {fig: peaks[(fig, "nonlinear")] / peaks[(fig, "linear")] for fig in (3, 4, 5)}
    assert rel[3] > rel[4] > rel[5] > 1.0


def test_missing_results_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert paper_figures.main([str(tmp_path)]) == 2
    assert "driveline paper" in capsys.readouterr().err


def test_bad_file_name_is_rejected(tmp_path: Path) -> None:
    bad = tmp_path / "other.csv"
    bad.write_text("t,accel_linear\n0,0\n")
    with pytest.raises(ValueError, match="not a paper figure CSV"):
        paper_figures.plot_figure(bad)
