"""Baseline for the benchmarks only: the driveline equations (eqs. 1-11) in NumPy, vectorised over
a batch, integrated by classic RK4 at 0.2 ms (just under its 0.235 ms stability limit).

This is how one would write the model without the Rust core; the package itself never uses it.
`bench_env.py` checks it against the Rust simulation before timing it.
"""

from __future__ import annotations

import numpy as np

P = {
    "A": 3.0, "be": 0.05, "bt": 0.8, "beq": 5.6, "Ccl": 0.2, "Cs": 120.0, "Je": 0.3, "Jt": 0.01, "Jco": 0.01,
    "Jeq": 140.0, "Ks": 10000.0, "M1cl": 10.0, "M2cl": 527.12, "M1bl": 0.0001, "M2bl": 10000.0, "rw": 0.304,
    "tr": 13.873, "alpha_cl": 0.001, "alpha_bl": 0.0873, "rho": 1.2, "Cd": 0.35, "bco": 0.0,
}  # fmt: skip


def two_stage(d: np.ndarray, m1: float, m2: float, a: float) -> np.ndarray:
    return np.where(d > a, m2 * (d - a) + m1 * a, np.where(d < -a, m2 * (d + a) - m1 * a, m1 * d))


def derivative(x: np.ndarray, te: np.ndarray, p: dict = P) -> np.ndarray:
    """x: (7, N) twists then speeds, te: (N,) → dx/dt (7, N)."""
    cl, bl, sh, we, wt, wc, ww = x
    t_cl = p["Ccl"] * (we - wt) + two_stage(cl, p["M1cl"], p["M2cl"], p["alpha_cl"])
    t_ts = two_stage(bl, p["M1bl"], p["M2bl"], p["alpha_bl"])
    t_w = p["Cs"] * (wc - ww) + p["Ks"] * sh
    t_l = 0.5 * p["Cd"] * p["rho"] * p["A"] * p["rw"] ** 3 * ww * np.abs(ww)
    return np.stack(
        [
            we - wt,
            wt / p["tr"] - wc,
            wc - ww,
            (te - t_cl - p["be"] * we) / p["Je"],
            (t_cl - t_ts / p["tr"] - p["bt"] * wt) / p["Jt"],
            (t_ts - t_w - p["bco"] * wc) / p["Jco"],
            (t_w - t_l - p["beq"] * ww) / p["Jeq"],
        ]
    )


def rk4_step(x: np.ndarray, te: np.ndarray, h: float) -> np.ndarray:
    """One classical RK4 step of ``h`` seconds under the held torque ``te``."""
    k1 = derivative(x, te)
    k2 = derivative(x + 0.5 * h * k1, te)
    k3 = derivative(x + 0.5 * h * k2, te)
    k4 = derivative(x + h * k3, te)
    return x + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def accel(x: np.ndarray, p: dict = P) -> np.ndarray:
    return p["rw"] * derivative(x, np.zeros(x.shape[1]), p)[6]


class NumpyDriveline:
    """N instances; `step(te)` advances one control period with RK4 substeps of `h`."""

    def __init__(self, n: int, period: float = 0.01, h: float = 2e-4) -> None:
        self.x = np.zeros((7, n))
        self.substeps = round(period / h)
        self.h = period / self.substeps

    def step(self, te: np.ndarray) -> np.ndarray:
        x, h = self.x, self.h
        for _ in range(self.substeps):
            x = rk4_step(x, te, h)
        self.x = x
        return x
