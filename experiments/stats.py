"""The statistics of the evaluation report: rank correlations, AUC, score bins, bootstrap intervals.

Pure numpy/scipy, no simulator: every function takes plain arrays, so the report's numbers can be
checked by hand on small inputs (tests/experiments/test_stats.py).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.stats import rankdata

N_SCORE_BINS = 10
"""[diss. 8.1.1] the score domain [0, 1] in ten levels 0-0.1, 0.1-0.2, ..., 0.9-1."""


def spearman(x, y) -> float:
    """Spearman's rho of two equal-length samples; NaN when either is constant or shorter than 3."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.shape != y.shape:
        raise ValueError(f"spearman needs equal-length samples, got {x.shape} and {y.shape}")
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    return float(np.corrcoef(rankdata(x), rankdata(y))[0, 1])   # Pearson of the ranks (ties averaged)


def auc(score, positive) -> float:
    """Area under the ROC curve of ``score`` predicting ``positive`` (Mann-Whitney U / n1 n0, ties
    counted half); NaN without both classes."""
    score, positive = np.asarray(score, float), np.asarray(positive, bool)
    ok = np.isfinite(score)
    score, positive = score[ok], positive[ok]
    n1, n0 = int(positive.sum()), int((~positive).sum())
    if n1 == 0 or n0 == 0:
        return float("nan")
    ranks = rankdata(score)
    return float((ranks[positive].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def score_bin(score, n_bins: int = N_SCORE_BINS) -> np.ndarray:
    """Index of each score's level: [0, 1/n) -> 0, ..., [(n-1)/n, 1] -> n - 1 (1.0 in the top bin)."""
    s = np.asarray(score, float)
    if np.any(~np.isfinite(s)) or np.any((s < 0) | (s > 1)):
        raise ValueError("scores must be finite and in [0, 1]")
    return np.minimum((s * n_bins).astype(int), n_bins - 1)


def quantile_bin(score, n_bins: int = N_SCORE_BINS) -> np.ndarray:
    """Index of each score's equal-count bin (its rank decile), for scorers that are not in [0, 1]."""
    s = np.asarray(score, float)
    return np.minimum((rankdata(s, method="average") - 1) * n_bins // max(len(s), 1), n_bins - 1).astype(int)


@dataclass(frozen=True)
class Bins:
    """Per score bin: trials, held rate, and the mean movement of the held grasps (NaN where none)."""

    count: np.ndarray
    held_rate: np.ndarray
    movement: np.ndarray
    mean_score: np.ndarray

    def spearman(self) -> float:
        """Spearman over the populated bins: bin order against held rate (the Fig. 8.2 trend)."""
        ok = self.count > 0
        return spearman(np.flatnonzero(ok), self.held_rate[ok])


def bins(bin_index, score, held, movement, n_bins: int = N_SCORE_BINS) -> Bins:
    bin_index, held = np.asarray(bin_index, int), np.asarray(held, bool)
    score, movement = np.asarray(score, float), np.asarray(movement, float)
    count = np.bincount(bin_index, minlength=n_bins).astype(int)
    held_rate = np.full(n_bins, np.nan)
    moved = np.full(n_bins, np.nan)
    mean_score = np.full(n_bins, np.nan)
    for b in range(n_bins):
        sel = bin_index == b
        if sel.any():
            held_rate[b] = held[sel].mean()
            mean_score[b] = score[sel].mean()
            if (sel & held).any():
                moved[b] = movement[sel & held].mean()
    return Bins(count, held_rate, moved, mean_score)


def bootstrap_ci(metrics: Callable[[np.ndarray], dict[str, float]], n: int, rng: np.random.Generator,
                 resamples: int = 1000, level: float = 0.95) -> dict[str, tuple[float, float]]:
    """Percentile interval of each of ``metrics(indices)`` over ``resamples`` draws of n trial indices
    with replacement (trials as the unit); NaN draws (a constant resample) are left out."""
    draws = [metrics(rng.integers(0, n, n)) for _ in range(resamples)]
    out = {}
    for key in draws[0] if draws else ():
        values = np.array([d[key] for d in draws], float)
        values = values[np.isfinite(values)]
        if len(values) == 0:
            out[key] = (float("nan"), float("nan"))
        else:
            lo, hi = np.percentile(values, [50 * (1 - level), 50 * (1 + level)])
            out[key] = (float(lo), float(hi))
    return out
