"""Baseline for the benchmarks only: a TipIn-v0 env-step in NumPy, vectorised over N instances,
doing the work the engine's step does (``server/src/batch/mod.rs``: ``begin``, ``substeps``,
``finish``, ``observe``), so that the engine's ratio against it compares like with like.

Per 10 ms control period and instance: the action onto the torque limits; the plant over the
period (``numpy_driveline.py``'s RK4 at 0.2 ms, its largest stable step: the engine propagates
each spring mode exactly instead); at each of the ten 1 ms samples the driver's demand on the
half-sample grid (the pedal filter's exact transition, as the engine carries it), the rigid
reference's step (exact in its linear part, trapezoidal drag), the vehicle's acceleration and
analytic jerk, and the trapezoidal sums of the squared tracking error and jerk and the jerk's
peak; then the reward ``−(w_track·e² + w_jerk·j_rms² + w_rate·Δu²)``, the info terms, and the
7-channel observation clipped into the channels' bounds as float32. Episodes truncate after 5 s
and reset at the next step (Gymnasium's next-step autoreset), scenarios drawn by NumPy's RNG (not
the engine's: the same distribution, other draws). Nominal plant, no noise, delay, lag or
compensator (TipIn-v0's defaults).

The package never uses it; ``tests/test_bench_numpy.py`` holds it to the engine's rewards and
observations on a fixed scenario.
"""

from __future__ import annotations

import numpy as np
from numpy_driveline import P, rk4_step, two_stage

LIMITS = (-100.0, 400.0)
#: TipIn-v0's reward weights (``RewardWeights::default_for``): tracking, jerk, torque rate.
WEIGHTS = (1.0, 0.007, 1e-5)
#: Observation channel bounds (``TIP_IN_CHANNELS``): engine speed, wheel speed, accel, jerk,
#: demand, accel_ref, prev_torque.
LOW = np.array([-200.0, -50.0, -40.0, -2000.0, -100.0, -40.0, -100.0])[:, None]
HIGH = np.array([1200.0, 100.0, 40.0, 2000.0, 400.0, 40.0, 400.0])[:, None]
#: The rigid driveline (``rigid.rs``): inertia and damping reflected to the wheel, drag factor.
INERTIA = P["Jeq"] + P["Jco"] + (P["Je"] + P["Jt"]) * P["tr"] ** 2
DAMPING = (P["be"] + P["bt"]) * P["tr"] ** 2 + P["bco"] + P["beq"]
DRAG = 0.5 * P["Cd"] * P["rho"] * P["A"] * P["rw"] ** 3


def outputs(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vehicle acceleration [m/s²] and analytic jerk [m/s³] of states x (7, N) (``outputs_of``)."""
    p = P
    _, bl, sh, _, _, wc, w = x
    t_ts = two_stage(bl, p["M1bl"], p["M2bl"], p["alpha_bl"])
    rel = wc - w
    t_w = p["Cs"] * rel + p["Ks"] * sh
    drag = 0.5 * p["Cd"] * p["rho"] * p["A"] * p["rw"] ** 3
    dw = (t_w - drag * w * np.abs(w) - p["beq"] * w) / p["Jeq"]
    dco = (t_ts - t_w - p["bco"] * wc) / p["Jco"]
    dt_w = p["Cs"] * (dco - dw) + p["Ks"] * rel
    ddw = (dt_w - 2.0 * drag * np.abs(w) * dw - p["beq"] * dw) / p["Jeq"]
    return p["rw"] * dw, p["rw"] * ddw


def twist_for(torque: np.ndarray, m1: float, m2: float, alpha: float) -> np.ndarray:
    """The two-stage spring's twist carrying ``torque`` (its inverse)."""
    knee = m1 * alpha
    outer = np.where(torque > knee, alpha + (torque - knee) / m2, -alpha + (torque + knee) / m2)
    return np.where((torque > knee) | (torque < -knee), outer, torque / m1)


def steady_state(te: np.ndarray) -> np.ndarray:
    """The equilibrium state (7, N) under constant engine torques ``te`` (``steady.rs``)."""
    p = P
    drive = p["tr"] * te
    w = np.copysign(2.0 * np.abs(drive) / (DAMPING + np.sqrt(DAMPING**2 + 4.0 * DRAG * np.abs(drive))), drive)
    we = p["tr"] * w
    t_cl = te - p["be"] * we
    t_ts = p["tr"] * (t_cl - p["bt"] * we)
    t_w = t_ts - p["bco"] * w
    return np.stack(
        [
            twist_for(t_cl, p["M1cl"], p["M2cl"], p["alpha_cl"]),
            twist_for(t_ts, p["M1bl"], p["M2bl"], p["alpha_bl"]),
            t_w / p["Ks"],
            we,
            we,
            w,
            w,
        ]
    )


def rigid_accel(w: np.ndarray, te: np.ndarray) -> np.ndarray:
    """The rigid driveline's vehicle acceleration [m/s²] at wheel speed ``w`` under ``te``."""
    return P["rw"] * (P["tr"] * te - DAMPING * w - DRAG * w * np.abs(w)) / INERTIA


def filter_state(zeta: np.ndarray, wn: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pedal filter's state ``(y − 1, y')`` a time ``tau`` after the onset (closed form,
    ``second_order_step_state``): under-, critically and over-damped."""
    wt = wn * tau
    crit = np.abs(zeta - 1.0) < 1e-6
    under = (zeta < 1.0) & ~crit
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        r_u = np.sqrt(np.abs(1.0 - zeta * zeta))
        e_u = np.exp(-zeta * wt)
        y_u = 1.0 - e_u * (np.cos(r_u * wt) + zeta / r_u * np.sin(r_u * wt))
        dy_u = wn / r_u * e_u * np.sin(r_u * wt)
        s1, s2 = -(zeta - r_u), -(zeta + r_u)
        e1, e2 = np.exp(s1 * wt), np.exp(s2 * wt)
        y_o = 1.0 + (s2 * e1 - s1 * e2) / (s1 - s2)
        dy_o = wn * (e1 - e2) / (2.0 * r_u)
    e_c = np.exp(-wt)
    y_c, dy_c = 1.0 - e_c * (1.0 + wt), wn * wt * e_c
    y = np.where(crit, y_c, np.where(under, y_u, y_o))
    dy = np.where(crit, dy_c, np.where(under, dy_u, dy_o))
    return y - 1.0, dy


def filter_transition(zeta: np.ndarray, wn: np.ndarray, dt: float) -> np.ndarray:
    """``e^{A dt}`` (4, N), row by row, of the filter's companion matrix
    ``A = [[0, 1], [−ωn², −2ζωn]]`` (``PedalTransition``), by the 2 × 2 closed form
    ``e^{sI + B} = e^s (cosh q·I + sinh q / q·B)`` with ``B² = q² I``."""
    a = np.stack([np.zeros_like(wn), np.ones_like(wn), -wn * wn, -2.0 * zeta * wn]) * dt
    s = 0.5 * (a[0] + a[3])
    b = a - np.stack([s, np.zeros_like(s), np.zeros_like(s), s])
    q = np.sqrt((b[0] * b[0] + b[1] * b[2]).astype(complex))
    small = np.abs(q) < 1e-12
    ch = np.cosh(q).real
    sh = np.where(small, 1.0, (np.sinh(q) / np.where(small, 1.0, q)).real)
    es = np.exp(s)
    return es * (np.stack([ch, np.zeros_like(ch), np.zeros_like(ch), ch]) + sh * b)


class NumpyTipIn:
    """N TipIn-v0 instances; ``reset()`` → obs (N, 7) float32, ``step(actions)`` → (obs, reward,
    terminated, truncated, info), the batch's step in NumPy (see the module's doc).

    ``scenario``: a fixed ``{"t0", "t1", "onset", "zeta", "omega_n"}`` for every episode (the
    task option of the same name), else drawn per episode as ``TipInScenario::sample`` draws.
    """

    def __init__(
        self,
        n: int,
        seed: int = 0,
        scenario: dict[str, float] | None = None,
        period: float = 0.01,
        substep: float = 1e-3,
        h: float = 2e-4,
        episode_seconds: float = 5.0,
    ) -> None:
        self.n, self.period, self.scenario = n, period, scenario
        self.samples = round(period / substep)
        self.hs = period / self.samples
        self.rk4 = round(self.hs / h)
        self.h = self.hs / self.rk4
        self.episode_steps = round(episode_seconds / period)
        self.rng = np.random.default_rng(seed)
        z = np.zeros(n)
        self.x = np.zeros((7, n))
        self.t0, self.t1, self.onset, self.zeta, self.wn = z.copy(), z.copy(), z.copy(), z.copy(), z.copy()
        self.m = np.zeros((4, n))
        self.y, self.dy, self.moving = z.copy(), z.copy(), np.zeros(n, bool)
        self.w_rigid, self.t, self.prev_cmd = z.copy(), z.copy(), z.copy()
        self.steps = np.zeros(n, np.int64)
        #: The instances whose episode ended last step (reset at this one).
        self.pending = np.zeros(n, bool)
        # The rigid reference's step over one sample (``RigidDriveline::step``).
        lam = DAMPING / INERTIA
        gamma = -np.expm1(-lam * self.hs) / lam
        self.decay, self.torque_gain, self.drag_gain = (
            np.exp(-lam * self.hs),
            gamma * P["tr"] / INERTIA,
            gamma * DRAG / INERTIA,
        )

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Starts new episodes (all, or the ``mask``ed instances) and returns the observation."""
        idx = np.arange(self.n) if mask is None else np.flatnonzero(mask)
        k = len(idx)
        if self.scenario is not None:
            s = self.scenario
            t0, t1, onset = np.full(k, s["t0"]), np.full(k, s["t1"]), np.full(k, s["onset"])
            zeta, wn = np.full(k, s["zeta"]), np.full(k, s["omega_n"])
        else:
            r = self.rng
            t0, t1, onset, zeta = (
                r.uniform(0, 150, k),
                r.uniform(-80, 400, k),
                r.uniform(0.2, 1.0, k),
                r.uniform(0.5912, 1.2, k),
            )
            fast = r.uniform(size=k) < 1.0 / 3.0
            wn = np.where(fast, r.uniform(3.3832, 20.0, k), r.uniform(2.6667, 3.3832, k))
        self.t0[idx], self.t1[idx], self.onset[idx], self.zeta[idx], self.wn[idx] = t0, t1, onset, zeta, wn
        self.m[:, idx] = filter_transition(zeta, wn, 0.5 * self.hs)
        self.y[idx], self.dy[idx], self.moving[idx] = 0.0, 0.0, False
        self.x[:, idx] = steady_state(t0)
        self.w_rigid[idx] = self.x[6, idx]
        self.t[idx], self.steps[idx], self.prev_cmd[idx] = 0.0, 0, t0
        self.pending = self.pending.copy()
        self.pending[idx] = False
        self.moving[idx] = onset <= 0.0
        if self.moving[idx].any():
            self._start(idx[self.moving[idx]])
        accel, jerk = outputs(self.x)
        self.obs = self._observe(accel, jerk, self._demand())
        return self.obs

    def _start(self, idx: np.ndarray) -> None:
        self.y[idx], self.dy[idx] = filter_state(self.zeta[idx], self.wn[idx], self.t[idx] - self.onset[idx])

    def _demand(self) -> np.ndarray:
        return np.where(self.moving, self.t1 + (self.t1 - self.t0) * self.y, self.t0)

    def _advance_pedal(self) -> np.ndarray:
        """The pedal half a sample on (``PedalSampler::advance``); returns the clipped demand."""
        m = self.m
        self.y, self.dy = m[0] * self.y + m[1] * self.dy, m[2] * self.y + m[3] * self.dy
        self.t_pedal += 0.5 * self.hs
        if not self.moving.all():
            starting = ~self.moving & (self.t_pedal >= self.onset)
            if starting.any():
                idx = np.flatnonzero(starting)
                self.y[idx], self.dy[idx] = filter_state(
                    self.zeta[idx], self.wn[idx], self.t_pedal[idx] - self.onset[idx]
                )
                self.moving |= starting
        # Waiting lanes keep y = 0 through the transition (zeros stay zeros).
        return np.clip(self._demand(), *LIMITS)

    def _observe(self, accel: np.ndarray, jerk: np.ndarray, demand: np.ndarray) -> np.ndarray:
        d = np.clip(demand, *LIMITS)
        vals = np.stack([self.x[3], self.x[6], accel, jerk, d, rigid_accel(self.w_rigid, d), self.prev_cmd])
        return np.clip(vals, LOW, HIGH).T.astype(np.float32)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """One control period of every instance; ``actions`` (N,) or (N, 1) in [−1, 1]."""
        lo, hi = LIMITS
        a = np.clip(np.asarray(actions, np.float32).reshape(self.n).astype(np.float64), -1.0, 1.0)
        cmd = lo + (a + 1.0) * 0.5 * (hi - lo)
        # The start's samples.
        self.t_pedal = self.t.copy()
        demand = np.clip(self._demand(), lo, hi)
        accel, jerk = outputs(self.x)
        e_prev = accel - rigid_accel(self.w_rigid, demand)
        j_prev = jerk
        e_sq, j_sq, j_peak = np.zeros(self.n), np.zeros(self.n), np.abs(jerk)
        x, h, hs = self.x, self.h, self.hs
        for _ in range(self.samples):
            for _ in range(self.rk4):
                x = rk4_step(x, cmd, h)
            mid = self._advance_pedal()
            w = self.w_rigid
            q0 = w * np.abs(w)
            pred = self.decay * w + self.torque_gain * mid - self.drag_gain * q0
            self.w_rigid = pred - 0.5 * self.drag_gain * (pred * np.abs(pred) - q0)
            demand = self._advance_pedal()
            accel, jerk = outputs(x)
            e = accel - rigid_accel(self.w_rigid, demand)
            e_sq += 0.5 * (e_prev * e_prev + e * e) * hs
            j_sq += 0.5 * (j_prev * j_prev + jerk * jerk) * hs
            np.maximum(j_peak, np.abs(jerk), out=j_peak)
            e_prev, j_prev = e, jerk
        self.x = x
        self.t += self.period
        self.steps += 1
        truncated = self.steps >= self.episode_steps
        rate = cmd - self.prev_cmd
        self.prev_cmd = cmd
        info = {
            "track_error_sq": e_sq / self.period,
            "jerk_rms_sq": j_sq / self.period,
            "torque_rate_sq": rate * rate,
            "jerk_peak": j_peak,
        }
        terms = [
            -w * info[k] for w, k in zip(WEIGHTS, ("track_error_sq", "jerk_rms_sq", "torque_rate_sq"), strict=True)
        ]
        reward = (terms[0] + terms[1]) + terms[2]
        obs = self._observe(accel, jerk, demand)
        # Next-step autoreset: the instances that ended last step start again now (reward 0).
        ended = self.pending
        if ended.any():
            reward[ended] = 0.0
            truncated[ended] = False
            obs[ended] = self.reset(ended)[ended]
        self.pending = truncated.copy()
        self.obs = obs
        return obs, reward, np.zeros(self.n, bool), truncated, info
