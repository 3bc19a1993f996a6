"""The quality measure of chapter 3 for N poses at once, vectorized with numpy.

Same algorithm and results as reference.py. The work per pose is the dissertation's search
(sec. 3.2.1): the two end points, the coarse points every d_step from each end, and up to d_step - 1
points of fine backward search behind each coarse hit, all gathered in a few array operations;
the high-level features are then reductions over the n lines.

Layout: per-line arrays are (side, line, pose) and per-point arrays (point, ..., pose), the pose
axis last, so that every reduction over points, lines or sides is an elementwise operation over
long rows of poses (numpy reduces short trailing axes slowly). QualityBatch gets pose-first copies.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import normals
from .inputs import validate_inputs
from .params import (
    CONTACT_ANGLE_LIMIT_DEG,
    DEFAULT_QUALITY,
    NO_AFTER_ROTATION_CONTACT_DEG,
    SLIPPAGE_INDICATOR_ZERO_TOL_DEG,
    QualityParams,
)
from .projection import (
    closing_offsets_px,
    coarse_step,
    line_offsets_px,
    line_origins,
    points_on_lines,
    pose_directions,
    reach_px,
    to_gripper_frame,
)
from .result import LEFT, RIGHT, QualityBatch
from .scoring import combined_score, feature_scores

CHUNK_POINTS = 200_000
"""Coarse points per inner step (poses x lines x points): big enough to amortize numpy's per-call
cost, small enough for the temporaries to stay in cache; profiled (about 1000 poses at r = 120,
n = 10), and bounds the memory whatever r and n are."""


def evaluate_batch(silhouette, poses, open_width_px, finger_width_px, n_lines,
                   params: QualityParams = DEFAULT_QUALITY) -> QualityBatch:
    """Score N grasp poses on one silhouette (dissertation chapter 3).

    silhouette: (H, W) bool or uint8 array, nonzero = object (a binary mask: 0/1 or 0/255).
    poses: (N, 3) array of (x_px = column, y_px = row, theta_rad), theta the angle of the closing
        direction from the image +x axis towards +y; every centre inside the image.
    open_width_px: r, the open gripper's width in the image; finger_width_px: w; n_lines: n in [1, w].
    params: the tunable values of the measure (thresholds of sec. 3.2.1 and 3.3).

    Returns a :class:`QualityBatch`. Raises :class:`QualityInputError` (a ValueError) on bad input.
    """
    inputs = validate_inputs(silhouette, poses, open_width_px, finger_width_px, n_lines)
    r, w = inputs.open_width_px, inputs.finger_width_px
    dw = line_offsets_px(w, inputs.n_lines)
    out = QualityBatch.allocate(inputs.poses, dw, r, w)
    if len(inputs.poses) == 0:
        return out
    canvas = _Canvas.around(inputs.silhouette, inputs.poses, reach_px(r, w))
    plan = _SearchPlan.for_line(closing_offsets_px(r))
    cos_t, sin_t = pose_directions(inputs.poses[:, 2])
    chunk = max(1, CHUNK_POINTS // (inputs.n_lines * plan.coarse.size))
    for start in range(0, len(inputs.poses), chunk):
        rows = slice(start, start + chunk)
        _evaluate_chunk(canvas, plan, inputs.poses[rows], cos_t[rows], sin_t[rows], out, rows, params)
    return out


@dataclass(frozen=True)
class _Canvas:
    """The part of the silhouette the poses can reach, within the image and a zero border of the
    normal window's radius around it. A point beyond the canvas is clipped onto that border, which
    is background, so every grasp point and normal window is read without bounds checks and the
    canvas never outgrows the image, whatever the gripper's size."""

    mask: np.ndarray  # flat uint8 (0/1) of the canvas
    sum_x: np.ndarray  # flat float32 window sums of eqs. (3.9)-(3.10)
    sum_y: np.ndarray
    x_range: tuple[int, int]  # first and last image column the canvas covers
    y_range: tuple[int, int]  # first and last image row

    @classmethod
    def around(cls, mask: np.ndarray, poses: np.ndarray, reach: int) -> "_Canvas":
        height, width = mask.shape
        border = normals.WINDOW_RADIUS
        x0 = max(int(np.floor(poses[:, 0].min())) - reach - border, -border)
        y0 = max(int(np.floor(poses[:, 1].min())) - reach - border, -border)
        x1 = min(int(np.ceil(poses[:, 0].max())) + reach + border, width - 1 + border)
        y1 = min(int(np.ceil(poses[:, 1].max())) + reach + border, height - 1 + border)
        canvas = np.zeros((y1 - y0 + 1, x1 - x0 + 1), np.uint8)
        cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, width - 1), min(y1, height - 1)
        canvas[cy0 - y0 : cy1 - y0 + 1, cx0 - x0 : cx1 - x0 + 1] = mask[cy0 : cy1 + 1, cx0 : cx1 + 1]
        sum_x, sum_y = normals.window_sum_maps(canvas)
        return cls(canvas.ravel(), sum_x.ravel(), sum_y.ravel(), (x0, x1), (y0, y1))

    def index(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Flat canvas index of the pixel nearest to image points (x, y). Overwrites px and py."""
        (x0, x1), (y0, y1) = self.x_range, self.y_range
        np.clip(np.rint(px, out=px), x0, x1, out=px)
        np.clip(np.rint(py, out=py), y0, y1, out=py)
        stride = x1 - x0 + 1
        py *= stride
        py += px
        py -= y0 * stride + x0  # still exact: whole numbers far below 2**53
        return py.astype(np.intp)

    def on_object(self, origin_x, origin_y, cos_t, sin_t, dr) -> np.ndarray:
        """Pixel values (bool) at the points dr along lines from the given centres (broadcast)."""
        return self.mask[self.index(*points_on_lines(origin_x, origin_y, cos_t, sin_t, dr))].view(bool)


@dataclass(frozen=True)
class _SearchPlan:
    """The points of a grasp line the search reads, as indices j into dr (sec. 3.2.1, eqs. 3.5-3.6):
    the coarse points every d_step from the left end (j = d_step, 2 d_step, ...) and from the right
    end, and the d_step - 1 points behind a coarse hit (the next one back is the previous coarse
    point or the end point, a 0: the fine search ends there at the latest)."""

    dr: np.ndarray  # (J + 1,) dr_j
    coarse: np.ndarray  # (K, 2): the k-th coarse point from the left end, from the right end
    behind: np.ndarray  # (d_step - 1, 2): offsets from a coarse hit back towards each end
    toward_end: np.ndarray  # (2,): -1 (left), +1 (right)

    @classmethod
    def for_line(cls, dr: np.ndarray) -> "_SearchPlan":
        last = len(dr) - 1
        step = coarse_step(last)
        coarse = np.arange(step, last, step)  # K >= 1 since r > 1
        toward_end = np.array([-1, 1])
        behind = np.arange(1, step)[:, None] * toward_end
        return cls(dr, np.stack([coarse, last - coarse], axis=1), behind, toward_end)


def _first_true(mask: np.ndarray, axis: int) -> np.ndarray:
    """Index of the first True along ``axis`` (its length where there is none)."""
    size = mask.shape[axis]
    rank = np.arange(size, 0, -1, dtype=np.int16).reshape((size,) + (1,) * (mask.ndim - axis - 1))
    return size - (mask * rank).max(axis=axis, initial=0)


def _last_true(mask: np.ndarray, axis: int) -> np.ndarray:
    """Index of the last True along ``axis`` (-1 where there is none)."""
    size = mask.shape[axis]
    rank = np.arange(1, size + 1, dtype=np.int16).reshape((size,) + (1,) * (mask.ndim - axis - 1))
    return (mask * rank).max(axis=axis, initial=0) - 1


def _evaluate_chunk(canvas: _Canvas, plan: _SearchPlan, poses, cos_t, sin_t, out: QualityBatch, rows: slice,
                    params: QualityParams) -> None:
    dw = out.line_offset_px
    ox, oy = line_origins(poses[:, 0], poses[:, 1], cos_t, sin_t, dw[:, None])  # (n, M)

    # Collision indicator I_c: an end point on the object; the search stops there (sec. 3.2.1).
    ends = canvas.on_object(ox, oy, cos_t, sin_t, plan.dr[[0, -1]][:, None, None])  # (2, n, M)
    collision = ends.any(axis=(0, 1))
    out.collision[rows] = collision
    free = np.flatnonzero(~collision)
    ox, oy, cos_t, sin_t = ox[:, free], oy[:, free], cos_t[free], sin_t[free]

    # Coarse search from both ends, every d_step points: (K, 2, n, F).
    coarse = canvas.on_object(ox, oy, cos_t, sin_t, plan.dr[plan.coarse][:, :, None, None])
    first = _first_true(coarse, axis=0)  # (2, n, F); K where the line has no grasp point
    has_point = first < len(plan.coarse)
    grasp_j = plan.coarse[np.minimum(first, len(plan.coarse) - 1), np.arange(2)[:, None, None]]

    # Fine backward search on the lines that have a coarse hit: step back until the first 0.
    side, line, pose = np.nonzero(has_point)
    behind_j = grasp_j[side, line, pose] + plan.behind[:, side]  # (d_step - 1, T)
    values = canvas.on_object(ox[line, pose], oy[line, pose], cos_t[pose], sin_t[pose], plan.dr[behind_j])
    grasp_j[side, line, pose] += _first_true(~values, axis=0) * plan.toward_end[side]

    # GRPV (eq. 3.4) and the grasp points.
    gx, gy = points_on_lines(ox, oy, cos_t, sin_t, plan.dr[grasp_j])  # (2, n, F)
    distance = np.where(has_point, plan.dr[grasp_j], np.nan)
    at = rows.start + free
    out.grasp_distance_px[at] = distance.transpose(2, 0, 1)
    out.grasp_point_px[at] = np.where(has_point[..., None], np.stack([gx, gy], axis=-1), np.nan).transpose(2, 0, 1, 3)
    pixel = canvas.index(gx, gy)
    valid = has_point.any(axis=1).all(axis=0)
    out.missing[at] = ~valid

    v = np.flatnonzero(valid)
    if v.size:
        _features(canvas, out, at[v], distance[..., v], has_point[..., v], pixel[..., v], cos_t[v], sin_t[v], params)


def _features(canvas, out, rows, distance, has_point, pixel, cos_t, sin_t, params: QualityParams) -> None:
    """High-level features (sec. 3.2.2) and the score (sec. 3.3) of V poses with grasp points on
    both sides. Per-line arrays are (side, line, V); ``pixel`` is the grasp points' canvas index."""
    dw = out.line_offset_px[:, None]  # (n, 1)
    line = np.arange(len(dw))[:, None]
    d_l, d_r = distance[LEFT], distance[RIGHT]  # (n, V)

    # Primary contacts: the point each finger meets first; on a flat face several lines tie.
    d_left = np.where(has_point[LEFT], d_l, np.inf).min(axis=0)
    d_right = np.where(has_point[RIGHT], d_r, -np.inf).max(axis=0)
    ties = has_point & (distance == np.stack([d_left, d_right])[:, None, :])
    tie_lo, tie_hi = _first_true(ties, axis=1), _last_true(ties, axis=1)  # (2, V)

    # Translation predictor, eq. (3.14).
    translation_ratio = np.abs((d_left + d_right) / out.open_width_px)
    out.translation_px[rows] = (d_left + d_right) / 2

    # Primary and secondary contacts (sec. 3.2.1).
    near_primary = np.stack([d_l - d_left, d_right - d_r]) <= params.secondary_contact_tol_px
    contact = has_point & near_primary
    out.contact[rows] = contact.transpose(2, 0, 1)

    # Contact normals, eq. (3.8), at the contact pixels; a symmetric window faces the finger.
    facing = np.array([-1.0, 1.0])[:, None, None]  # -F^e in {G} x, per side
    nx, ny = normals.unit_normals(
        canvas.sum_x[pixel].astype(np.float64), canvas.sum_y[pixel].astype(np.float64), facing * cos_t, facing * sin_t
    )
    out.normal[rows] = np.where(contact[..., None], np.stack([nx, ny], axis=-1), np.nan).transpose(2, 0, 1, 3)

    # Contact angles, eq. (3.16): angle between F^e and -N, signed by N_y in {G}.
    n_gx, n_gy = to_gripper_frame(nx, ny, cos_t, sin_t)
    angle = np.minimum(np.degrees(np.arctan2(np.abs(n_gy), facing * n_gx)), CONTACT_ANGLE_LIMIT_DEG)
    beta = np.where(contact, np.where(n_gy >= 0, angle, -angle), 0.0)
    out.contact_angle_deg[rows] = np.where(contact, beta, np.nan).transpose(2, 0, 1)

    # Type-I slippage, eqs. (3.17)-(3.18).
    beta_sum = beta.sum(axis=1)  # (2, V)
    slippage_indicator = np.abs(beta).sum(axis=1) - np.abs(beta_sum)
    mean_abs = np.abs(beta_sum / contact.sum(axis=1))
    slip_angle = np.where(slippage_indicator <= SLIPPAGE_INDICATOR_ZERO_TOL_DEG, mean_abs, 0.0).sum(axis=0) / 2

    # Type-II slippage, eqs. (3.19)-(3.20).
    def extent(mask):
        return np.where(mask, dw, np.inf).min(axis=1), np.where(mask, dw, -np.inf).max(axis=1)

    cpd_min, cpd_max = extent(contact)
    region_min, region_max = extent(has_point)
    offsets = np.abs((cpd_min + cpd_max) / 4 + (region_min + region_max) / 2 / 2)
    force_offset = (offsets[LEFT] + offsets[RIGHT]) / 2

    # Rotation predictor, eq. (3.15): no couple where the tied primaries of the two sides overlap;
    # else pivots nearest the other side, and the potential after-rotation contact regions past
    # the rotation centre's line (see reference.py).
    sense = np.where(tie_hi[LEFT] < tie_lo[RIGHT], 1, np.where(tie_hi[RIGHT] < tie_lo[LEFT], -1, 0))
    pivot_l = np.where(sense > 0, tie_hi[LEFT], tie_lo[LEFT])
    pivot_r = np.where(sense > 0, tie_lo[RIGHT], tie_hi[RIGHT])
    past_centre = sense * (2 * line - (pivot_l + pivot_r))  # (n, V); > 0: towards the right pivot
    parcr_l = has_point[LEFT] & (past_centre >= 0)
    parcr_r = has_point[RIGHT] & (past_centre <= 0)
    a_l = np.degrees(np.arctan2(d_l - d_left, np.abs(dw - dw[pivot_l, 0])))
    a_r = np.degrees(np.arctan2(d_right - d_r, np.abs(dw - dw[pivot_r, 0])))
    smallest = np.minimum(np.where(parcr_l, a_l, np.inf).min(axis=0), np.where(parcr_r, a_r, np.inf).min(axis=0))
    rotation = np.where(sense == 0, 0.0, np.where(np.isinf(smallest), NO_AFTER_ROTATION_CONTACT_DEG, smallest))
    out.rotation_direction[rows] = sense

    # Scoring, sec. 3.3 and eq. (3.21).
    features = np.stack([translation_ratio, rotation, slip_angle, force_offset], axis=1)
    scores = feature_scores(features, out.finger_width_px, params)
    out.features[rows] = features
    out.feature_scores[rows] = scores
    out.score[rows] = combined_score(scores, params)
