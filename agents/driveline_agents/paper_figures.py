"""Draw the paper's Figs. 3-5 and the compensator traces from the CSVs that ``driveline paper``
and ``driveline compensator`` write.

Usage: ``python -m driveline_agents.paper_figures [RESULTS_DIR]`` (default ``results``). For each
``paper_fig{N}_{TE}nm.csv`` it writes ``paper_fig{N}_{TE}nm.png``: vehicle acceleration with and
without the clutch and backlash nonlinearities, as in the paper, plus the rigid driveline's
acceleration for reference; for each ``compensator_*.csv`` a PNG of the linear twin, the nonlinear
plant and the nonlinear plant behind the compensator, with the torques. Plotting only: every number
comes from the Rust simulation.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

FIGURE_NAME = re.compile(r"paper_fig(\d+)_(\d+(?:\.\d+)?)nm\.csv$")
#: Upper limit of each paper figure's acceleration axis [m/s^2], keyed by figure number.
PAPER_AXIS_MAX = {3: 2.5, 4: 4.0, 5: 14.0}


def load(path: Path) -> dict[str, np.ndarray]:
    """Columns of a figure CSV by name."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name], dtype=float) for name in data.dtype.names}


def plot_figure(csv: Path) -> Path:
    """Draw one figure next to its CSV and return the PNG's path."""
    match = FIGURE_NAME.search(csv.name)
    if match is None:
        raise ValueError(f"{csv}: not a paper figure CSV (expected paper_fig<N>_<TE>nm.csv)")
    figure, torque = int(match.group(1)), float(match.group(2))
    cols = load(csv)
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    ax.plot(cols["t"], cols["accel_linear"], label="without lash and clutch nonlinearities")
    ax.plot(cols["t"], cols["accel_nonlinear"], label="with lash and clutch nonlinearities")
    ax.plot(cols["t"], cols["accel_rigid"], "k:", lw=1, label="rigid driveline")
    ax.set_xlabel("Time [s]")
    ax.set_ylabel("Wheel (vehicle) acceleration [m/s$^2$]")
    ax.set_title(f"Fig. {figure}: step tip-in Te = {torque:g} N·m from rest")
    top = PAPER_AXIS_MAX.get(figure)
    if top is not None:
        ax.axhline(top, color="0.6", lw=0.8, ls="--", label=f"paper's axis limit ({top:g} m/s$^2$)")
    ax.set_xlim(cols["t"][0], cols["t"][-1])
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    out = csv.with_suffix(".png")
    fig.savefig(out)
    plt.close(fig)
    return out


def plot_compensator(csv: Path) -> Path:
    """Accelerations (linear twin, nonlinear plant, compensated plant) and torques of one case."""
    cols = load(csv)
    fig, (ax, tq) = plt.subplots(2, 1, figsize=(7, 5.6), dpi=110, sharex=True, height_ratios=[3, 2])
    ax.plot(cols["t"], cols["accel_linear"], "k", lw=1.2, label="linear twin (the target)")
    ax.plot(cols["t"], cols["accel_nonlinear"], label="nonlinear plant")
    ax.plot(cols["t"], cols["accel_compensated"], label="nonlinear plant + inverse compensator")
    ax.set_ylabel("Vehicle acceleration [m/s$^2$]")
    ax.set_title(f"Inverse-simulation compensator: {csv.stem.removeprefix('compensator_')}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    tq.plot(cols["t"], cols["command"], "k", lw=1, label="command")
    tq.plot(cols["t"], cols["te_compensated"], lw=1, label="engine torque from the compensator")
    tq.set_xlabel("Time [s]")
    tq.set_ylabel("Torque [N·m]")
    tq.grid(alpha=0.3)
    tq.legend(fontsize=8)
    tq.set_xlim(cols["t"][0], cols["t"][-1])
    fig.tight_layout()
    out = csv.with_suffix(".png")
    fig.savefig(out)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m driveline_agents.paper_figures", description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="?", type=Path, default=Path("results"), help="the CSVs' folder")
    results = ap.parse_args(argv).results
    csvs = sorted(p for p in results.glob("paper_fig*_*nm.csv") if FIGURE_NAME.search(p.name))
    if not csvs:
        print(f"error: no paper_fig*_*nm.csv in {results} (run `driveline paper --out {results}`)", file=sys.stderr)
        return 2
    for csv in csvs:
        print(f"wrote {plot_figure(csv)}")
    for csv in sorted(results.glob("compensator_*.csv")):
        print(f"wrote {plot_compensator(csv)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
