"""The quality measure of chapter 3 for N poses at once, vectorized with numpy and OpenCV.

Same algorithm and results as reference.py. Every grasp line is read at every point, 1 px apart
(sec. 3.2.1's points; its coarse d_step search is not used: see reference.py), from the left
finger's outer face to the right one's, by cv2.remap (nearest pixel, outside the image = 0):
first the points under the fingers (the collision indicator: an object pixel at a line's end or
within the finger's thickness), then, for the poses that do not collide, the points between the
fingers, whose first and last object pixel on each line are the outermost grasp points. The
high-level features are reductions over the n lines, computed once for all scored poses.

Cost follows the poses, not the image: the mask is read only at the points the poses' lines
cover (remap reads the caller's array in place: no crop, conversion or whole-image map), and the
contact normals' windows only around the contact pixels (normals.window_sums_at). Validation
makes one pass over the mask in C (inputs.py).

Layout: the search's arrays are (pose, line, point), what remap fills; the features' per-line
arrays are (side, line, pose), the pose axis last, so that every reduction over lines or sides is
an elementwise operation over long rows of poses. QualityBatch gets pose-first copies.
"""
from __future__ import annotations

import functools
import threading
from dataclasses import dataclass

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

CHUNK_POINTS = 500_000
"""Points read per inner step (poses x lines x points on a line): the buffers are reused, so big
steps cost no page faults and amortize numpy's per-call cost; profiled at r = 105, n = 10 (about
380 poses a step: 150k-point steps were 1.3-1.6x slower, 1M no faster); bounds the memory (about
5 MB of maps) whatever r and n are."""

FEATURE_CHUNK_POSES = 4096
"""Poses whose high-level features are computed together: all of a typical call at once (numpy's
cost per call, not per element, dominates below a few hundred), bounded memory above."""

ONE_READ_LINES = 40
"""[choice] Up to this many lines in a chunk (4 poses at n = 10) the search reads every point of
them in one pass instead of the fingers first (profiled: below it a second pass costs more than
the points it saves; both give the same result)."""

MAX_REMAP_ROWS = 32_000
"""cv2.remap refuses maps of 2**15 - 1 rows or more: a chunk holds at most this many lines."""


_WORKSPACE = threading.local()


def _buffers(n_rows: int, n_points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, values) work arrays of (n_rows, n_points), kept per thread and reused: fresh
    big arrays cost page faults on every chunk (measured here: 1.2 ms instead of 0.15 ms for the
    points of 100 poses), and the maps are the largest arrays of a call."""
    size = n_rows * n_points
    held = getattr(_WORKSPACE, "arrays", None)
    if held is None or held[0].size < size:
        held = (np.empty(size, np.float32), np.empty(size, np.float32), np.empty(size, np.uint8))
        _WORKSPACE.arrays = held
    return tuple(a[:size].reshape(n_rows, n_points) for a in held)


@functools.lru_cache(maxsize=64)
def _line_geometry(r: float, w: float, n_lines: int, t: float) -> tuple[np.ndarray, np.ndarray, int]:
    """(dw, dr, steps) for a gripper size, made once: callers (the refinement, the service) score
    batch after batch with the same widths. The arrays are read-only."""
    dw = line_offsets_px(w, n_lines)
    dr, steps = swept_offsets_px(r, t)
    dw.flags.writeable = dr.flags.writeable = False
    return dw, dr, steps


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
    r, w, n_lines = inputs.open_width_px, inputs.finger_width_px, inputs.n_lines
    dw, dr, steps = _line_geometry(r, w, n_lines, inputs.finger_thickness_px)
    out = QualityBatch.allocate(inputs.poses, dw.copy(), r, w, inputs.finger_thickness_px)
    n_poses = len(inputs.poses)
    if n_poses == 0:
        return out
    cos_t, sin_t = pose_directions(inputs.poses[:, 2])

    # The search, chunk by chunk: per line its first and last object point (index into dr, and
    # the image point read there) and whether it has one; per pose the collision indicator.
    found = _Found.allocate(n_poses, n_lines)
    chunk = max(1, min(CHUNK_POINTS // (n_lines * len(dr)), MAX_REMAP_ROWS // n_lines))
    for start in range(0, n_poses, chunk):
        rows = slice(start, start + chunk)
        _search(inputs.image, dr, steps, inputs.poses[rows], cos_t[rows], sin_t[rows], dw, found, rows)
    out.collision[:] = found.collision

    # GRPV (eq. 3.4) and the grasp points of the free poses; the missing indicator I_m.
    free = np.flatnonzero(~found.collision)
    has_point = found.has_point[free]  # (F, n): a line with an object point has one on both sides
    out.grasp_distance_px[free] = np.where(has_point[:, None, :], dr[found.grasp_j[free]], np.nan)
    out.grasp_point_px[free] = np.where(has_point[:, None, :, None], found.point[free], np.nan)
    out.missing[free] = ~has_point.any(axis=1)

    # The high-level features of the poses with grasp points, (side, line, pose) per chunk.
    valid = free[~out.missing[free]]
    for start in range(0, len(valid), FEATURE_CHUNK_POSES):
        at = valid[start : start + FEATURE_CHUNK_POSES]
        point = found.point[at].transpose(3, 1, 2, 0)  # (xy, side, n, V)
        pixel = np.rint(point[0]).astype(np.intp), np.rint(point[1]).astype(np.intp)
        _features(inputs.image, out, at, out.grasp_distance_px[at].transpose(1, 2, 0), found.has_point[at].T, pixel,
                  cos_t[at], sin_t[at], params)
    return out


@dataclass
class _Found:
    """What the search found, per pose (N) and line (n)."""

    collision: np.ndarray  # (N,) bool
    has_point: np.ndarray  # (N, n) bool: the line has an object point between its ends
    grasp_j: np.ndarray  # (N, 2, n) index into dr of the first (LEFT) and last (RIGHT) such point
    point: np.ndarray  # (N, 2, n, 2) float32 image (x, y) read there

    @classmethod
    def allocate(cls, n_poses: int, n_lines: int) -> "_Found":
        return cls(np.zeros(n_poses, bool), np.zeros((n_poses, n_lines), bool), np.zeros((n_poses, 2, n_lines), np.intp),
                   np.zeros((n_poses, 2, n_lines, 2), np.float32))


def _read(image, ox, oy, cos_t, sin_t, dr) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, value) at the points dr of every line (origins (M, n)): (M * n, len(dr)) arrays, in
    this thread's reused buffers (valid until the next read)."""
    n_poses, n_lines = ox.shape
    px, py, values = _buffers(n_poses * n_lines, len(dr))
    shape = (n_poses, n_lines, len(dr))
    sample_points(ox[:, :, None], oy[:, :, None], cos_t[:, None, None], sin_t[:, None, None], dr,
                  out=(px.reshape(shape), py.reshape(shape)))
    cv2.remap(image, px, py, cv2.INTER_NEAREST, dst=values, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return px, py, values


def _search(image, dr, steps, poses, cos_t, sin_t, dw, found: _Found, rows: slice) -> None:
    """dr: the points of a line, the left finger's outer face to the right one's; dr[:steps + 1]
    and dr[-steps - 1:] lie under the fingers."""
    n_poses, n_lines, n_points = len(poses), len(dw), len(dr)
    ox, oy = line_origins(poses[:, 0, None], poses[:, 1, None], cos_t[:, None], sin_t[:, None], dw)  # (M, n)
    inner = slice(steps + 1, n_points - 1 - steps)

    # Collision indicator I_c: an object pixel under a finger, at its line end (sec. 3.2.1) or
    # within its thickness (swept: a finger lands on what lies there). Among many poses the
    # fingers are read first, so that those that collide (most, among random candidates) skip
    # the rest; a few poses read every point at once (a second read's fixed cost is more than
    # the points it saves).
    if n_poses * n_lines <= ONE_READ_LINES:
        px, py, values = _read(image, ox, oy, cos_t, sin_t, dr)
        under_fingers = values[:, : steps + 1].any(axis=1) | values[:, n_points - 1 - steps :].any(axis=1)
    else:
        values = _read(image, ox, oy, cos_t, sin_t, np.concatenate([dr[: steps + 1], dr[inner.stop :]]))[2]
        under_fingers = values.reshape(n_poses, -1).max(axis=1) != 0  # per pose, all its lines
    collision = under_fingers.reshape(n_poses, -1).any(axis=1)
    found.collision[rows] = collision
    free = np.flatnonzero(~collision)
    if free.size == 0:
        return
    if n_poses * n_lines <= ONE_READ_LINES:
        lines = (free[:, None] * n_lines + np.arange(n_lines)).ravel()
        px, py, values = px[lines, inner], py[lines, inner], values[lines, inner]
    else:
        px, py, values = _read(image, ox[free], oy[free], cos_t[free], sin_t[free], dr[inner])

    # Between the fingers, every point: the first and last object pixel of each line are the
    # outermost grasp points (sec. 3.2.1). Indices j into dr.
    # (argmax on bool stops at the first True: several times faster than on the uint8 values)
    on = values != 0
    first = on.argmax(axis=1)
    last = on.shape[1] - 1 - cv2.flip(on.view(np.uint8), 1).view(bool).argmax(axis=1)
    line_index = np.arange(len(first))
    per_line = (free.size, n_lines)
    at = rows.start + free
    found.has_point[at] = on[line_index, first].reshape(per_line)
    for side, j in ((LEFT, first), (RIGHT, last)):
        found.grasp_j[at, side] = (j + inner.start).reshape(per_line)
        found.point[at, side, :, 0] = px[line_index, j].reshape(per_line)
        found.point[at, side, :, 1] = py[line_index, j].reshape(per_line)


_SIDE_SIGN = np.array([1.0, -1.0])[:, None, None]
"""Per side (LEFT, RIGHT): the sign that turns a grasp distance into how far along its closing the
finger meets that point (the left finger closes towards {G} +x, the right one towards -x)."""




def _features(image, out, rows, distance, has_point, pixel, cos_t, sin_t, params: QualityParams) -> None:
    """High-level features (sec. 3.2.2) and the score (sec. 3.3) of V poses with grasp points on
    both sides. ``distance`` and ``pixel`` (the grasp points' cols, rows) are (side, line, V);
    ``has_point`` is (line, V): a line with an object pixel has its grasp point on both sides."""
    dw = out.line_offset_px
    line = np.arange(len(dw))[:, None]

    # Primary contacts: the point each finger meets first (min GRPV^L, max GRPV^R); on a flat
    # face several lines tie. ``behind``: how much later a finger meets each grasp point.
    met = np.where(has_point, _SIDE_SIGN * distance, np.inf)  # (2, n, V)
    first_met = met.min(axis=1)  # (2, V): d_left and -d_right
    behind = met - first_met[:, None]

    # Translation predictor, eq. (3.14): d_left + d_right.
    centre_px = first_met[LEFT] - first_met[RIGHT]
    translation_ratio = np.abs(centre_px / out.open_width_px)
    out.translation_px[rows] = centre_px / 2

    # Primary and secondary contacts (sec. 3.2.1).
    contact = behind <= params.secondary_contact_tol_px
    out.contact[rows] = contact.transpose(2, 0, 1)

    # The first and last line of: the tied primaries, the contacts, the grasp region (each side);
    # dw increases with the line index, so a set of lines spans dw[first] .. dw[last].
    sets = np.empty((3,) + contact.shape, bool)
    np.equal(behind, 0, out=sets[0])
    sets[1] = contact
    sets[2] = has_point
    tie_lo, cpd_lo, region_lo = sets.argmax(axis=2)  # (2, V) each
    tie_hi, cpd_hi, region_hi = len(dw) - 1 - sets[:, :, ::-1].argmax(axis=2)

    # Contact normals, eq. (3.8), at the contact pixels; a symmetric window faces the finger.
    facing = -_SIDE_SIGN  # -F^e in {G} x
    sum_x, sum_y = np.zeros(contact.shape), np.zeros(contact.shape)
    sum_x[contact], sum_y[contact] = normals.window_sums_at(image, pixel[0][contact], pixel[1][contact])
    nx, ny = normals.unit_normals(sum_x, sum_y, facing * cos_t, facing * sin_t)
    normal = np.empty(contact.shape + (2,))
    normal[..., 0], normal[..., 1] = nx, ny
    normal[~contact] = np.nan
    out.normal[rows] = normal.transpose(2, 0, 1, 3)

    # Contact angles, eq. (3.16): angle between F^e and -N, signed by N_y in {G}.
    n_gx, n_gy = to_gripper_frame(nx, ny, cos_t, sin_t)
    angle = np.minimum(np.degrees(np.arctan2(np.abs(n_gy), facing * n_gx)), CONTACT_ANGLE_LIMIT_DEG)
    beta = np.where(contact, np.where(n_gy >= 0, angle, -angle), 0.0)
    out.contact_angle_deg[rows] = np.where(contact, beta, np.nan).transpose(2, 0, 1)

    # Type-I slippage, eqs. (3.17)-(3.18). Summed line by line: cumsum is sequential whatever the
    # layout, as the reference's sum (a plain sum may pair terms differently for one pose than
    # for many, changing the last bit).
    terms = np.empty((2,) + beta.shape)
    terms[0] = beta
    np.abs(beta, out=terms[1])
    beta_sum, abs_sum = np.cumsum(terms, axis=2)[:, :, -1]  # (2, V) each
    slippage_indicator = abs_sum - np.abs(beta_sum)
    mean_abs = np.abs(beta_sum / contact.sum(axis=1))
    slip_angle = np.where(slippage_indicator <= SLIPPAGE_INDICATOR_ZERO_TOL_DEG, mean_abs, 0.0).sum(axis=0) / 2

    # Type-II slippage, eqs. (3.19)-(3.20).
    offsets = np.abs((dw[cpd_lo] + dw[cpd_hi]) / 4 + (dw[region_lo] + dw[region_hi]) / 2 / 2)
    force_offset = (offsets[LEFT] + offsets[RIGHT]) / 2

    # Rotation predictor, eq. (3.15): no couple where the tied primaries of the two sides overlap;
    # else pivots nearest the other side, and the potential after-rotation contact regions past
    # the rotation centre's line (see reference.py).
    sense = np.where(tie_hi[LEFT] < tie_lo[RIGHT], 1, np.where(tie_hi[RIGHT] < tie_lo[LEFT], -1, 0))
    side_sense = _SIDE_SIGN[:, :, 0] * sense  # (2, V): > 0 where the side's pivot is its last tie
    pivot = np.where(side_sense > 0, tie_hi, tie_lo)
    past_centre = sense * (2 * line - pivot.sum(axis=0))  # (n, V); > 0: towards the right pivot
    parcr = has_point & (_SIDE_SIGN * past_centre >= 0)  # left: past_centre >= 0, right: <= 0
    a = np.degrees(np.arctan2(behind, np.abs(dw[:, None] - dw[pivot][:, None, :])))
    smallest = np.where(parcr, a, np.inf).min(axis=(0, 1))
    rotation = np.where(sense == 0, 0.0, np.where(np.isinf(smallest), NO_AFTER_ROTATION_CONTACT_DEG, smallest))
    out.rotation_direction[rows] = sense

    # Scoring, sec. 3.3 and eq. (3.21).
    features = np.empty((len(rows), 4))
    features[:, 0], features[:, 1], features[:, 2], features[:, 3] = translation_ratio, rotation, slip_angle, force_offset
    scores = feature_scores(features, out.finger_width_px, params)
    out.features[rows] = features
    out.feature_scores[rows] = scores
    out.score[rows] = combined_score(scores, params)
