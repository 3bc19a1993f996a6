"""The report's statistics on inputs small enough to check by hand."""
from __future__ import annotations

import numpy as np
import pytest

from experiments.stats import auc, bins, bootstrap_ci, quantile_bin, score_bin, spearman


def test_spearman_of_monotone_reversed_and_constant_samples():
    x = np.array([0.1, 0.4, 0.2, 0.9, 0.5])
    assert spearman(x, x ** 3) == pytest.approx(1.0)
    assert spearman(x, -x) == pytest.approx(-1.0)
    assert np.isnan(spearman(x, np.ones(5)))
    assert spearman([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(0.8)   # 1 - 6 * 2 / (4 * 15)
    with pytest.raises(ValueError, match="equal-length"):
        spearman([1, 2, 3], [1, 2])


def test_auc_counts_pairs_ordered_by_score_ties_half():
    assert auc([0.1, 0.2, 0.8, 0.9], [False, False, True, True]) == pytest.approx(1.0)
    assert auc([0.9, 0.8, 0.2, 0.1], [False, False, True, True]) == pytest.approx(0.0)
    # positives 0.5, 0.7; negatives 0.5, 0.6: pairs (0.5 vs 0.5) half, (0.5 vs 0.6) 0, (0.7 vs both) 2
    assert auc([0.5, 0.7, 0.5, 0.6], [True, True, False, False]) == pytest.approx(2.5 / 4)
    assert np.isnan(auc([0.1, 0.2], [True, True]))


def test_score_bins_are_the_ten_levels_with_one_in_the_top():
    assert score_bin([0.0, 0.0999, 0.1, 0.55, 0.9, 1.0]).tolist() == [0, 0, 1, 5, 9, 9]
    with pytest.raises(ValueError):
        score_bin([1.2])
    assert sorted(np.bincount(quantile_bin(np.arange(20.0)))) == [2] * 10


def test_bins_hold_rates_and_the_movement_of_held_grasps_only():
    b = bins([0, 0, 1, 1], [0.05, 0.06, 0.15, 0.12], [False, True, True, True], [0.9, 0.4, 0.2, 0.0])
    assert b.count[:2].tolist() == [2, 2] and b.count[2:].sum() == 0
    assert b.held_rate[:2].tolist() == [0.5, 1.0]
    assert b.movement[:2] == pytest.approx([0.4, 0.1])
    assert np.isnan(b.held_rate[2])
    assert b.spearman() is not None


def test_bootstrap_interval_brackets_the_full_sample_value():
    rng = np.random.default_rng(0)
    x = rng.normal(size=200)
    y = x + rng.normal(scale=0.5, size=200)
    ci = bootstrap_ci(lambda i: {"rho": spearman(x[i], y[i])}, len(x), rng, resamples=300)["rho"]
    assert ci[0] < spearman(x, y) < ci[1] and ci[1] - ci[0] < 0.2
