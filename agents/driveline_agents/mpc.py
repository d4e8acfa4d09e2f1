"""Model predictive control of the driveline: a linear MPC on the linear twin (``MPC``) and a
backlash-aware hybrid variant (``HybridMPC``), both batched over a vector env and solved with OSQP.

Problem, per instance and 10 ms control period: choose engine torque commands over a horizon of
``H`` periods (TipIn 0.5 s; SpeedTracking 1 s for ``MPC``, 0.75 s for ``HybridMPC``) that minimise

    Σ_k  w_track·ē_k² + w_jerk·j_rms,k² + w_torque_rate·(u_k − u_{k−1})²

s.t. ``-100 ≤ u_k ≤ 400`` N·m and ``|u_k − u_{k−1}| ≤ rate_limit·period``. ``ē_k²`` and ``j_rms,k²``
are the model's *exact* period means of the squared tracking error and jerk (Van Loan's integral on
the model augmented with the held command, the reference and a constant), so the stage cost is the
task's reward term by term where the model is right. Only ``u_0`` is applied; the rest, shifted,
warm-starts the next period.

Prediction model, state ``s = [x (7, plant.py's order), te (with a lag), d]``: the linear twin
``ẋ = A x + b (te + d)`` from the Rust core (``LinearPlant``), ``d`` an input-disturbance torque
[N·m] held over the horizon (its estimate gives offset-free tracking under the robust tasks'
mismatch and the drag the twin linearises away); the actuator lag ``τ ṫe = p − te`` (``lag_tau``)
and the delay line of ``delay_steps`` commands from ``spec["config"]``. With the compensator the
lag is left out (the compensator inverts it, and the lash) and the filter reads the wheel side
only: the compensated plant follows the twin driven by the command downstream of the backlash,
while its engine side is driven by the compensator's own torque. It follows it *late*, by the
gap-crossing time (the compensator's inverse cannot cross the gap in zero time, and its own twin
runs on meanwhile): a filter that reads that lag as torque noise and a disturbance winds ``d`` up
during every crossing and the MPC pushes into an overshoot once the lash has landed (nominal TipIn
step tip-in 50 N·m from rest: −96 through the compensator against −14 without; ``d`` −19 N·m).
Where the compensator's model is the plant (no randomised parameters) the filter therefore trusts
the twin: ``COMPENSATED_SIGMAS`` (0.01 N·m torque noise, ``d`` 0.02 N·m per period, left for the
drag the twin linearises away). On the robust tasks the compensator's nominal model (and its
narrowest gap) is not the plant, the compensated plant departs from the twin beyond the crossing
lag, and the filter keeps its noise (``COMPENSATED_SIGMAS`` there: SpeedTrackingRobust-v1 + comp,
seeds 0..31, −8.0 → −10.3; TipInRobust no better): there the compensated MPC stays behind the
uncompensated one.

Estimation: a Kalman filter (``MPC``: steady state; ``HybridMPC``: switched, per-instance
covariance) over the measured channels the task has (engine and wheel speed, vehicle speed,
acceleration, jerk; noise std from ``spec["config"]["noise"]`` floored by ``NOISE_FLOOR``), with a
white torque noise ``sigma_torque`` and a random-walk ``d`` (``sigma_dist`` per period; see above for
the compensator). The delay line and the lag are the controller's own commands through known
dynamics.

References: TipIn tracks ``accel_ref``, the rigid driveline's acceleration under the demand
(``plant.rigid``): the rigid speed now is recovered from ``accel_ref`` and the demand and the rigid
model stepped exactly over the horizon. The demand is previewed as its present rate continued and
fading with ``demand_preview`` = 0.7 s (``d0 + ḋ0 τ (1 − e^{−t/τ})``; ``0`` holds it): a held demand
makes the MPC lag every tip-in (nominal TipIn, seeds 0..63: −37 held, −22 with the preview).
SpeedTracking tracks ``speed_ref`` through its 0.5 s and 1 s previews (linear interpolation, held
beyond 1 s); the driver's demand is not used, so nothing depends on the driver model's version.

QP: condensed (states eliminated) with move blocking (``BLOCKS``: 11 or 13 blocks); the
constraints are a box on the blocks and bounds on their differences, the first merged with the
box around the last command. The whole batch is **one block-diagonal OSQP problem** (``BatchQP``),
updated in place each period (linear term, first-block bounds) and warm-started from the shifted
previous solution; the Hessian is the twin's for every contact instance, so nothing is refactored.
Each block is solved in variables scaled to a unit Hessian diagonal (OSQP equilibrates only at
setup). The applied command is projected onto the constraints (OSQP's tolerance), so the limits
hold exactly, as the env applies them (float32).

``HybridMPC`` (Lagerberg & Egardt's piecewise-affine view of the lash) predicts with three
affine modes in plant coordinates: contact on either side (the twin at ``Kbl = M2bl`` with the
spring law's offset ``∓(M2bl − M1bl)·alpha_bl`` through the twin's backlash column) and the gap
(the twin with the backlash spring at the gap's stiffness, ``LinearPlant.nominal(params={"Kbl":
M1bl})``: ``A, b`` from the core). The switched Kalman filter steps the PWA model in 1 ms substeps
(a contact made or lost within a period is seen in that period, which is where the twist inside
the gap is observed), and snaps the twist onto a contact its acceleration shows earlier than
expected, adapting that instance's half-gap estimate (the robust tasks' ``alpha_bl`` is ±50 %).

It applies the **linear MPC's plan** (an ``MPC`` inside, with its own filter, horizon and warm
start) unless a crossing plan's PWA rollout is clearly cheaper. Instances in the gap, whose linear
plan reverses the lash torque (the twin's twist changes sign) within ``SEARCH_WITHIN`` periods, or
with a crossing under way get LTV QPs along one-crossing mode sequences (present mode, gap from
``k1``, contact on the landing side from ``k2``, the twist pulled onto the contact point at ``k2``;
``k1, k2`` from the kept plan's rollout, or from the linear plan's torque reversal), with the
landing at ``k2`` and ``SHIFTS`` periods off it, all in one more block-diagonal OSQP problem. The
linear plan and the candidates are rolled out on the PWA model; the cheapest candidate replaces
the linear plan only if it costs at most ``1 − MARGIN`` of it and ``MIN_GAIN`` less. A crossing
under way is never postponed: its departure and landing stay at most where the applied crossing
plan put them (``leave_at``, ``land_at``), while the linear plan, when it is kept, sets them anew
and a kept plan that stays in contact cancels them. The rollout takes each period's mode from its
starting twist, except in a period in which a contact is made or lost, which it steps in 1 ms
substeps (the filter's): else the contact spring engages (or pulls) from the period's boundary and
every landing not aimed at a boundary looks like an impact. With the compensator ``HybridMPC`` is
``MPC`` (the compensated plant is the twin).

What made the hybrid worse than the linear MPC on SpeedTracking-v1 (seeds 0..31, where the stops
and gentle reversals put the lash in the gap many times an episode; −18.2 against −6.4, some
episodes −50 to −120): its plans' crossing times were re-derived each period from the previous
plan's rollout, and the move-blocked shift of a plan is nearly a fixed point of itself, so a
landing (from rest with the lash in the gap, or a drive → coast reversal at the contact point)
was postponed period after period while the reference ran away, then made with a 200 N·m pulse;
the landing countdown meant to stop this was overwritten with the kept plan's landing, and went
stale while the instance stayed in contact; the per-period-mode rollout over-priced every
landing that was not on a period boundary (the linear plan's, the warm start's), so a plan that
merely landed on a boundary won; and the contact plan used in the gap put the twin at the plant's
twist, i.e. hundreds of N·m of spring torque. Now (same seeds): −4.1 (never postponed −6.6; the
linear plan as the default −6.4 to −6.9 with the per-period rollout; rollout substeps −6.0; the
commitments as above −5.3; the landing 3 periods earlier as a second candidate −4.1). The
crossing plans are faster than the linear MPC's drift through the gap (a short torque pulse to
leave contact, a soft landing), so the RMS torque rate is several times the linear MPC's (~360
N·m/s against ~50): the reward's own rate weight prices it.

Tuning (nominal tasks, seeds 0..63 — SpeedTracking 0..31 —, never the held-out seeds ≥ 10000): the cost is the
reward's weights as they are (SpeedTracking-v1: jerk 1e-3, ten times v0's), without a terminal
cost, except with the compensator, where the
torque-rate weight is ×10 (``COMPENSATED_RATE_FACTOR``): the compensator turns command jitter at
low lash torque into gap crossings, which the reward's rate term does not price (SpeedTracking +
compensator, v0: −4.3 → −2.6, and no limit cycle on the robust step tip-ins; with the filter
that trusts the twin, ×3 is as good on the nominal tasks). ``rate_limit`` 10 000
N·m/s (100 N·m per period: 4000 cost TipIn 1.6 per episode; a real constraint only on step
pedals); ``sigma_torque`` 20 N·m; ``sigma_dist`` 0.5 N·m per period (2 let the compensated
TipIn wind up); ``COMPENSATED_SIGMAS`` (0.01, 0.02): TipIn + compensator −49 → −39 (32 random
episodes and the named cases; the uncompensated MPC −40), SpeedTracking-v1 + compensator −6.6 →
−4.6. ``HybridMPC`` (SpeedTracking-v1, seeds 0..31): ``MARGIN`` 0.1 (0: −4.2, 0.2: −4.1),
``MIN_GAIN`` 0.01, ``SHIFTS`` SpeedTracking (0, −3) (0 alone −5.3; with ``LANDING_DEPTH`` 0,
(0, 3) −5.7 and −3 alone −6.8: alone, the earlier landing ratchets every landing earlier).
Solve times are kept per instance-step in ``solve_times`` (seconds: the whole
``act`` — filter, QP build and solve — divided by the batch size); ``solve_time_summary`` gives
their median, p99 and whether they fit the control period.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp
from osqp.interface import SolverStatus

from driveline_agents.controllers import Controller
from driveline_agents.plant import BACKLASH_TWIST, COUPLING_SPEED, ENGINE_SPEED, TRANS_SPEED, WHEEL_SPEED, LinearPlant

#: Measured channels the Kalman filter reads (those the task observes).
MEASURED = ("engine_speed", "wheel_speed", "vehicle_speed", "accel", "jerk")
#: Smallest measurement noise std per channel the filter assumes (channel units): the nominal tasks
#: have no noise, but even the nominal plant is not the twin (lash, clutch stage, drag).
NOISE_FLOOR = {"engine_speed": 0.5, "wheel_speed": 0.02, "vehicle_speed": 0.006, "accel": 0.02, "jerk": 1.0}
#: Move blocking per family: periods per block (sums are the horizons, 0.5 s and 1 s).
BLOCKS = {
    "TipIn": (1, 1, 1, 2, 2, 3, 5, 5, 10, 10, 10),
    "SpeedTracking": (1, 1, 1, 2, 2, 3, 5, 5, 10, 10, 20, 20, 20),
}
#: OSQP settings: tolerances far below the torques that matter (the cost is scaled to O(1)).
OSQP_SETTINGS = {
    "verbose": False,
    "eps_abs": 1e-5,
    "eps_rel": 1e-5,
    "polishing": False,
    "warm_starting": True,
    "max_iter": 2000,
    "check_termination": 10,
}


#: OSQP statuses whose solution is used (a solution within tolerance, or the iteration limit's).
_SOLVED = {
    int(s.value) for s in SolverStatus if s.name in ("OSQP_SOLVED", "OSQP_SOLVED_INACCURATE", "OSQP_MAX_ITER_REACHED")
}


def solve_time_summary(times: Any, period: float = 0.01) -> dict[str, float | bool]:
    """Median and 99th percentile [s] of per instance-step solve times, and whether the p99 fits
    in the control ``period`` [s]."""
    t = np.asarray(times, dtype=float)
    if t.size == 0:
        raise ValueError("no solve times recorded: run the controller first")
    med, p99 = float(np.median(t)), float(np.percentile(t, 99))
    return {"median": med, "p99": p99, "steps": int(t.size), "fits_period": bool(p99 < period)}


# ----------------------------------------------------------------------------------------------
# The prediction model: continuous affine modes, exact period maps and period cost integrals.


def _augment(plant: LinearPlant, lag_tau: float, f: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """``ṡ = Ac s + bc p + fc`` for ``s = [x, te (if lag), d]`` and the applied command ``p``."""
    lag = lag_tau > 0.0
    ns = 7 + int(lag) + 1
    ac, bc, fc = np.zeros((ns, ns)), np.zeros(ns), np.zeros(ns)
    ac[:7, :7] = plant.A
    ac[:7, ns - 1] = plant.b  # the disturbance adds to the engine torque
    if lag:
        ac[:7, 7] = plant.b
        ac[7, 7] = -1.0 / lag_tau
        bc[7] = 1.0 / lag_tau
    else:
        bc[:7] = plant.b
    if f is not None:
        fc[:7] = f
    return ac, bc, fc


def _drift(ac: np.ndarray, bc: np.ndarray, fc: np.ndarray) -> np.ndarray:
    """``F`` of ``ż = F z`` for ``z = [s, p, r, 1]`` (the command, reference and one held)."""
    ns = len(bc)
    f = np.zeros((ns + 3, ns + 3))
    f[:ns, :ns], f[:ns, ns], f[:ns, ns + 2] = ac, bc, fc
    return f


def _discretize(ac: np.ndarray, bc: np.ndarray, fc: np.ndarray, period: float) -> tuple[np.ndarray, ...]:
    """Exact ``s⁺ = Ad s + bd p + fd`` for a command held over ``period``."""
    ns = len(bc)
    e = scipy.linalg.expm(_drift(ac, bc, fc) * period)
    return e[:ns, :ns], e[:ns, ns], e[:ns, ns + 2]


def _period_weight(ac: np.ndarray, bc: np.ndarray, fc: np.ndarray, q: np.ndarray, period: float) -> np.ndarray:
    """``(1/T) ∫₀ᵀ e^{Fᵀt} q e^{Ft} dt``: the period mean of the quadratic ``zᵀ q z`` along the model.

    Van Loan's block exponential over a short interval (where the stiff coupling mode, −11 800/s,
    is harmless), then doubled up to the period: ``X(2h) = X(h) + Φ(h)ᵀ X(h) Φ(h)``."""
    f = _drift(ac, bc, fc)
    n = len(f)
    doublings = 10
    h = period / 2**doublings
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n], m[:n, n:], m[n:, n:] = -f.T * h, q * h, f * h
    e = scipy.linalg.expm(m)
    phi = e[n:, n:]
    x = phi.T @ e[:n, n:]
    for _ in range(doublings):
        x = x + phi.T @ x @ phi
        phi = phi @ phi
    x = 0.5 * (x + x.T)
    return x / period


@dataclass(frozen=True)
class Mode:
    """One affine mode of the period model: ``s⁺ = ad s + bd p + fd``, stage cost ``zᵀ w z`` for
    ``z = [s, p, r, 1]`` (``r`` the tracked reference over the period)."""

    ac: np.ndarray
    bc: np.ndarray
    fc: np.ndarray
    ad: np.ndarray
    bd: np.ndarray
    fd: np.ndarray
    w: np.ndarray
    q: np.ndarray  # the stage quadratic on z, before the period mean


def _jerk_row(plant: LinearPlant, ac: np.ndarray, bc: np.ndarray, fc: np.ndarray) -> np.ndarray:
    """Jerk ``rw ω̈w = c_accel ẋ`` as a row over ``z = [s, p, r, 1]`` (analytic, from the state)."""
    ns = len(bc)
    row = np.zeros(ns + 3)
    row[:ns] = plant.c_accel @ ac[:7]
    row[ns] = plant.c_accel @ bc[:7]
    row[ns + 2] = plant.c_accel @ fc[:7]
    return row


def _mode(
    plant: LinearPlant,
    lag_tau: float,
    f: np.ndarray | None,
    track: np.ndarray,
    weights: dict[str, float],
    period: float,
) -> Mode:
    """A mode of ``plant`` (drift ``f`` on ``x``) with the reward's tracking and jerk weights."""
    ac, bc, fc = _augment(plant, lag_tau, f)
    ns = len(bc)
    e = np.zeros(ns + 3)
    e[:7] = track
    e[ns + 1] = -1.0  # tracking error = output − reference
    j = _jerk_row(plant, ac, bc, fc)
    q = float(weights["track"]) * np.outer(e, e) + float(weights["jerk"]) * np.outer(j, j)
    ad, bd, fd = _discretize(ac, bc, fc, period)
    return Mode(ac, bc, fc, ad, bd, fd, _period_weight(ac, bc, fc, q, period), q)


# ----------------------------------------------------------------------------------------------
# Condensing: the cost as a function of the blocked commands U, for a sequence of modes.


@dataclass(frozen=True)
class Layout:
    """Sizes and maps shared by every condensed problem of a controller.

    ``θ = [s0 (ns), delay line (nd, the next applied first), u_prev, 1]``; ``p_k = pθ[k] θ + pu[k] U``
    is the command applied in period ``k``; ``u = expand U`` the commands, one per period."""

    ns: int
    nd: int
    blocks: tuple[int, ...]
    expand: np.ndarray  # (H, M)
    ptheta: np.ndarray  # (H, nθ)
    pu: np.ndarray  # (H, M)
    diff: np.ndarray  # (M, M): first row U0, then U_j − U_{j−1}

    @classmethod
    def build(cls, ns: int, nd: int, blocks: tuple[int, ...]) -> Layout:
        if not blocks or any(int(b) < 1 for b in blocks):
            raise ValueError(f"blocks must be positive period counts, got {blocks!r}")
        blocks = tuple(int(b) for b in blocks)
        h, m = sum(blocks), len(blocks)
        if h <= nd:
            raise ValueError(f"the horizon ({h} periods) must exceed the delay ({nd} periods)")
        expand = np.zeros((h, m))
        k = 0
        for j, b in enumerate(blocks):
            expand[k : k + b, j] = 1.0
            k += b
        ntheta = ns + nd + 2
        ptheta, pu = np.zeros((h, ntheta)), np.zeros((h, m))
        for k in range(h):
            if k < nd:
                ptheta[k, ns + k] = 1.0
            else:
                pu[k] = expand[k - nd]
        diff = np.eye(m) - np.eye(m, k=-1)
        return cls(ns, nd, blocks, expand, ptheta, pu, diff)

    @property
    def horizon(self) -> int:
        return self.expand.shape[0]

    @property
    def m(self) -> int:
        return self.expand.shape[1]

    @property
    def ntheta(self) -> int:
        return self.ns + self.nd + 2

    @property
    def i_prev(self) -> int:
        return self.ns + self.nd

    @property
    def i_one(self) -> int:
        return self.ns + self.nd + 1


def condense(
    layout: Layout, ad: np.ndarray, bd: np.ndarray, fd: np.ndarray, w: np.ndarray, w_rate: float
) -> tuple[np.ndarray, ...]:
    """The cost ``Uᵀ Hc U + 2 (Fθ θ + Fr R)ᵀ U + const`` and the predicted states
    ``s_k = Sθ_k θ + SU_k U`` for ``n`` instances' mode sequences.

    ``ad``, ``bd``, ``fd`` and ``w`` are the period maps and stage weights per instance and period
    ``(n, H, ...)`` (broadcastable over ``n`` and ``H``).

    :returns: ``Hc (n, M, M)``, ``Fθ (n, M, nθ)``, ``Fr (n, M, H)``, ``Sθ (n, H+1, ns, nθ)``,
        ``SU (n, H+1, ns, M)``."""
    ns, h, m, nt = layout.ns, layout.horizon, layout.m, layout.ntheta
    n = max(np.shape(a)[0] for a in (ad, bd, fd, w))
    ad, bd = np.broadcast_to(ad, (n, h, ns, ns)), np.broadcast_to(bd, (n, h, ns))
    fd, w = np.broadcast_to(fd, (n, h, ns)), np.broadcast_to(w, (n, h, ns + 3, ns + 3))
    # Columns [θ | U]: z_k = [s_k, p_k, r_k, 1] = Z_k [θ, U] (the reference row left at zero).
    nc = nt + m
    pcol = np.concatenate([layout.ptheta, layout.pu], axis=1)
    one = np.zeros(nc)
    one[layout.i_one] = 1.0
    z = np.zeros((n, h + 1, ns + 3, nc))
    z[:, 0, :ns, :ns] = np.eye(ns)
    # Each period's command is one column of [θ, U] (the layout's maps), the drift the constant's.
    drive = np.zeros((n, h, ns, nc))
    drive[:, np.arange(h), :, pcol.argmax(axis=1)] = bd.transpose(1, 0, 2)
    drive[:, :, :, layout.i_one] += fd
    for k in range(h):
        np.matmul(ad[:, k], z[:, k, :ns], out=z[:, k + 1, :ns])
        z[:, k + 1, :ns] += drive[:, k]
    z[:, :h, ns] = pcol
    z[:, :h, ns + 2] = one
    zk = z[:, :h]
    wz = np.matmul(w, zk)  # (n, H, ns+3, nc)
    g = np.matmul(zk.reshape(n, -1, nc).transpose(0, 2, 1), wz.reshape(n, -1, nc))
    hc, ft = g[:, nt:, nt:].copy(), g[:, nt:, :nt].copy()
    fr = wz[:, :, ns + 1, nt:].transpose(0, 2, 1).copy()
    # Torque rate: (U0 − u_prev)² + Σ (U_j − U_{j−1})².
    hc += w_rate * layout.diff.T @ layout.diff
    ft[:, 0, layout.i_prev] -= w_rate
    return hc, ft, fr, z[:, :, :ns, :nt], z[:, :, :ns, nt:]


# ----------------------------------------------------------------------------------------------
# The batched QP: one block-diagonal OSQP problem for the whole batch.


def _block_csc(structure: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, sp.csc_matrix]:
    """``n`` diagonal copies of a block with nonzeros at ``structure`` (explicit, for in-place
    updates): the block's (row, column) of each stored value in CSC order, and the matrix."""
    r, c = structure.shape
    cols, rows = np.nonzero(structure.T)  # column-major: CSC order within a block
    per_col = np.bincount(cols, minlength=c)
    indptr = np.r_[0, np.cumsum(np.tile(per_col, n))]
    indices = (rows[None, :] + r * np.arange(n)[:, None]).ravel()
    mat = sp.csc_matrix((np.zeros(len(indices)), indices, indptr), shape=(r * n, c * n))
    return rows, cols, mat


class BatchQP:
    """``min ½ Uᵢᵀ Pᵢ Uᵢ + qᵢᵀ Uᵢ`` s.t. ``lo ≤ U_j ≤ hi`` (the first block also within
    ``u_prev ± Δ``) and ``|U_j − U_{j−1}| ≤ Δ``, for every instance ``i`` at once: one
    block-diagonal OSQP problem.

    Each block is solved in the scaled variable ``v = U / d`` with ``d = diag(P)^{-1/2}`` (unit
    Hessian diagonal): OSQP equilibrates the data once, at setup, so a block whose Hessian is
    replaced (``set_hessians``, the hybrid's time-varying blocks) brings its own scaling."""

    def __init__(self, hessian: np.ndarray, n: int, limits: tuple[float, float], step: float, settings: dict) -> None:
        m = hessian.shape[0]
        self.n, self.m, self.limits, self.step = n, m, limits, step
        self.p_rows, self.p_cols, p_mat = _block_csc(np.triu(np.ones((m, m), dtype=bool)), n)
        structure = np.zeros((2 * m - 1, m), dtype=bool)
        structure[:m] = np.eye(m, dtype=bool)
        structure[m:] = (np.eye(m) - np.eye(m, k=-1))[1:] != 0
        self.a_rows, self.a_cols, a_mat = _block_csc(structure, n)
        self.a_sign = np.where((self.a_rows >= m) & (self.a_cols == self.a_rows - m), -1.0, 1.0)
        self.nominal_p, self.nominal_d = self._scaled(hessian[None])
        p_mat.data = np.tile(self.nominal_p[0], n)
        a_mat.data = np.tile(self._a_values(self.nominal_d)[0], n)
        self.d = np.tile(self.nominal_d, (n, 1))
        lo, hi = limits
        self.l0 = np.tile(np.r_[np.full(m, lo), np.full(m - 1, -step)], n)
        self.u0 = np.tile(np.r_[np.full(m, hi), np.full(m - 1, step)], n)
        self.first = np.arange(n) * (2 * m - 1)
        self.solver = osqp.OSQP()
        self.solver.setup(p_mat, np.zeros(n * m), a_mat, self.l0.copy(), self.u0.copy(), **settings)
        self.custom = np.zeros(n, dtype=bool)
        self.iterations: list[int] = []

    def _scaled(self, hessians: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Upper-triangle values of ``d P d`` and the scales ``d`` of Hessians ``(k, M, M)``."""
        d = 1.0 / np.sqrt(np.maximum(np.diagonal(hessians, axis1=1, axis2=2), 1e-300))
        p = hessians * d[:, :, None] * d[:, None, :]
        return p[:, self.p_rows, self.p_cols], d

    def _a_values(self, d: np.ndarray) -> np.ndarray:
        """Constraint values of blocks with scales ``d (k, M)``: ``d_j`` in the box rows,
        ``d_j`` and ``−d_{j−1}`` in the difference rows."""
        return d[:, self.a_cols] * self.a_sign

    def set_hessians(self, rows: np.ndarray, hessians: np.ndarray | None) -> None:
        """Replaces instances ``rows``' Hessians (``None``: back to the nominal one)."""
        rows = np.asarray(rows, dtype=int)
        if rows.size == 0:
            return
        if hessians is None:
            p, d = np.tile(self.nominal_p, (len(rows), 1)), np.tile(self.nominal_d, (len(rows), 1))
        else:
            p, d = self._scaled(hessians)
        self.custom[rows] = hessians is not None
        self.d[rows] = d
        np_, na = len(self.p_rows), len(self.a_rows)
        p_idx = (rows[:, None] * np_ + np.arange(np_)).ravel()
        a_idx = (rows[:, None] * na + np.arange(na)).ravel()
        self.solver.update(Px=p.ravel(), Px_idx=p_idx, Ax=self._a_values(d).ravel(), Ax_idx=a_idx)

    def solve(self, q: np.ndarray, u_prev: np.ndarray, warm: np.ndarray) -> tuple[np.ndarray, bool]:
        """The blocked commands ``(n, M)`` for linear terms ``q (n, M)``, and whether OSQP gave a
        solution (else the warm start is returned)."""
        lo, hi = self.limits
        ll, uu = self.l0.copy(), self.u0.copy()
        ll[self.first] = np.maximum(lo, u_prev - self.step)
        uu[self.first] = np.minimum(hi, u_prev + self.step)
        self.solver.update(q=(q * self.d).ravel(), l=ll, u=uu)
        self.solver.warm_start(x=(warm / self.d).ravel())
        res = self.solver.solve(raise_error=False)
        self.iterations.append(int(res.info.iter))
        x = res.x
        if x is None or not np.all(np.isfinite(x)) or res.info.status_val not in _SOLVED:
            return warm.copy(), False
        return x.reshape(self.n, self.m) * self.d, True


# ----------------------------------------------------------------------------------------------
# Estimation helpers.


def _kalman_gain(ad: np.ndarray, c: np.ndarray, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state current-estimate gain ``L = P Cᵀ (C P Cᵀ + R)⁻¹`` and the prior covariance P."""
    p = scipy.linalg.solve_discrete_are(ad.T, c.T, q, r)
    return p @ c.T @ np.linalg.inv(c @ p @ c.T + r), p


def _rigid_speed(rigid: Any, accel: np.ndarray, te: np.ndarray) -> np.ndarray:
    """The rigid driveline's wheel speed at which it accelerates at ``accel`` under ``te``:
    ``b ω + c ω|ω| = tr te − J a / rw`` (the stable root)."""
    rhs = rigid.tr * te - rigid.inertia * accel / rigid.rw
    return 2.0 * rhs / (rigid.damping + np.sqrt(rigid.damping**2 + 4.0 * rigid.drag * np.abs(rhs)))


# ----------------------------------------------------------------------------------------------
# The controllers.


class MPC(Controller):
    """Linear MPC on the linear twin (see the module docstring).

    :param blocks: periods per move block (their sum is the horizon); default ``BLOCKS[family]``.
    :param weights: cost weights ``track``, ``jerk``, ``torque_rate`` overriding the task's reward
        weights (whose torque-rate weight is ×``COMPENSATED_RATE_FACTOR`` with the compensator).
    :param rate_limit: torque-rate limit [N·m/s] (default 10 000).
    :param sigma_torque: filter's white torque noise std [N·m] (default 20; with the compensator
        on a task without randomised parameters ``COMPENSATED_SIGMAS[0]``).
    :param sigma_dist: filter's disturbance random-walk std per period [N·m] (default 0.5; there
        ``COMPENSATED_SIGMAS[1]``).
    :param demand_preview: TipIn: time constant [s] over which the demand's present rate fades in
        the reference preview (default 0.7; 0 holds the demand).
    :param osqp_settings: overrides of ``OSQP_SETTINGS``.
    :param params: plant parameters of the model (default the task's nominal ones).
    """

    name = "MPC"
    #: Factor on the reward's torque-rate weight with the compensator (see ``__init__``).
    COMPENSATED_RATE_FACTOR = 10.0
    #: Filter noise ``(sigma_torque, sigma_dist)`` with the compensator where its model is the plant
    #: (no randomised parameters): the compensated plant is the twin driven by the command, late by
    #: the gap-crossing time, which the filter must not read as torque noise or a disturbance.
    COMPENSATED_SIGMAS = (0.01, 0.02)
    #: Default move blocking per family.
    BLOCKS = BLOCKS

    def __init__(
        self,
        spec: dict[str, Any],
        num_envs: int,
        blocks: tuple[int, ...] | None = None,
        weights: dict[str, float] | None = None,
        rate_limit: float = 10000.0,
        sigma_torque: float | None = None,
        sigma_dist: float | None = None,
        demand_preview: float = 0.7,
        osqp_settings: dict[str, Any] | None = None,
        params: dict[str, float] | None = None,
    ) -> None:
        super().__init__(spec, num_envs, params)
        cfg = spec.get("config", {})
        self.delay = int(cfg.get("delay_steps", 0))
        self.compensator = bool(cfg.get("compensator", False))
        # The compensator inverts the actuator lag (and the lash): its plant is the twin after the delay.
        self.lag_tau = 0.0 if self.compensator else float(cfg.get("lag_tau", 0.0))
        w = dict(cfg.get("reward_weights", {"track": 1.0, "jerk": 0.0, "torque_rate": 0.0}))
        if self.compensator:
            # The compensator turns command jitter at low lash torque into gap crossings (its
            # inverse moves the lash whenever the twin's torque changes sign), which the reward's
            # own rate weight does not price: the command is smoothed harder there.
            w["torque_rate"] = float(w.get("torque_rate", 0.0)) * self.COMPENSATED_RATE_FACTOR
        if weights is not None:
            unknown = set(weights) - {"track", "jerk", "torque_rate"}
            if unknown:
                raise TypeError(f"unknown cost weights {sorted(unknown)}: track, jerk, torque_rate")
            w.update(weights)
        if any(float(v) < 0 or not np.isfinite(float(v)) for v in w.values()):
            raise ValueError(f"cost weights must be finite and ≥ 0, got {w}")
        self.weights = {k: float(w[k]) for k in ("track", "jerk", "torque_rate")}
        if not (np.isfinite(rate_limit) and rate_limit > 0):
            raise ValueError(f"rate_limit must be a positive torque rate [N·m/s], got {rate_limit}")
        self.rate_limit = float(rate_limit)
        self.step_limit = self.rate_limit * self.period
        if not (np.isfinite(demand_preview) and demand_preview >= 0):
            raise ValueError(f"demand_preview must be a time constant ≥ 0 s, got {demand_preview}")
        self.demand_tau = float(demand_preview)
        self.track_row = self.plant.output_row("accel" if self.family == "TipIn" else "vehicle_speed")
        self.mode = _mode(self.plant, self.lag_tau, None, self.track_row, self.weights, self.period)
        ns = len(self.mode.bd)
        self.ns, self.i_te, self.i_d = ns, (7 if self.lag_tau > 0 else None), ns - 1
        self.layout = Layout.build(ns, self.delay, tuple(blocks) if blocks is not None else self._blocks())
        lay = self.layout
        m = self.mode
        one = (m.ad[None, None], m.bd[None, None], m.fd[None, None], m.w[None, None])
        self.hc, self.ft, self.fr, self.st, self.su = (a[0] for a in condense(lay, *one, self.weights["torque_rate"]))
        settings = {**OSQP_SETTINGS, **(osqp_settings or {})}
        self.qp = BatchQP(2.0 * self.hc, self.num_envs, self.limits, self.step_limit, settings)
        # Kalman filter over the measured channels.
        # With the compensator only the wheel side follows the twin driven by the command (the
        # engine side is driven by the compensator's own torque, and crosses the gap on its own).
        skip = ("engine_speed",) if self.compensator else ()
        self.meas = [c for c in MEASURED if c in self.names and c not in skip]
        self.cm = np.array([self._meas_row(c, m) for c in self.meas])
        noise = cfg.get("noise", {}) or {}
        std = [max(float(noise.get(c, 0.0)), NOISE_FLOOR[c]) for c in self.meas]
        self.rn = np.diag(np.square(std))
        exact = self.compensator and not cfg.get("randomize")
        default = self.COMPENSATED_SIGMAS if exact else (20.0, 0.5)
        sigma_torque = default[0] if sigma_torque is None else sigma_torque
        sigma_dist = default[1] if sigma_dist is None else sigma_dist
        g = m.ad[:, self.i_d].copy()
        g[self.i_d] = 0.0
        self.qn = float(sigma_torque) ** 2 * np.outer(g, g) + 1e-10 * np.eye(ns)
        self.qn[self.i_d, self.i_d] += float(sigma_dist) ** 2
        self.sigmas = (float(sigma_torque), float(sigma_dist))
        self.kgain, self.p_prior = _kalman_gain(m.ad, self.cm, self.qn, self.rn)
        n = self.num_envs
        self.s = np.zeros((n, ns))
        self.dl = np.zeros((n, self.delay))
        self.u_prev = np.zeros(n)
        self.p_prev = np.zeros(n)
        self.warm = np.zeros((n, lay.m))
        self.d_prev = np.zeros(n)
        # The rigid reference's exact steps over the horizon (see _rigid_reference).
        rg, hz = self.plant.rigid, lay.horizon
        decay = np.exp(-rg.damping / rg.inertia * self.period)
        k = np.arange(hz + 1)
        self.rigid_free = decay**k
        lag = k[:, None] - 1 - np.arange(hz)[None, :]
        self.rigid_forced = np.where(lag >= 0, decay ** np.maximum(lag, 0), 0.0) * (1.0 - decay) / rg.damping
        self.solve_times: list[float] = []

    def _blocks(self) -> tuple[int, ...]:
        """The default move blocking of this task."""
        return self.BLOCKS[self.family]

    def _meas_row(self, name: str, m: Mode) -> np.ndarray:
        """Row of a measured channel over ``s`` (none depends on the applied command)."""
        if name == "jerk":
            row = _jerk_row(self.plant, m.ac, m.bc, m.fc)
            if abs(row[self.ns]) > 1e-12:
                raise ValueError("the jerk output depends on the applied torque: the filter assumes not")
            return row[: self.ns]
        row = np.zeros(self.ns)
        row[:7] = self.plant.output_row(name)
        return row

    # -- episode state ---------------------------------------------------------------------

    def reset(self, obs: np.ndarray, mask: np.ndarray | None = None) -> None:
        obs = np.asarray(obs, dtype=float)
        rows = self._rows(mask)
        u0 = np.clip(self.col(obs, "prev_torque"), *self.limits)
        x = self.plant.steady_state(u0)
        x[:, ENGINE_SPEED] = x[:, TRANS_SPEED] = self.col(obs, "engine_speed")
        x[:, 5] = x[:, WHEEL_SPEED] = self.col(obs, "wheel_speed")
        s = np.zeros((self.num_envs, self.ns))
        s[:, :7] = x
        if self.i_te is not None:
            s[:, self.i_te] = u0
        self.s[rows] = s[rows]
        self.dl[rows] = u0[rows, None]
        self.u_prev[rows] = u0[rows]
        self.p_prev[rows] = u0[rows]
        self.warm[rows] = u0[rows, None]
        self.d_prev[rows] = np.clip(self.col(obs, "demand"), *self.limits)[rows]

    def _measure(self, obs: np.ndarray) -> np.ndarray:
        return np.stack([self.col(obs, c) for c in self.meas], axis=1)

    def _filter(self, obs: np.ndarray) -> None:
        """Predicts with the command applied over the last period, corrects with the measurements."""
        m = self.mode
        self.s = self.s @ m.ad.T + np.outer(self.p_prev, m.bd) + m.fd
        self.s += (self._measure(obs) - self.s @ self.cm.T) @ self.kgain.T

    # -- references ------------------------------------------------------------------------

    def _rigid_reference(self, obs: np.ndarray) -> np.ndarray:
        """TipIn: period means of the rigid driveline's acceleration under the previewed demand.

        The rigid speed now is recovered from ``accel_ref`` and the demand; over the horizon the
        rigid model ``J ω̇ = tr·d − b ω − drag`` is stepped exactly with the drag held at its value
        now (at most a few N·m), so the period mean of the acceleration is ``rw Δω / T``."""
        r, t = self.plant.rigid, self.period
        a0 = self.col(obs, "accel_ref")
        d0 = np.clip(self.col(obs, "demand"), *self.limits)
        w0 = _rigid_speed(r, a0, d0)
        drag = r.drag * w0 * np.abs(w0)
        dem = self._demand_preview(d0)  # (N, H) per period
        # ω_k = e^{−λkT} ω0 + Σ_{j<k} e^{−λ(k−1−j)T} (1 − e^{−λT})/b · force_j, as one product.
        force = r.tr * dem - drag[:, None]
        w = np.outer(w0, self.rigid_free) + force @ self.rigid_forced.T
        return r.rw * np.diff(w, axis=1) / t

    def _demand_preview(self, d0: np.ndarray) -> np.ndarray:
        """The demand over each period of the horizon: held, or (``demand_preview`` τ > 0 s) its
        present rate continued and fading, ``d0 + ḋ0 τ (1 − e^{−t/τ})``, within the limits."""
        h = self.layout.horizon
        if self.demand_tau <= 0.0:
            return np.broadcast_to(d0[:, None], (self.num_envs, h))
        rate = (d0 - self.d_prev) / self.period
        tm = (np.arange(h) + 0.5) * self.period
        ramp = self.demand_tau * -np.expm1(-tm / self.demand_tau)
        return np.clip(d0[:, None] + rate[:, None] * ramp[None, :], *self.limits)

    def reference(self, obs: np.ndarray) -> np.ndarray:
        """The tracked signal's reference over each period of the horizon ``(N, H)``."""
        h, t = self.layout.horizon, self.period
        if self.family == "TipIn":
            return self._rigid_reference(obs)
        v0, v5, v1 = (self.col(obs, c) for c in ("speed_ref", "speed_ref_0p5s", "speed_ref_1s"))
        tm = (np.arange(h) + 0.5) * t
        a = np.clip(tm / 0.5, 0.0, 1.0)[None, :]
        b = np.clip((tm - 0.5) / 0.5, 0.0, 1.0)[None, :]
        return v0[:, None] + (v5 - v0)[:, None] * a + (v1 - v5)[:, None] * b

    # -- control ---------------------------------------------------------------------------

    def theta(self) -> np.ndarray:
        """The QP's parameter ``θ = [s, delay line, u_prev, 1]`` per instance ``(N, nθ)``."""
        one = np.ones((self.num_envs, 1))
        return np.concatenate([self.s, self.dl, self.u_prev[:, None], one], axis=1)

    def _shifted(self) -> np.ndarray:
        """The previous solution one period on (each block's value at its new first period)."""
        lay = self.layout
        u = self.warm @ lay.expand.T  # (N, H)
        u = np.concatenate([u[:, 1:], u[:, -1:]], axis=1)
        starts = np.cumsum((0,) + lay.blocks[:-1])
        return u[:, starts]

    def _solve(self, obs: np.ndarray) -> np.ndarray:
        theta, ref = self.theta(), self.reference(obs)
        q = 2.0 * (theta @ self.ft.T + ref @ self.fr.T)
        return self.qp.solve(q, self.u_prev, self._shifted())[0]

    def _project(self, u: np.ndarray) -> np.ndarray:
        """The command within the limits and the rate limit, as the env will apply it (float32)."""
        lo, hi = self.limits
        u = np.clip(u, np.maximum(lo, self.u_prev - self.step_limit), np.minimum(hi, self.u_prev + self.step_limit))
        a = self.to_action(u)[:, 0].astype(float)
        return lo + (a + 1.0) * 0.5 * (hi - lo)

    def torque(self, obs: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        self._filter(obs)
        sol = self._solve(obs)
        self.warm = sol
        u = self._project(sol[:, 0])
        # The delay line: the head is applied this period; the new command joins the tail.
        if self.delay:
            self.p_prev = self.dl[:, 0].copy()
            self.dl = np.concatenate([self.dl[:, 1:], u[:, None]], axis=1)
        else:
            self.p_prev = u
        self.u_prev = u
        self.d_prev = np.clip(self.col(obs, "demand"), *self.limits)
        self.solve_times.append((time.perf_counter() - t0) / self.num_envs)
        return u

    # -- introspection (tests, reports) ----------------------------------------------------

    def predict(self, theta: np.ndarray, blocked: np.ndarray) -> np.ndarray:
        """Predicted states ``(H+1, ns)`` from one instance's ``θ`` under blocked commands ``U (M,)``:
        the prediction matrices the QP is built on."""
        return np.einsum("kst,t->ks", self.st, theta) + np.einsum("ksm,m->ks", self.su, blocked)

    def time_summary(self) -> dict[str, float | bool]:
        return solve_time_summary(self.solve_times, self.period)


#: Backlash modes of ``HybridMPC``: contact on the coast side, the gap, contact on the drive side.
NEG, GAP, POS = 0, 1, 2


class HybridMPC(MPC):
    """Backlash-aware MPC: a piecewise-affine model switching between contact and gap while the
    estimated backlash twist is inside the gap (see the module docstring).

    The gap mode is the linear twin with the backlash spring at the gap's stiffness,
    ``LinearPlant.nominal(params={"Kbl": M1bl})``; contact is the twin at ``Kbl = M2bl`` with the
    spring law's offset (``M2bl (Δθ ∓ αbl) ± M1bl αbl``) as a drift through the twin's backlash
    column. The state is in plant coordinates (the backlash twist is the true one, the gap at
    ``|Δθ| < αbl``). The plan applied is the linear MPC's (``self.linear``, its own filter and
    horizon) unless a crossing plan's PWA rollout is clearly cheaper (``MARGIN``, ``MIN_GAIN``).
    With the compensator this is ``MPC`` (the compensated plant is the twin).

    :param adapt_gap: adapt each instance's half-gap estimate at the contacts it sees (default on).
    Other parameters as ``MPC``.
    """

    name = "MPC-hybrid"
    #: A shorter SpeedTracking horizon (0.75 s) than ``MPC``'s for the crossing plans and the
    #: rollouts (a Python loop over the horizon's periods; the linear plan keeps its 1 s).
    BLOCKS = {**BLOCKS, "SpeedTracking": (1, 1, 1, 2, 2, 3, 5, 5, 10, 20, 25)}
    #: Substeps per period of the filter's prediction.
    SUBSTEPS = 10
    #: An acceleration innovation beyond this many noise stds plus this [m/s²], in the gap, is a contact.
    CONTACT_SIGMAS = 4.0
    CONTACT_ACCEL = 0.15
    #: Periods from entering the gap to the landing a plan is given when it predicts none.
    LANDING = 15
    #: A crossing plan replaces the linear MPC's only if its rollout costs at most (1 − MARGIN)
    #: times the linear plan's and MIN_GAIN less (cost units: the reward's, per horizon).
    MARGIN = 0.1
    MIN_GAIN = 0.01
    #: Periods ahead within which the linear plan's lash-torque reversal starts the LTV search.
    SEARCH_WITHIN = 20
    #: Landing periods tried around the planned one, per family (two for the long SpeedTracking
    #: episodes, whose cost the search would otherwise dominate: the planned one and 3 earlier, as
    #: a landing is never postponed).
    SHIFTS = {"TipIn": (0, -3, 3), "SpeedTracking": (0, -3)}
    #: Instances searched per period at most (the most urgent), all in one candidate QP, per family.
    CHUNK = {"TipIn": 8, "SpeedTracking": 4}
    #: OSQP settings of the candidates (looser: the rollout, not the QP, ranks them).
    CANDIDATE_OSQP = {"eps_abs": 1e-4, "eps_rel": 1e-4}
    #: Weight pulling a plan's twist onto the contact point at its landing [per rad²], and the
    #: depth [rad] it aims past the contact point (a landing aimed exactly at it can hover short).
    LANDING_WEIGHT = 1e4
    LANDING_DEPTH = 0.002

    def __init__(self, spec: dict[str, Any], num_envs: int, adapt_gap: bool = True, **kw: Any) -> None:
        super().__init__(spec, num_envs, **kw)
        self.adapt_gap = bool(adapt_gap)
        n, h = self.num_envs, self.layout.horizon
        self.mode_now = np.full(n, POS)
        self.mode_seq = np.full((n, h), POS)
        self.ltv_rows: list[int] = []  # instances solved along a non-contact mode sequence, per period
        self.hybrid = not self.compensator
        if not self.hybrid:
            return
        import driveline_env

        prm = driveline_env.params(self.plant.params)
        self.alpha = float(prm["alpha_bl"])
        m1, m2 = float(prm["M1bl"]), float(prm["M2bl"])
        contact = LinearPlant.nominal({**self.plant.params, "Kbl": m2})
        gap = LinearPlant.nominal({**self.plant.params, "Kbl": m1})
        # Contact: Tts = M2bl Δθ ∓ (M2bl − M1bl) αbl, i.e. the twin's backlash column times the offset δ.
        self.delta = self.alpha * (1.0 - m1 / m2)
        drift = contact.A[:, BACKLASH_TWIST] * self.delta
        w, lag, per = self.weights, self.lag_tau, self.period
        self.modes = (
            _mode(contact, lag, drift, self.track_row, w, per),
            _mode(gap, lag, None, self.track_row, w, per),
            _mode(contact, lag, -drift, self.track_row, w, per),
        )
        # The filter steps the piecewise-affine model in substeps, so that a contact made or lost
        # within a period is not seen a period late (the twist inside the gap is observed only there).
        subs = [_discretize(m.ac, m.bc, m.fc, per / self.SUBSTEPS) for m in self.modes]
        self.f_ad, self.f_bd, self.f_fd = (np.stack([x[i] for x in subs]) for i in range(3))
        self.m_ad = np.stack([m.ad for m in self.modes])
        self.m_bd = np.stack([m.bd for m in self.modes])
        self.m_fd = np.stack([m.fd for m in self.modes])
        self.m_w = np.stack([m.w for m in self.modes])
        # Per mode, [W | Gᵀ] with G the period map on z = [s, p, r, 1] (the rollout's one product).
        g = np.zeros((3, self.ns + 3, self.ns))
        g[:, : self.ns] = self.m_ad.transpose(0, 2, 1)
        g[:, self.ns] = self.m_bd
        g[:, self.ns + 2] = self.m_fd
        self.m_roll = np.concatenate([self.m_w, g], axis=2).transpose(1, 0, 2).reshape(self.ns + 3, -1)
        # The same per substep, for the rollout's periods in which a contact is made or lost.
        g = np.zeros((3, self.ns + 3, self.ns))
        g[:, : self.ns] = self.f_ad.transpose(0, 2, 1)
        g[:, self.ns] = self.f_bd
        g[:, self.ns + 2] = self.f_fd
        sub_w = np.stack([_period_weight(m.ac, m.bc, m.fc, m.q, per / self.SUBSTEPS) for m in self.modes])
        self.sub_roll = np.concatenate([sub_w, g], axis=2).transpose(1, 0, 2).reshape(self.ns + 3, -1)
        # Measurement rows and offsets per mode (the jerk depends on the backlash torque).
        ns = self.ns
        self.m_c = np.stack([np.array([self._meas_row(c, m) for c in self.meas]) for m in self.modes])
        jerk = self.meas.index("jerk") if "jerk" in self.meas else None
        self.m_c0 = np.zeros((3, len(self.meas)))
        if jerk is not None:
            for i, m in enumerate(self.modes):
                self.m_c0[i, jerk] = _jerk_row(self.plant, m.ac, m.bc, m.fc)[ns + 2]
        self.m_q = np.empty((3, ns, ns))
        for i, m in enumerate(self.modes):
            g = m.ad[:, self.i_d].copy()
            g[self.i_d] = 0.0
            self.m_q[i] = self.sigmas[0] ** 2 * np.outer(g, g) + 1e-10 * np.eye(ns)
            self.m_q[i, self.i_d, self.i_d] += self.sigmas[1] ** 2
        self.cov = np.broadcast_to(self.p_prior, (n, ns, ns)).copy()
        self.alpha_hat = np.full(n, self.alpha)
        # The LTV candidates near the gap (``SHIFTS`` per instance, ``CHUNK`` instances at a time)
        # are one more block-diagonal OSQP problem.
        settings = {**OSQP_SETTINGS, **self.CANDIDATE_OSQP, **(kw.get("osqp_settings") or {})}
        self.shifts = self.SHIFTS[self.family]
        self.chunk = self.CHUNK[self.family]
        self.cqp = BatchQP(2.0 * self.hc, len(self.shifts) * min(n, self.chunk), self.limits, self.step_limit, settings)
        # The linear MPC (its own filter and horizon): the plan applied unless a crossing plan's
        # rollout shows a clear gain over it.
        self.linear = MPC(spec, n, **kw)
        lin = self.linear.layout
        starts = np.cumsum((0,) + self.layout.blocks[:-1])
        self.to_blocks = lin.expand[np.minimum(starts, lin.horizon - 1)]  # linear blocks → ours
        self.land_at = np.full(n, -1)  # the period a gap crossing is due to land (−1: none planned)
        self.leave_at = np.full(n, -1)  # the period a planned crossing leaves contact (−1: none)
        self.steps = 0

    def _blocks(self) -> tuple[int, ...]:
        # With the compensator this is ``MPC``, horizon included.
        return MPC.BLOCKS[self.family] if self.compensator else self.BLOCKS[self.family]

    # -- modes -----------------------------------------------------------------------------

    def classify(self, twist: np.ndarray, alpha: np.ndarray | None = None) -> np.ndarray:
        """The backlash mode of each twist [rad] (``alpha``: the half-gaps, default the estimates)."""
        a = self.alpha_hat if alpha is None else alpha
        if np.ndim(twist) == 2 and np.ndim(a) == 1:
            a = a[:, None]
        return np.where(twist >= a, POS, np.where(twist <= -a, NEG, GAP))

    def _rho(self) -> np.ndarray:
        """Per instance: the half-gap estimate over the nominal one (the drifts scale with it)."""
        return self.alpha_hat / self.alpha

    # -- episode state ---------------------------------------------------------------------

    def reset(self, obs: np.ndarray, mask: np.ndarray | None = None) -> None:
        super().reset(obs, mask)
        if not self.hybrid:
            return
        self.linear.reset(obs, mask)
        rows = self._rows(mask)
        # The twin's steady state in plant coordinates: the lash on the side its torque pushes.
        twist = self.s[:, BACKLASH_TWIST]
        side = np.where(np.abs(twist) < 1e-9, 0.0, np.sign(twist))
        self.alpha_hat[rows] = self.alpha
        self.land_at[rows] = -1
        self.leave_at[rows] = -1
        self.s[rows, BACKLASH_TWIST] += (side * self.delta)[rows]
        self.cov[rows] = self.p_prior
        self.mode_now[rows] = self.classify(self.s[:, BACKLASH_TWIST])[rows]

    def _filter(self, obs: np.ndarray) -> None:
        """Switched Kalman filter: predict with the mode of the estimate, correct with the mode
        of the prediction (per-instance covariance)."""
        if not self.hybrid:
            return super()._filter(obs)
        lin = self.linear
        # The linear MPC's filter, driven by the commands applied (ours).
        lin.p_prev, lin.u_prev, lin.dl, lin.d_prev = self.p_prev, self.u_prev, self.dl, self.d_prev
        lin._filter(obs)
        rho = self._rho()
        s = self.s
        modes = []
        for _ in range(self.SUBSTEPS):
            m = self.classify(s[:, BACKLASH_TWIST])
            modes.append(m)
            s = (
                np.matmul(self.f_ad[m], s[:, :, None])[:, :, 0]
                + self.f_bd[m] * self.p_prev[:, None]
                + self.f_fd[m] * rho[:, None]
            )
        # The period's transition: its mode's period map, or the substeps' product where it switched.
        modes = np.stack(modes)
        phi = self.m_ad[modes[0]]
        switched = np.flatnonzero((modes != modes[0]).any(axis=0))
        if switched.size:
            p = np.broadcast_to(np.eye(self.ns), (switched.size, self.ns, self.ns))
            for m in modes[:, switched]:
                p = np.matmul(self.f_ad[m], p)
            phi[switched] = p
        m = self.classify(self.s[:, BACKLASH_TWIST])
        cov = np.matmul(np.matmul(phi, self.cov), phi.transpose(0, 2, 1)) + self.m_q[m]
        m = self.classify(s[:, BACKLASH_TWIST])
        y = self._measure(obs)
        innov = y - np.einsum("nij,nj->ni", self.m_c[m], s) - self.m_c0[m] * rho[:, None]
        if self.adapt_gap and "accel" in self.meas:
            # A contact the gap model does not expect shows as an acceleration it cannot explain:
            # the lash is on that side now, so the half-gap is where the estimate stands.
            ia = self.meas.index("accel")
            hit = (m == GAP) & (
                np.abs(innov[:, ia]) > self.CONTACT_SIGMAS * np.sqrt(self.rn[ia, ia]) + self.CONTACT_ACCEL
            )
            if hit.any():
                side = np.sign(innov[hit, ia])
                self.alpha_hat[hit] = np.clip(np.abs(s[hit, BACKLASH_TWIST]), 0.4 * self.alpha, 1.6 * self.alpha)
                s[hit, BACKLASH_TWIST] = side * self.alpha_hat[hit]
                rho = self._rho()
                m = self.classify(s[:, BACKLASH_TWIST])
                innov = y - np.einsum("nij,nj->ni", self.m_c[m], s) - self.m_c0[m] * rho[:, None]
        c = self.m_c[m]
        pct = np.einsum("nij,nkj->nik", cov, c)
        gain = np.linalg.solve(np.einsum("nij,njk->nik", c, pct) + self.rn, pct.transpose(0, 2, 1)).transpose(0, 2, 1)
        self.s = s + np.einsum("nij,nj->ni", gain, innov)
        cov = cov - np.einsum("nij,njk->nik", gain, np.einsum("nij,njk->nik", c, cov))
        self.cov = 0.5 * (cov + cov.transpose(0, 2, 1))
        self.mode_now = self.classify(self.s[:, BACKLASH_TWIST])

    # -- control ---------------------------------------------------------------------------

    def theta(self) -> np.ndarray:
        th = super().theta()
        if self.hybrid:
            th[:, self.layout.i_one] = self._rho()
        return th

    def rollout(
        self, theta: np.ndarray, blocked: np.ndarray, ref: np.ndarray, rows: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cost and mode sequence ``(n,), (n, H)`` of blocked commands on the piecewise-affine
        model (the mode of each period from its starting twist): how candidates are compared.

        :param rows: the instance of each row (for its half-gap), default ``0 … n−1``."""
        lay = self.layout
        n = len(theta)
        alpha = self.alpha_hat if rows is None else self.alpha_hat[rows]
        p = theta @ lay.ptheta.T + blocked @ lay.pu.T
        u = blocked @ lay.expand.T
        cost = self.weights["torque_rate"] * (
            (u[:, 0] - theta[:, lay.i_prev]) ** 2 + np.sum(np.diff(u, axis=1) ** 2, axis=1)
        )
        ns, nz, h = self.ns, self.ns + 3, lay.horizon
        # z_k = [s_k, p_k, r_k, ρ]; one product per period gives each mode's stage weight times
        # z_k and next state (``self.m_roll``), of which each row takes its mode's.
        z = np.empty((h, n, nz))
        z[:, :, ns], z[:, :, ns + 1], z[:, :, ns + 2] = p.T, ref.T, theta[:, lay.i_one]
        wz = np.empty((h, n, nz))
        s = theta[:, :ns]
        seq = np.empty((n, h), dtype=int)
        pick = np.arange(n)
        nalpha = -alpha
        t = s[:, BACKLASH_TWIST]
        m = np.add(t > nalpha, t >= alpha, dtype=np.intp)
        refined = []
        for k in range(h):
            seq[:, k] = m
            z[k, :, :ns] = s
            out = (z[k] @ self.m_roll).reshape(n, 3, -1)[pick, m]
            wz[k], s = out[:, :nz], out[:, nz:]
            t = s[:, BACKLASH_TWIST]
            mn = np.add(t > nalpha, t >= alpha, dtype=np.intp)
            change = mn != m
            if change.any():
                # A contact made or lost within the period: the period in substeps, each in its
                # own mode (else the spring would engage, or pull, from the period's end or start).
                sw = change.nonzero()[0]
                zz, a, na, acc, i = z[k, sw], alpha[sw], nalpha[sw], np.zeros(len(sw)), np.arange(len(sw))
                for _ in range(self.SUBSTEPS):
                    t = zz[:, BACKLASH_TWIST]
                    o = (zz @ self.sub_roll).reshape(len(sw), 3, -1)[i, np.add(t > na, t >= a, dtype=np.intp)]
                    acc += np.einsum("ni,ni->n", o[:, :nz], zz)
                    zz[:, :ns] = o[:, nz:]
                refined.append((k, sw, acc / self.SUBSTEPS))
                s[sw] = zz[:, :ns]
                t = s[sw, BACKLASH_TWIST]
                mn[sw] = np.add(t > na, t >= a, dtype=np.intp)
            m = mn
        stage = np.einsum("kni,kni->kn", wz, z)
        for k, sw, v in refined:
            stage[k, sw] = v
        cost += stage.sum(axis=0)
        return cost, seq

    def _ltv(
        self, theta: np.ndarray, ref: np.ndarray, seqs: np.ndarray, land: np.ndarray, side: np.ndarray, rows: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hessians and linear terms ``(k, M, M), (k, M)`` of the LTV problems along ``seqs`` (rows
        of instances ``rows``), with the landing pulled onto the contact point:
        ``LANDING_WEIGHT·(Δθ_k2 ∓ (α + LANDING_DEPTH))²`` at period ``land`` on ``side``, so that
        a plan lands where its sequence says."""
        hc, ft, fr, st, su = condense(
            self.layout, self.m_ad[seqs], self.m_bd[seqs], self.m_fd[seqs], self.m_w[seqs], self.weights["torque_rate"]
        )
        q = 2.0 * (np.einsum("nmt,nt->nm", ft, theta) + np.einsum("nmk,nk->nm", fr, ref))
        i = np.arange(len(seqs))
        a = su[i, land, BACKLASH_TWIST]  # (k, M)
        c = np.einsum("nt,nt->n", st[i, land, BACKLASH_TWIST], theta)
        target = np.where(side == POS, 1.0, -1.0) * (self.alpha_hat[rows] + self.LANDING_DEPTH)
        w = self.LANDING_WEIGHT
        return 2.0 * (hc + w * a[:, :, None] * a[:, None, :]), q + 2.0 * w * a * (c - target)[:, None]

    def _plans(self, seq: np.ndarray, rows: np.ndarray, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A one-crossing plan ``(k1, k2, side)`` from each predicted sequence ``seq (k, H)``: the
        present mode until the prediction leaves it (``k1``), the gap, then contact on ``side``
        from the landing (``k2``) on. The landing period and side are the prediction's; with none
        predicted, ``LANDING`` periods after leaving and the side the reference's wheel torque
        points to. A crossing under way is never postponed: the departure and landing the kept
        plan gave it (``leave_at``, ``land_at``; in the gap a landing is due ``LANDING`` periods
        after it is first needed) are the latest ones allowed."""
        h = self.layout.horizon
        m0 = self.mode_now[rows]
        k = np.arange(h)[None, :]
        leaves = seq != m0[:, None]
        k1 = np.where(m0 == GAP, 0, np.where(leaves.any(axis=1), leaves.argmax(axis=1), 1))
        lands = (seq != GAP) & leaves & (k >= k1[:, None])
        has = lands.any(axis=1)
        k2 = np.where(has, lands.argmax(axis=1), k1 + self.LANDING)
        side = np.where(has, seq[np.arange(len(rows)), np.minimum(k2, h - 1)], self._needed_side(obs)[rows])
        gone = self.leave_at[rows] - self.steps
        k1 = np.where((m0 != GAP) & (self.leave_at[rows] >= 0), np.clip(np.minimum(k1, gone), 1, None), k1)
        fresh = (m0 == GAP) & (self.land_at[rows] < 0)
        self.land_at[rows[fresh]] = self.steps + k2[fresh]
        due = self.land_at[rows] - self.steps
        k2 = np.where(self.land_at[rows] >= 0, np.minimum(k2, due), k2)
        return k1, np.clip(k2, k1 + 1, h - 1), side

    def _crossing(self, rows: np.ndarray, k1: np.ndarray, k2: np.ndarray, side: np.ndarray) -> np.ndarray:
        """Mode sequences: the present mode (of instances ``rows``) before ``k1``, the gap, contact
        on ``side`` from ``k2``."""
        k = np.arange(self.layout.horizon)[None, :]
        out = np.where(k < k1[:, None], self.mode_now[rows][:, None], GAP)
        return np.where(k >= k2[:, None], side[:, None], out)

    def _needed_side(self, obs: np.ndarray) -> np.ndarray:
        """The contact side of the wheel torque that follows the reference: the sign of
        ``ω̇w − (A_ww + A_wc)·ωw`` (the twin's wheel row: its own damping over its inertia), with
        the reference's acceleration (TipIn) or the one that reaches the 0.5 s preview."""
        a = self.plant.A
        if self.family == "TipIn":
            accel = self.col(obs, "accel_ref")
        else:
            accel = (self.col(obs, "speed_ref_0p5s") - self.col(obs, "vehicle_speed")) / 0.5
        torque = accel / self.plant.rw - (a[WHEEL_SPEED, WHEEL_SPEED] + a[WHEEL_SPEED, COUPLING_SPEED]) * self.col(
            obs, "wheel_speed"
        )
        return np.where(torque >= 0.0, POS, NEG)

    def _solve(self, obs: np.ndarray) -> np.ndarray:
        if not self.hybrid:
            return super()._solve(obs)
        self.steps += 1
        theta, ref, warm = self.theta(), self.reference(obs), self._shifted()
        h = self.layout.horizon
        # The linear MPC's plan (its own filter, horizon and warm start), in our blocks: applied
        # unless a crossing plan's rollout is clearly cheaper.
        lin = self.linear
        lin_theta = lin.theta()
        q = 2.0 * (lin_theta @ lin.ft.T + lin.reference(obs) @ lin.fr.T)
        lin.warm = lin.qp.solve(q, lin.u_prev, lin._shifted())[0]
        base = lin.warm @ self.to_blocks.T
        sol = base.copy()
        m0 = self.mode_now
        seq = np.broadcast_to(m0[:, None], (self.num_envs, h)).copy()
        # Searched: the instances in the gap, those whose linear plan reverses the lash torque (the
        # twin's twist changes sign) within SEARCH_WITHIN periods, and those leaving as planned.
        tw = lin_theta @ lin.st[1:, BACKLASH_TWIST].T + lin.warm @ lin.su[1:, BACKLASH_TWIST].T
        out = np.where(m0 == POS, 1.0, -1.0)[:, None] * tw < 0.0
        leave = np.where(m0 == GAP, 0, np.where(out.any(axis=1), out.argmax(axis=1), h))
        leave = np.where(self.leave_at >= 0, np.minimum(leave, np.maximum(self.leave_at - self.steps, 0)), leave)
        rows = np.flatnonzero(leave < self.SEARCH_WITHIN)
        if rows.size > self.chunk:
            # A budget: the CHUNK most urgent (in the gap, or leaving soonest) are searched; the
            # others keep the linear plan this period.
            rows = np.sort(rows[np.argsort(leave[rows], kind="stable")][: self.chunk])
        # A departure is due only in contact, a landing only in the gap or with a departure due.
        off = ~np.isin(np.arange(self.num_envs), rows)
        self.leave_at[off | (m0 == GAP)] = -1
        self.land_at[off | ((m0 != GAP) & (self.leave_at < 0))] = -1
        self.ltv_rows = rows.tolist()
        if rows.size:
            n, c = len(rows), len(self.shifts)
            th, rf, mr = theta[rows], ref[rows], m0[rows]
            # The crossing the kept plan's rollout predicted, one period on; else where the linear
            # plan reverses the lash torque.
            last = np.concatenate([self.mode_seq[rows, 1:], self.mode_seq[rows, -1:]], axis=1)
            lin_seq = np.where(np.arange(h)[None, :] < leave[rows][:, None], mr[:, None], GAP)
            crossing = (last[:, 0] == mr) & ((last != mr[:, None]).any(axis=1) | (mr == GAP))
            src = np.where(crossing[:, None], last, lin_seq)
            k1, k2, side = self._plans(src, rows, obs)
            # The landings tried (a shifted one clipped onto another is left out), all candidates
            # in one QP (``rows`` is at most ``CHUNK`` instances).
            land = np.concatenate([np.clip(k2 + d, k1 + 1, h - 1) for d in self.shifts])
            at = np.tile(np.arange(n), c)
            new = np.r_[np.ones(n, dtype=bool), land[n:] != np.tile(land[:n], c - 1)]
            land, at = land[new], at[new]
            inst, k = rows[at], len(at)
            hess, lq = self._ltv(th[at], rf[at], self._crossing(inst, k1[at], land, side[at]), land, side[at], inst)
            self.cqp.set_hessians(np.arange(k), hess)
            qq = np.zeros((self.cqp.n, self.layout.m))
            qq[:k] = lq
            u_last = np.full(self.cqp.n, 0.5 * sum(self.limits))
            u_last[:k] = self.u_prev[inst]
            first = np.full((self.cqp.n, self.layout.m), 0.5 * sum(self.limits))
            first[:k] = warm[inst]
            u, ok = self.cqp.solve(qq, u_last, first)
            cands = u[:k] if ok else warm[inst]
            # The linear plan and the candidates, rolled out on the PWA model.
            cc, cs = self.rollout(
                th[np.r_[np.arange(n), at]],
                np.concatenate([base[rows], cands]),
                rf[np.r_[np.arange(n), at]],
                np.r_[rows, inst],
            )
            cost, seq[rows], cc, cs = cc[:n], cs[:n], cc[n:], cs[n:]
            # Each instance's cheapest candidate (sorted by instance, then cost; shift 0 is always there).
            order = np.lexsort((cc, at))
            pick = order[np.r_[True, at[order][1:] != at[order][:-1]]]
            win = cc[pick] < np.minimum((1.0 - self.MARGIN) * cost, cost - self.MIN_GAIN)
            sol[rows[win]], seq[rows[win]] = cands[pick[win]], cs[pick[win]]
            # The crossing planned follows the kept plan: never later while a crossing plan is
            # applied, the linear plan's own otherwise; a kept plan that stays in contact cancels it.
            kept = seq[rows]
            lands = (kept != GAP) & (np.cumsum(kept == GAP, axis=1) > 0)
            hit = lands.any(axis=1)
            cross = (mr != GAP) & hit
            dep, new = self.steps + (kept != mr[:, None]).argmax(axis=1), self.steps + lands.argmax(axis=1)
            was = self.leave_at[rows]
            self.leave_at[rows] = np.where(cross, np.where(win & (was >= 0), np.minimum(was, dep), dep), -1)
            was = self.land_at[rows]
            new = np.where(win & (was >= 0), np.minimum(new, was), new)
            self.land_at[rows] = np.where(hit & ((mr == GAP) | cross), new, np.where(mr == GAP, was, -1))
        self.mode_seq = seq
        return sol


#: The MPC controllers by name (``evaluate.controller_factories`` adds them to the benchmark).
MPC_CONTROLLERS: dict[str, type[Controller]] = {c.name: c for c in (MPC, HybridMPC)}
