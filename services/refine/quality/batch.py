"""The quality measure of chapter 3 for N poses at once, vectorized with numpy and OpenCV.

Same algorithm and results as reference.py. Every grasp line is read at every point, 1 px apart
(sec. 3.2.1's points; its coarse d_step search is not used: see reference.py), from the left
finger's outer face to the right one's, in one cv2.remap per chunk of poses; the outermost grasp
points are then the first and last object pixel of each line, the collision indicator an object
pixel under a finger (its end point or its swept thickness). The high-level features are
reductions over the n lines.

Cost follows the poses, not the image: the mask is read only at the points the poses' lines
cover (remap reads the caller's array in place: no crop, conversion or whole-image map), and the
contact normals' windows only around the contact pixels (normals.window_sums_at). Validation
costs a few whole-image passes in C (inputs.py).

Layout: the search's arrays are (pose, line, point), what remap fills; the features' per-line
arrays are (side, line, pose), the pose axis last, so that every reduction over lines or sides is
an elementwise operation over long rows of poses. QualityBatch gets pose-first copies.
"""
from __future__ import annotations

import threading

import cv2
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
    line_offsets_px,
    line_origins,
    pose_directions,
    sample_points,
    swept_offsets_px,
    to_gripper_frame,
)
from .result import LEFT, RIGHT, QualityBatch
from .scoring import combined_score, feature_scores

CHUNK_POINTS = 150_000
"""Points read per inner step (poses x lines x points on a line): big enough to amortize numpy's
per-call cost, small enough for the float32 maps to stay in cache; profiled (r = 120, n = 10:
about 100 poses a step), and bounds the memory whatever r and n are."""

MAX_REMAP_ROWS = 32_000
"""cv2.remap refuses maps of 2**15 - 1 rows or more: a chunk holds at most this many lines."""


_WORKSPACE = threading.local()


def _buffers(n_rows: int, n_points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, values, flipped) work arrays of (n_rows, n_points), kept per thread and reused: fresh
    big arrays cost page faults on every chunk (measured here: 1.2 ms instead of 0.15 ms for the
    points of 100 poses), and the maps are the largest arrays of a call."""
    size = n_rows * n_points
    held = getattr(_WORKSPACE, "arrays", None)
    if held is None or held[0].size < size:
        held = (np.empty(size, np.float32), np.empty(size, np.float32), np.empty(size, np.uint8), np.empty(size, np.uint8))
        _WORKSPACE.arrays = held
    return tuple(a[:size].reshape(n_rows, n_points) for a in held)


def evaluate_batch(silhouette, poses, open_width_px, finger_width_px, n_lines,
                   params: QualityParams = DEFAULT_QUALITY, *, finger_thickness_px=None) -> QualityBatch:
    """Score N grasp poses on one silhouette (dissertation chapter 3).

    silhouette: (H, W) bool or uint8 array, nonzero = object (a binary mask: 0/1 or 0/255).
    poses: (N, 3) array of (x_px, y_px, theta_rad), theta the angle of the closing direction from
        the image +x axis towards +y; every centre inside the image.
    open_width_px: r, the open gripper's width in the image; finger_width_px: w; n_lines: n in [1, w].
    params: the tunable values of the measure (thresholds of sec. 3.2.1 and 3.3).
    finger_thickness_px: t, each finger's thickness along the closing direction; an object pixel
        under it is a collision. None: the 2F-85's (services/core/gripper.py) at the scale of r,
        r being the projected stroke. 0: only the line ends are checked, as in sec. 3.2.1.

    Returns a :class:`QualityBatch`. Raises :class:`QualityInputError` (a ValueError) on bad input.
    """
    inputs = validate_inputs(silhouette, poses, open_width_px, finger_width_px, n_lines, finger_thickness_px)
    r, w = inputs.open_width_px, inputs.finger_width_px
    dw = line_offsets_px(w, inputs.n_lines)
    out = QualityBatch.allocate(inputs.poses, dw, r, w, inputs.finger_thickness_px)
    if len(inputs.poses) == 0:
        return out
    dr, steps = swept_offsets_px(r, inputs.finger_thickness_px)
    cos_t, sin_t = pose_directions(inputs.poses[:, 2])
    chunk = max(1, min(CHUNK_POINTS // (inputs.n_lines * len(dr)), MAX_REMAP_ROWS // inputs.n_lines))
    for start in range(0, len(inputs.poses), chunk):
        rows = slice(start, start + chunk)
        _evaluate_chunk(inputs.image, dr, steps, inputs.poses[rows], cos_t[rows], sin_t[rows], out, rows, params)
    return out


def _evaluate_chunk(image, dr, steps, poses, cos_t, sin_t, out: QualityBatch, rows: slice,
                    params: QualityParams) -> None:
    dw = out.line_offset_px
    n_poses, n_lines, n_points = len(poses), len(dw), len(dr)
    ox, oy = line_origins(poses[:, 0, None], poses[:, 1, None], cos_t[:, None], sin_t[:, None], dw)  # (M, n)

    # Every point of every line, left finger's outer face to the right one's: (M * n, points).
    px, py, values, flipped = _buffers(n_poses * n_lines, n_points)
    shape = (n_poses, n_lines, n_points)
    sample_points(ox[:, :, None], oy[:, :, None], cos_t[:, None, None], sin_t[:, None, None], dr,
                  out=(px.reshape(shape), py.reshape(shape)))
    cv2.remap(image, px, py, cv2.INTER_NEAREST, dst=values, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    # The first and last object pixel of each line: the outermost grasp points (sec. 3.2.1).
    first = values.argmax(axis=1)
    last = n_points - 1 - cv2.flip(values, 1, dst=flipped).argmax(axis=1)
    line_index = np.arange(len(first))
    hit = values[line_index, first] != 0

    # Collision indicator I_c: an object pixel under a finger, at its line end (sec. 3.2.1) or
    # within its thickness (swept: a finger lands on what lies there).
    under_finger = hit & ((first <= steps) | (last >= n_points - 1 - steps))
    collision = under_finger.reshape(n_poses, n_lines).any(axis=1)
    out.collision[rows] = collision
    free = np.flatnonzero(~collision)
    if free.size == 0:
        return

    # GRPV (eq. 3.4) and the grasp points, (side, line, pose) for the free poses.
    pick = (free[:, None] * n_lines + np.arange(n_lines)).ravel()  # their lines, pose-major
    grasp_j = np.stack([first[pick], last[pick]]).reshape(2, free.size, n_lines).transpose(0, 2, 1)
    has_point = np.broadcast_to(hit[pick].reshape(free.size, n_lines).T, grasp_j.shape)
    line_rows = pick.reshape(free.size, n_lines).T  # (n, F)
    gx, gy = px[line_rows, grasp_j], py[line_rows, grasp_j]  # (2, n, F) float32
    distance = np.where(has_point, dr[grasp_j], np.nan)
    at = rows.start + free
    out.grasp_distance_px[at] = distance.transpose(2, 0, 1)
    out.grasp_point_px[at] = np.where(has_point[..., None], np.stack([gx, gy], axis=-1), np.nan).transpose(2, 0, 1, 3)
    valid = has_point[0].any(axis=0)  # a line with an object pixel has one on both sides
    out.missing[at] = ~valid

    v = np.flatnonzero(valid)
    if v.size:
        pixel = np.rint(gx[..., v]).astype(np.intp), np.rint(gy[..., v]).astype(np.intp)
        _features(image, out, at[v], distance[..., v], has_point[..., v], pixel, cos_t[free[v]], sin_t[free[v]],
                  params)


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


def _features(image, out, rows, distance, has_point, pixel, cos_t, sin_t, params: QualityParams) -> None:
    """High-level features (sec. 3.2.2) and the score (sec. 3.3) of V poses with grasp points on
    both sides. Per-line arrays are (side, line, V); ``pixel`` is the grasp points' (cols, rows)."""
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
    sum_x, sum_y = np.zeros(contact.shape), np.zeros(contact.shape)
    sum_x[contact], sum_y[contact] = normals.window_sums_at(image, pixel[0][contact], pixel[1][contact])
    nx, ny = normals.unit_normals(sum_x, sum_y, facing * cos_t, facing * sin_t)
    out.normal[rows] = np.where(contact[..., None], np.stack([nx, ny], axis=-1), np.nan).transpose(2, 0, 1, 3)

    # Contact angles, eq. (3.16): angle between F^e and -N, signed by N_y in {G}.
    n_gx, n_gy = to_gripper_frame(nx, ny, cos_t, sin_t)
    angle = np.minimum(np.degrees(np.arctan2(np.abs(n_gy), facing * n_gx)), CONTACT_ANGLE_LIMIT_DEG)
    beta = np.where(contact, np.where(n_gy >= 0, angle, -angle), 0.0)
    out.contact_angle_deg[rows] = np.where(contact, beta, np.nan).transpose(2, 0, 1)

    # Type-I slippage, eqs. (3.17)-(3.18).
    # Summed line by line (cumsum is sequential whatever the layout, as the reference's sum; a
    # plain sum may pair terms differently for one pose than for many, changing the last bit).
    beta_sum = np.cumsum(beta, axis=1)[:, -1]  # (2, V)
    slippage_indicator = np.cumsum(np.abs(beta), axis=1)[:, -1] - np.abs(beta_sum)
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
