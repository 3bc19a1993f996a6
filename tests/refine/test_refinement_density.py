"""The binned Gaussian KDE of sec. 6.1.1 against scikit-learn's KernelDensity."""
from __future__ import annotations

import numpy as np
import pytest
from sklearn.neighbors import KernelDensity

from services.refine.refinement.density import GRID_RAD, density, main_centre, smallest_centre
from services.refine.refinement.params import KDE_BANDWIDTH_RAD, KDE_GRID_STEP_RAD


def _local_maxima(d: np.ndarray) -> np.ndarray:
    padded = np.r_[0.0, d, 0.0]
    return np.flatnonzero((padded[1:-1] > padded[:-2]) & (padded[1:-1] >= padded[2:]) & (d > 0.2 * d.max()))


@pytest.mark.parametrize("seed", range(5))
def test_density_has_the_shape_and_centres_of_sklearns(seed):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-1.2, 1.2, 3)
    angles = np.concatenate([rng.normal(c, 0.04, rng.integers(5, 25)) for c in centres])
    angles = np.clip(angles, -np.pi / 2, np.pi / 2)
    ours = density(angles[None])[0]
    kde = KernelDensity(kernel="gaussian", bandwidth=KDE_BANDWIDTH_RAD).fit(angles[:, None])
    theirs = np.exp(kde.score_samples(GRID_RAD[:, None]))
    # same curve up to a constant factor and the binning (at most half a grid step)
    assert np.max(np.abs(ours / ours.max() - theirs / theirs.max())) < 0.06
    ours_peaks, theirs_peaks = GRID_RAD[_local_maxima(ours)], GRID_RAD[_local_maxima(theirs)]
    assert len(ours_peaks) == len(theirs_peaks)
    assert np.max(np.abs(ours_peaks - theirs_peaks)) <= KDE_GRID_STEP_RAD + 1e-12


def test_smallest_centre_is_the_cluster_nearest_zero_and_main_centre_the_densest():
    rng = np.random.default_rng(0)
    angles = np.concatenate([rng.normal(0.10, 0.01, 8), rng.normal(0.70, 0.01, 20)])
    assert smallest_centre(angles[None])[0] == pytest.approx(0.10, abs=0.02)
    assert main_centre(angles[None])[0] == pytest.approx(0.70, abs=0.02)


def test_a_single_stray_angle_is_no_cluster():
    angles = np.r_[np.full(30, 0.5), 0.02]
    assert smallest_centre(angles[None])[0] == pytest.approx(0.5, abs=0.01)


def test_sets_are_independent_and_empty_sets_give_nan():
    sets = np.array([[0.3, 0.31, np.nan], [np.nan, np.nan, np.nan], [-0.4, -0.41, -0.39]])
    out = smallest_centre(sets)
    assert out[0] == pytest.approx(0.305, abs=0.01)
    assert np.isnan(out[1])
    assert out[2] == pytest.approx(-0.4, abs=0.01)
