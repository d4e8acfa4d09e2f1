"""The benchmark's statistics, after ``rliable`` (Agarwal et al., "Deep RL at the edge of the
statistical precipice", NeurIPS 2021): the interquartile mean (IQM) of a row's episode scores with
a 95 % bootstrap confidence interval, the probability of improvement of one row over another with
its interval, and performance profiles.

A row's runs are its random episodes, pooled over seed blocks and (for agents) training seeds:
each episode is one run of a one-task score matrix (runs × 1), so rliable's stratified bootstrap
is the plain bootstrap of the episodes. The point estimates are rliable's own functions
(``metrics.aggregate_iqm``, ``metrics.probability_of_improvement``); the intervals are the same
percentile bootstrap as ``rliable.library.get_interval_estimates``, vectorised (rliable's loop
over replications costs about 0.25 ms each, half a second per interval, minutes per table;
``tests/test_stats.py`` holds the two within a tolerance). The named scenarios are cases, not
samples of the suite, and are reported one by one (``benchmark``). Every call seeds its own
generator, so a table is reproducible bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from rliable import library as rly
from rliable import metrics
from scipy.stats import trim_mean

#: Bootstrap replications per interval (rliable's default is 50 000 for the aggregate metrics).
REPS = 20_000
#: The confidence level of every interval.
LEVEL = 0.95


def _scores(x: Sequence[float]) -> np.ndarray:
    v = np.asarray(x, dtype=float).ravel()
    if v.size == 0 or not np.isfinite(v).all():
        raise ValueError(f"scores must be finite and not empty (got {v.size}, all finite: {np.isfinite(v).all()})")
    return v


def _percentiles(samples: np.ndarray) -> tuple[float, float]:
    lo, hi = np.percentile(samples, [50 * (1 - LEVEL), 50 * (1 + LEVEL)])
    return float(lo), float(hi)


def iqm(x: Sequence[float]) -> float:
    """The interquartile mean: the mean of the middle 50 % of the scores (rliable's IQM)."""
    return float(metrics.aggregate_iqm(_scores(x).reshape(-1, 1)))


def iqm_interval(x: Sequence[float], seed: int = 0, reps: int = REPS) -> tuple[float, float, float]:
    """``(IQM, lower, upper)``: the IQM and its 95 % percentile-bootstrap interval."""
    v = _scores(x)
    idx = np.random.default_rng(seed).integers(0, v.size, (reps, v.size))
    return (iqm(v), *_percentiles(trim_mean(v[idx], 0.25, axis=1)))


def improvement(x: Sequence[float], y: Sequence[float], seed: int = 0, reps: int = REPS) -> tuple[float, float, float]:
    """``(P, lower, upper)``: the probability that an episode of ``x`` scores higher than one of
    ``y`` (ties count half: the Mann-Whitney U statistic over all pairs, rliable's
    ``probability_of_improvement``) and its 95 % interval, each row's episodes resampled
    independently as rliable does."""
    a, b = _scores(x), _scores(y)
    point = float(metrics.probability_of_improvement(a.reshape(-1, 1), b.reshape(-1, 1)))
    pairs = (a[:, None] > b[None, :]) + 0.5 * (a[:, None] == b[None, :])
    rng = np.random.default_rng(seed)
    # A resample as counts per episode: P_r = cx_r · pairs · cy_r / (n m).
    cx, cy = (_counts(rng.integers(0, n, (reps, n)), n) for n in (a.size, b.size))
    samples = ((cx @ pairs) * cy).sum(axis=1) / (a.size * b.size)
    return (point, *_percentiles(samples))


def _counts(idx: np.ndarray, n: int) -> np.ndarray:
    """(reps, n) resampled indices → how often each episode is drawn per replication."""
    reps = idx.shape[0]
    return np.bincount((idx + n * np.arange(reps)[:, None]).ravel(), minlength=reps * n).reshape(reps, n)


def profiles(scores: dict[str, Sequence[float]], taus: np.ndarray) -> dict[str, np.ndarray]:
    """Performance profiles (rliable's ``create_performance_profile``): per row the fraction of its
    episodes with a score above each ``tau``."""
    prof, _ = rly.create_performance_profile({k: _scores(v).reshape(-1, 1) for k, v in scores.items()}, taus, reps=1)
    return {k: np.asarray(v) for k, v in prof.items()}
