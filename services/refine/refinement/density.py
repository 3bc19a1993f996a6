"""Gaussian kernel density clustering of angles (sec. 6.1.1), for many angle sets at once.

The dissertation clusters with scikit-learn's ``KernelDensity`` (Gaussian kernel): the cluster
centres are the local maxima of the density. One fit + score costs about 37 ms there
(DESIGN.md) and the refinement clusters every slice of every surface in every iteration, so the
same density is computed here as a *binned* Gaussian KDE: the angles are counted on a fixed grid
over [-pi/2, pi/2] (the range of eq. 6.11) and the counts are smoothed with a Gaussian of the
bandwidth (``scipy.ndimage.correlate1d``). That is sklearn's density up to a constant
factor (which moves no maximum) and the binning (which moves one by at most half a grid step);
tests/refine/test_refinement_density.py checks the centres against ``KernelDensity``. All sets
of a call are one array operation: (..., K) angles with NaN for 'no angle'.
"""
from __future__ import annotations

import numpy as np
from scipy.ndimage import correlate1d

from .params import KDE_BANDWIDTH_RAD, KDE_GRID_STEP_RAD, KDE_PEAK_FRACTION

GRID_RAD = np.linspace(-np.pi / 2, np.pi / 2, int(round(np.pi / KDE_GRID_STEP_RAD)) + 1)
"""The angles at which the density is evaluated."""

_STEP = GRID_RAD[1] - GRID_RAD[0]
_REACH = int(np.ceil(3 * KDE_BANDWIDTH_RAD / _STEP))
_KERNEL = np.exp(-0.5 * (np.arange(-_REACH, _REACH + 1) * _STEP / KDE_BANDWIDTH_RAD) ** 2)
"""The Gaussian kernel on the grid, to 3 bandwidths (beyond: below 1 % of its peak)."""


def density(angles_rad: np.ndarray) -> np.ndarray:
    """(..., G) Gaussian kernel density (unnormalized) on GRID_RAD of each set of (..., K) angles."""
    angles = np.asarray(angles_rad, dtype=np.float64)
    lead = angles.shape[:-1]
    flat = angles.reshape(-1, angles.shape[-1])
    row, col = np.nonzero(np.isfinite(flat))
    index = np.clip(np.rint((flat[row, col] + np.pi / 2) / _STEP).astype(np.intp), 0, len(GRID_RAD) - 1)
    n_grid = len(GRID_RAD)
    counts = np.bincount(row * n_grid + index, minlength=flat.shape[0] * n_grid).reshape(-1, n_grid).astype(np.float64)
    # mode="constant": no mass folds back in at +-pi/2, as for a kernel sum over the open range.
    smooth = correlate1d(counts, _KERNEL, axis=-1, mode="constant")
    return smooth.reshape(*lead, n_grid)


def _peaks(d: np.ndarray) -> np.ndarray:
    """(..., G) bool: cluster centres = local maxima (first cell of a plateau) that reach
    KDE_PEAK_FRACTION of the set's highest density."""
    padded = np.concatenate([np.zeros(d.shape[:-1] + (1,)), d, np.zeros(d.shape[:-1] + (1,))], axis=-1)
    left, mid, right = padded[..., :-2], padded[..., 1:-1], padded[..., 2:]
    top = d.max(axis=-1, keepdims=True)
    return (mid > left) & (mid >= right) & (mid >= KDE_PEAK_FRACTION * top) & (top > 0)


def smallest_centre(angles_rad: np.ndarray) -> np.ndarray:
    """(...,) the cluster centre of smallest magnitude of each angle set; NaN for an empty set.

    Sec. 6.1.1: a segment's inclination is "the smallest cluster center of the angle clusters". On
    an approach surface that is the face next to the separation point rather than a face beyond
    an edge (steeper, seen at larger angles)."""
    peaks = _peaks(density(angles_rad))
    magnitude = np.where(peaks, np.abs(GRID_RAD), np.inf)
    best = np.argmin(magnitude, axis=-1)
    return np.where(peaks.any(axis=-1), GRID_RAD[best], np.nan)


def main_centre(angles_rad: np.ndarray) -> np.ndarray:
    """(...,) the centre of the densest cluster of each angle set; NaN for an empty set.

    Used for the second clustering of sec. 6.1.1, over the slices: the slices that agree form the
    densest cluster and the outlier slices are left out."""
    d = density(angles_rad)
    return np.where(d.max(axis=-1) > 0, GRID_RAD[np.argmax(d, axis=-1)], np.nan)
