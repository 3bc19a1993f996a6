"""The quality measure of chapter 3 for one pose at a time, step by step as the text reads.

This is the readable reference: the batch path (batch.py) must give the same results. It is slow
(pure Python loops over lines and points); use :func:`services.refine.quality.evaluate_batch`.

Where it departs from the text of sec. 3.2.1, and why (issue 13, defects 1 and 2):
- The outermost intersections are searched with step 1 from each end, not with the coarse step
  d_step = sqrt(r) of eqs. (3.5)-(3.6) and a fine search back. The coarse search only finds runs
  of object pixels at least d_step long: it steps over a wall thinner than that (a cup's 4 px wall
  at d_step = 10 px) and returns the far wall's inner face, or nothing. The result is now exact on
  the line's 1 px points; eqs. (3.5)-(3.6) only ever bounded the cost, which batch.py now keeps
  low by reading every point of all lines in one vectorized pass.
- The collision indicator looks at every point under each finger, from its grasp line's end out
  through the finger's thickness t, not at the end point alone: a finger whose outer part lands
  on the object (a cup's rim just outside the line's end, a neighbouring part) stops there as
  surely as one whose inner face does. With t = 0 it is the end-point test of the text.
"""
from __future__ import annotations

import math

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

CLOSING_FORCE_G = {LEFT: (1.0, 0.0), RIGHT: (-1.0, 0.0)}
"""F^e of eq. (3.16) in {G}: each finger pushes towards the other."""


def evaluate_reference(silhouette, poses, open_width_px, finger_width_px, n_lines,
                       params: QualityParams = DEFAULT_QUALITY, *, finger_thickness_px=None) -> QualityBatch:
    """Same contract as :func:`services.refine.quality.evaluate_batch`, one pose at a time."""
    inputs = validate_inputs(silhouette, poses, open_width_px, finger_width_px, n_lines, finger_thickness_px)
    dw = line_offsets_px(inputs.finger_width_px, inputs.n_lines)
    out = QualityBatch.allocate(inputs.poses, dw, inputs.open_width_px, inputs.finger_width_px,
                                inputs.finger_thickness_px)
    cos_t, sin_t = pose_directions(inputs.poses[:, 2])
    dr, steps = swept_offsets_px(inputs.open_width_px, inputs.finger_thickness_px)
    for k, (x, y, _) in enumerate(inputs.poses):
        _evaluate_pose(inputs.silhouette, x, y, cos_t[k], sin_t[k], inputs.open_width_px, dr, steps, dw, out, k,
                       params)
    return out


def _on_object(mask: np.ndarray, px: np.ndarray, py: np.ndarray) -> list[bool]:
    """The pixel values at image points (the nearest pixel, ties to even); beyond the image is
    background."""
    cols, rows = np.rint(px).astype(int), np.rint(py).astype(int)
    inside = (rows >= 0) & (rows < mask.shape[0]) & (cols >= 0) & (cols < mask.shape[1])
    values = np.zeros(len(cols), bool)
    values[inside] = mask[rows[inside], cols[inside]]
    return values.tolist()


def _outermost_intersection(on_object, start: int, direction: int, end: int) -> int | None:
    """Index j of the outermost grasp point seen from the line end ``start`` (sec. 3.2.1): the
    first point of value 1 met going inwards with step 1 (its outward neighbour is 0: [0, 1, ...]),
    before the other end ``end``. None: no grasp point."""
    j = start + direction
    while min(start, end) < j < max(start, end):
        if on_object(j):
            return j
        j += direction
    return None


def _angle_deg(u, v) -> float:
    """The angle between two 2-D vectors, in [0, 180] degrees."""
    cross = u[0] * v[1] - u[1] * v[0]
    dot = u[0] * v[0] + u[1] * v[1]
    return math.degrees(np.arctan2(abs(cross), dot))


def _evaluate_pose(mask, x, y, cos_t, sin_t, open_width_px, dr, steps, dw, out: QualityBatch, k: int,
                   params: QualityParams) -> None:
    """dr: the points read on a line, from the left finger's outer face to the right one's;
    dr[steps] = -r/2 and dr[-steps - 1] = +r/2 are the line's ends."""
    n_lines = len(dw)
    left_end, right_end = steps, len(dr) - 1 - steps
    origins = [line_origins(x, y, cos_t, sin_t, dw[i]) for i in range(n_lines)]

    points = [sample_points(*origins[i], cos_t, sin_t, dr) for i in range(n_lines)]  # (x, y) per line

    def point(i: int, j: int):
        return points[i][0][j], points[i][1][j]

    on_line = [_on_object(mask, *points[i]) for i in range(n_lines)]  # the value at each point

    # Collision indicator I_c (sec. 3.2.1): an object pixel under a finger (its line end or its
    # thickness beyond) means the finger lands on the object; the extraction stops.
    under_fingers = [*range(0, left_end + 1), *range(right_end, len(dr))]
    if any(on_line[i][j] for i in range(n_lines) for j in under_fingers):
        out.collision[k] = True
        return

    # GRPV, eq. (3.4): the outermost intersection of every line on each side.
    grasp_j = {LEFT: [], RIGHT: []}
    for i in range(n_lines):
        grasp_j[LEFT].append(_outermost_intersection(on_line[i].__getitem__, left_end, +1, right_end))
        grasp_j[RIGHT].append(_outermost_intersection(on_line[i].__getitem__, right_end, -1, left_end))
    lines = {e: [i for i in range(n_lines) if grasp_j[e][i] is not None] for e in (LEFT, RIGHT)}
    d = {e: {i: dr[grasp_j[e][i]] for i in lines[e]} for e in (LEFT, RIGHT)}
    for e in (LEFT, RIGHT):
        for i in lines[e]:
            out.grasp_distance_px[k, e, i] = d[e][i]
            out.grasp_point_px[k, e, i] = point(i, grasp_j[e][i])

    # Missing indicator I_m: no grasp point, so no pair of contacts (sec. 3.2.1).
    if not lines[LEFT] or not lines[RIGHT]:
        out.missing[k] = True
        return

    # Primary contacts: the grasp point each finger meets first (min GRPV^L, max GRPV^R; sec. 3.2.2).
    # On a flat face several lines tie; the rotation predictor below looks at all of them.
    d_left, d_right = min(d[LEFT].values()), max(d[RIGHT].values())
    ties = {
        LEFT: [i for i in lines[LEFT] if d[LEFT][i] == d_left],
        RIGHT: [i for i in lines[RIGHT] if d[RIGHT][i] == d_right],
    }

    # Translation predictor, eq. (3.14).
    translation_ratio = abs((d_left + d_right) / open_width_px)
    out.translation_px[k] = (d_left + d_right) / 2

    # Secondary contacts: grasp distance within the threshold of the primary's (sec. 3.2.1).
    contacts = {
        LEFT: [i for i in lines[LEFT] if d[LEFT][i] - d_left <= params.secondary_contact_tol_px],
        RIGHT: [i for i in lines[RIGHT] if d_right - d[RIGHT][i] <= params.secondary_contact_tol_px],
    }

    # CRFV, eq. (3.7): contact normals by the weighted window, eq. (3.8); the contact angles beta
    # of eq. (3.16) between the finger force F^e and the inward normal -N, signed by N_y in {G}.
    beta = {LEFT: [], RIGHT: []}
    for e in (LEFT, RIGHT):
        fx, fy = CLOSING_FORCE_G[e]
        for i in contacts[e]:
            px, py = point(i, grasp_j[e][i])
            sum_x, sum_y = normals.window_sum(mask, int(np.rint(px)), int(np.rint(py)))
            # A symmetric window has no normal: take it facing the finger (-F^e), beta = 0.
            nx, ny = normals.unit_normals(sum_x, sum_y, -(fx * cos_t - fy * sin_t), -(fx * sin_t + fy * cos_t))
            out.normal[k, e, i] = nx, ny
            n_gx, n_gy = to_gripper_frame(nx, ny, cos_t, sin_t)
            angle = min(_angle_deg((fx, fy), (-n_gx, -n_gy)), CONTACT_ANGLE_LIMIT_DEG)
            beta[e].append(angle if n_gy >= 0 else -angle)
            out.contact[k, e, i] = True
            out.contact_angle_deg[k, e, i] = beta[e][-1]

    # Type-I slippage predictor: SI^e of eq. (3.17); a side whose contact angles share one
    # polarity (SI^e = 0) is slippery by its mean angle; eq. (3.18) averages the two sides.
    slip_terms = []
    for e in (LEFT, RIGHT):
        slippage_indicator = sum(abs(b) for b in beta[e]) - abs(sum(beta[e]))
        same_polarity = slippage_indicator <= SLIPPAGE_INDICATOR_ZERO_TOL_DEG
        slip_terms.append(abs(sum(beta[e]) / len(beta[e])) if same_polarity else 0.0)
    slip_angle = (slip_terms[0] + slip_terms[1]) / 2

    # Type-II slippage predictor, eqs. (3.19)-(3.20): per side, the force zone centre (the middle
    # of the contacts' center offsets CPD) averaged with the grasp region centre C_g; the offset
    # from the finger's middle is a distance.
    offsets = []
    for e in (LEFT, RIGHT):
        cpd = [dw[i] for i in contacts[e]]
        grasp_region_center = (min(dw[i] for i in lines[e]) + max(dw[i] for i in lines[e])) / 2
        offsets.append(abs((min(cpd) + max(cpd)) / 4 + grasp_region_center / 2))
    force_offset = (offsets[0] + offsets[1]) / 2

    # Rotation predictor, eq. (3.15). The left finger pushes its primary contact towards {G} +x,
    # the right one towards -x. If the two can lie on one grasp line (the lines of the two sides'
    # tied primaries overlap) there is no couple: R_r = 0. Otherwise the object turns about the
    # midpoint of the two pivots (on each side the tied primary nearest the other side), from {G}
    # +x towards +y when the right pivot has the larger dw (sense +1). On each side the grasp points
    # past the centre's line, towards the other pivot, approach the finger: the potential
    # after-rotation contact region (PARCR). a_i is the angle between the finger plate and the line
    # from the side's pivot to a PARCR point, the turn that brings it onto the plate; R_r is the
    # smallest a_i.
    if max(ties[LEFT]) < min(ties[RIGHT]):
        sense, pivot = 1, {LEFT: max(ties[LEFT]), RIGHT: min(ties[RIGHT])}
    elif max(ties[RIGHT]) < min(ties[LEFT]):
        sense, pivot = -1, {LEFT: min(ties[LEFT]), RIGHT: max(ties[RIGHT])}
    else:
        sense = 0
    out.rotation_direction[k] = sense
    if sense == 0:
        rotation = 0.0
    else:
        centre_twice = pivot[LEFT] + pivot[RIGHT]  # twice the rotation centre's line index
        angles = []
        for e, toward in ((LEFT, sense), (RIGHT, -sense)):
            plate = (0.0, float(toward))  # along the finger, towards the PARCR
            for i in lines[e]:
                if toward * (2 * i - centre_twice) >= 0:
                    angles.append(_angle_deg(plate, (d[e][i] - d[e][pivot[e]], dw[i] - dw[pivot[e]])))
        rotation = min(angles) if angles else NO_AFTER_ROTATION_CONTACT_DEG

    # Scoring, sec. 3.3 and eq. (3.21).
    features = np.array([translation_ratio, rotation, slip_angle, force_offset])
    scores = feature_scores(features, out.finger_width_px, params)
    out.features[k] = features
    out.feature_scores[k] = scores
    out.score[k] = combined_score(scores, params)
