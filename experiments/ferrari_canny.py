"""A Ferrari-Canny epsilon quality for top-down parallel-jaw grasps on a silhouette: the scorer the
dissertation compares its measure with in sec. 8.2 (the "Q-measure", friction 0.8, torque scale 1).

The contacts are the ones the chapter-3 measure finds with its own closing search (the primary and
secondary contacts of each finger, ``QualityBatch.contact``, with their silhouette normals), so
that the two scorers differ only in how they judge the same contacts. Planar wrench space
(f_x, f_y, tau / rho): each contact pushes along its inward normal with a Coulomb friction cone
of half-angle atan(mu), represented by its two edges with a unit normal component; epsilon is the
radius of the largest origin-centred ball inside the convex hull of all edge wrenches (the L1
quality of Ferrari and Canny, 1992), 0 when the origin is not strictly inside (no force closure),
and 0 for a grasp the measure calls colliding or missing.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from services.refine.quality import QualityBatch


@dataclass(frozen=True)
class FerrariCannyParams:
    friction: float = 0.8
    """mu [diss. 8.2.1]: "0.8 ... as the friction coefficient" of the Q-measure."""
    torque_scale: float = 1.0
    """[diss. 8.2.1] "the torque scaling factor" 1; torque is divided by rho (below) first, so that
    1 makes a unit force at the object's farthest point worth a unit torque (Ferrari-Canny's usual
    normalization, [choice] since sec. 8.2 names no length)."""

    def __post_init__(self) -> None:
        if not 0.0 < self.friction <= 5.0:
            raise ValueError(f"friction must be in (0, 5], got {self.friction}")
        if not 0.0 < self.torque_scale <= 100.0:
            raise ValueError(f"torque_scale must be in (0, 100], got {self.torque_scale}")


def object_centre_px(silhouette: np.ndarray) -> tuple[np.ndarray, float]:
    """(centroid (x, y) px, rho px): the silhouette's centroid (the centre of mass of a uniform
    object seen from above) and its farthest pixel from it; ValueError for an empty silhouette."""
    rows, cols = np.nonzero(np.asarray(silhouette))
    if len(rows) == 0:
        raise ValueError("an empty silhouette has no centre")
    c = np.array([cols.mean(), rows.mean()])
    rho = float(np.sqrt(((cols - c[0]) ** 2 + (rows - c[1]) ** 2).max()))
    return c, max(rho, 1.0)


def epsilon(q: QualityBatch, silhouette: np.ndarray, params: FerrariCannyParams = FerrariCannyParams()) -> np.ndarray:
    """(N,) epsilon of each pose of ``q`` (the measure's batch on ``silhouette``), >= 0."""
    centre, rho = object_centre_px(silhouette)
    out = np.zeros(len(q))
    for k in np.flatnonzero(~q.collision & ~q.missing):
        sel = q.contact[k]                                   # (2, n) contacts of both fingers
        p = q.grasp_point_px[k][sel]                         # (m, 2) image x, y
        n_in = -q.normal[k][sel]                             # the finger pushes into the object
        ok = np.isfinite(p).all(1) & np.isfinite(n_in).all(1)
        out[k] = _epsilon(p[ok], n_in[ok], centre, rho, params)
    return out


def _epsilon(p: np.ndarray, n_in: np.ndarray, centre: np.ndarray, rho: float, params: FerrariCannyParams) -> float:
    if len(p) < 2:
        return 0.0
    t = np.column_stack([-n_in[:, 1], n_in[:, 0]])
    forces = np.concatenate([n_in + params.friction * t, n_in - params.friction * t])
    arms = np.concatenate([p, p]) - centre
    torque = (arms[:, 0] * forces[:, 1] - arms[:, 1] * forces[:, 0]) / rho * params.torque_scale
    wrenches = np.unique(np.round(np.column_stack([forces, torque]), 9), axis=0)
    if len(wrenches) < 4:
        return 0.0
    try:
        hull = ConvexHull(wrenches)
    except QhullError:                                       # flat: all wrenches in a plane, no closure
        return 0.0
    # Facets n . x + d <= 0 inside, |n| = 1: the origin's distance to each facet is -d.
    distance = -hull.equations[:, -1]
    return float(max(0.0, distance.min()))
