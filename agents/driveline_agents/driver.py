"""The SpeedTracking driver model's loop, analysed over the robust family: why v1's driver has the
gain and pedal it has, and why v0's is unstable for part of the family.

The driver closes a loop around the plant: measured vehicle speed → ``gain`` → pedal
``ωn²/(s² + 2ζωn s + ωn²)`` (v1; none in v0) → engine torque (after the task's delay and actuator
lag) → vehicle speed. Its frequency response is taken over the linear twin of every plant of the
robust parameter grid (``ident.parametric_templates``, 3 levels of each factor; the backlash gap has
no stiffness in the linear twin, its effect is checked in the time domain), with the sampled loop's
delay (1.5 control periods: the driver acts one period after it measures, plus half a hold, which
over-counts the pedal's ZOH sample) plus the task's ``delay_steps`` periods and its lag. Gain and
phase margins are the worst over the family; the noise row is the demand's RMS caused by the
measured speed's sensor noise.

``python -m driveline_agents.driver [--out results]`` prints and writes ``driver_margins.md`` and
``.json``: the margins of the registered drivers (the task spec's ``driver``) and a scan of the
gain for v1's pedal; the driver's constants live in the Rust task specification, not here.
"""

from __future__ import annotations

import argparse
import functools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg

from driveline_agents import cli
from driveline_env import ident, task_spec_dict

#: The requirement v1's gain was chosen by: the largest gain (steps of 10 N·m per m/s) whose worst
#: margins over the robust family, delay and lag included, are at least these. Beyond the textbook
#: 6 dB / 45°: the lash and the nonlinear clutch spread the plant beyond its linear twin.
REQUIRED_GAIN_MARGIN_DB = 9.0
REQUIRED_PHASE_MARGIN_DEG = 60.0
#: Frequencies of the margin sweep [rad/s].
SWEEP = np.geomspace(0.05, 300.0, 6000)


@dataclass(frozen=True)
class Margins:
    """Worst margins of a driver loop over a plant family."""

    gain_margin_db: float
    phase_margin_deg: float
    crossover_min: float
    crossover_max: float
    demand_noise_rms: float

    @property
    def stable(self) -> bool:
        return self.gain_margin_db > 0 and self.phase_margin_deg > 0

    def meets(self, gm_db: float = REQUIRED_GAIN_MARGIN_DB, pm_deg: float = REQUIRED_PHASE_MARGIN_DEG) -> bool:
        return self.gain_margin_db >= gm_db and self.phase_margin_deg >= pm_deg

    def as_dict(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in self.__dataclass_fields__}


@functools.lru_cache(maxsize=4)
def family_responses(levels: int = 3) -> np.ndarray:
    """Engine torque → vehicle speed of the linear twin over the robust grid at the ``SWEEP``
    frequencies: (plants, freqs). Cached (read-only)."""
    out = ident.parametric_templates(SWEEP, levels=levels, output="vehicle_speed")
    out.setflags(write=False)
    return out


def _pedal_response(driver: dict[str, Any], w: np.ndarray) -> np.ndarray:
    pedal = driver.get("pedal")
    if not pedal:
        return np.ones_like(w, dtype=complex)
    z, wn = float(pedal["zeta"]), float(pedal["omega_n"])
    s = 1j * w
    return wn**2 / (s**2 + 2 * z * wn * s + wn**2)


def _demand_noise(driver: dict[str, Any], speed_noise: float, period: float) -> float:
    """RMS of the demand from white speed noise of std ``speed_noise`` sampled every ``period``."""
    pedal = driver.get("pedal")
    if not pedal:
        return float(driver["gain"]) * speed_noise
    z, wn = float(pedal["zeta"]), float(pedal["omega_n"])
    a = np.array([[0.0, 1.0, 0.0], [-(wn**2), -2 * z * wn, wn**2], [0.0, 0.0, 0.0]])
    e = scipy.linalg.expm(a * period)
    phi, gam = e[:2, :2], e[:2, 2]
    # Stationary variance of x_{k+1} = Φ x_k + Γ u_k for white u of variance (gain·σ)².
    q = np.outer(gam, gam) * (float(driver["gain"]) * speed_noise) ** 2
    p = scipy.linalg.solve_discrete_lyapunov(phi, q)
    return float(np.sqrt(p[0, 0]))


def margins(
    driver: dict[str, Any],
    responses: np.ndarray,
    period: float = 0.01,
    delay_steps: int = 0,
    lag_tau: float = 0.0,
    speed_noise: float = 0.0,
) -> Margins:
    """Worst gain and phase margins of ``driver`` (the spec's ``driver`` dict: ``gain``, ``pedal``)
    over ``responses`` (torque → vehicle speed at the ``SWEEP`` frequencies, (plants, freqs)), with
    the loop's delay and lag."""
    w = SWEEP
    s = 1j * w
    tail = _pedal_response(driver, w) * np.exp(-s * period * (1.5 + delay_steps)) / (lag_tau * s + 1.0)
    loops = float(driver["gain"]) * tail * responses
    gms, pms, wcs = [], [], []
    for loop in loops:
        mag = np.abs(loop)
        ph = np.rad2deg(np.unwrap(np.angle(loop)))
        cross = np.flatnonzero(np.diff(np.sign(mag - 1.0)))
        pms.append(min(((180.0 + ph[k]) % 360.0 for k in cross), default=180.0))
        wcs.extend(w[k] for k in cross)
        # Phase crossings of −180° (mod 360°): the gain margin is the smallest there.
        wrapped = ph % 360.0 - 180.0  # zero where the phase is −180° (mod 360°)
        pc = np.flatnonzero((np.abs(np.diff(wrapped)) < 180.0) & (np.diff(np.sign(wrapped)) != 0))
        gms.append(min((-20 * np.log10(mag[k]) for k in pc), default=np.inf))
    noise = _demand_noise(driver, speed_noise, period)
    wc = (min(wcs), max(wcs)) if wcs else (0.0, 0.0)
    return Margins(float(min(gms)), float(min(pms)), float(wc[0]), float(wc[1]), noise)


def _robust_loop(task: str) -> tuple[float, int, float, float]:
    """(control period, delay periods, lag [s], vehicle-speed noise std [m/s]) of the robust
    variant of ``task``."""
    robust = task_spec_dict(task.replace("SpeedTracking-", "SpeedTrackingRobust-"))
    cfg = robust["config"]
    return (
        float(robust["control_period"]),
        int(cfg["delay_steps"]),
        float(cfg["lag_tau"]),
        float(cfg["noise"]["vehicle_speed"]),
    )


def task_margins(task: str, responses: np.ndarray | None = None, gain: float | None = None) -> Margins:
    """The margins of ``task``'s registered driver (or of its pedal with ``gain``) over the robust
    family, with the robust variant's delay, lag and speed noise."""
    driver = task_spec_dict(task).get("driver")
    if driver is None:
        raise ValueError(f"{task} has no driver model (only the SpeedTracking tasks do)")
    if gain is not None:
        driver = {**driver, "gain": float(gain)}
    responses = family_responses() if responses is None else responses
    return margins(driver, responses, *_robust_loop(task))


def gain_scan(task: str = "SpeedTracking-v1", gains: Any = range(40, 161, 10)) -> list[dict[str, Any]]:
    """Margins of ``task``'s driver pedal with each of ``gains`` over the robust family."""
    responses = family_responses()
    rows = []
    for g in gains:
        m = task_margins(task, responses, gain=g)
        rows.append({"gain": float(g), **m.as_dict(), "meets": m.meets()})
    return rows


def report(out: Path | None = None) -> str:
    """The markdown report (and, with ``out``, ``driver_margins.md`` and ``.json`` in it)."""
    responses = family_responses()
    tasks = {t: task_margins(t, responses) for t in ("SpeedTracking-v0", "SpeedTracking-v1")}
    scan = gain_scan()
    lines = [
        "# The SpeedTracking driver's loop over the robust family\n",
        "Worst margins over the linear twin of the robust parameter grid (3 levels of Jeq, Ks, Cs, M2cl), "
        "with the robust variant's one-period delay and 50 ms lag in the loop; demand noise: the demand's RMS "
        "from the robust task's vehicle-speed noise. `python -m driveline_agents.driver`.\n",
        "| driver | gain [N·m per m/s] | pedal (ζ, ωn) | gain margin [dB] | phase margin [°] | crossover [rad/s] "
        "| demand noise RMS [N·m] |",
        "|---|---|---|---|---|---|---|",
    ]
    for t, m in tasks.items():
        d = task_spec_dict(t)["driver"]
        p = d["pedal"]
        pedal = "none" if not p else f"{p['zeta']:g}, {p['omega_n']:g} rad/s"
        lines.append(
            f"| {t} | {d['gain']:g} | {pedal} | {m.gain_margin_db:.2f} | {m.phase_margin_deg:.1f} | "
            f"{m.crossover_min:.2f}–{m.crossover_max:.2f} | {m.demand_noise_rms:.3f} |"
        )
    lines += [
        f"\nGain scan with v1's pedal; required: gain margin ≥ {REQUIRED_GAIN_MARGIN_DB:g} dB and phase margin ≥ "
        f"{REQUIRED_PHASE_MARGIN_DEG:g}° (v1 takes the largest gain that meets both).\n",
        "| gain | gain margin [dB] | phase margin [°] | crossover [rad/s] | meets |",
        "|---|---|---|---|---|",
    ]
    for r in scan:
        lines.append(
            f"| {r['gain']:g} | {r['gain_margin_db']:.2f} | {r['phase_margin_deg']:.1f} | "
            f"{r['crossover_min']:.2f}–{r['crossover_max']:.2f} | {'yes' if r['meets'] else 'no'} |"
        )
    text = "\n".join(lines) + "\n"
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "driver_margins.md").write_text(text)
        data = {"tasks": {t: m.as_dict() for t, m in tasks.items()}, "scan": scan}
        (out / "driver_margins.json").write_text(json.dumps(data, indent=1) + "\n")
    return text


def chosen_gain(scan: list[dict[str, Any]]) -> float:
    """The largest scanned gain that meets the requirement."""
    ok = [r["gain"] for r in scan if r["meets"]]
    if not ok:
        raise ValueError("no scanned gain meets the margins")
    return max(ok)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m driveline_agents.driver", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="write driver_margins.md and .json here")
    a = ap.parse_args(argv)
    print(report(a.out), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "python -m driveline_agents.driver"))
