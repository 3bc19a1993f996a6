"""The quality measure of chapter 3 for one pose at a time, step by step as the text reads.

This is the readable reference: the batch path (batch.py) must give the same results. It is slow
(pure Python loops over lines and points); use :func:`services.refine.quality.evaluate_batch`.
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
    closing_offsets_px,
    coarse_step,
    line_offsets_px,
    line_origins,
    points_on_lines,
    pose_directions,
    to_gripper_frame,
)
from .result import LEFT, RIGHT, QualityBatch
from .scoring import combined_score, feature_scores

CLOSING_FORCE_G = {LEFT: (1.0, 0.0), RIGHT: (-1.0, 0.0)}
"""F^e of eq. (3.16) in {G}: each finger pushes towards the other."""


def evaluate_reference(silhouette, poses, open_width_px, finger_width_px, n_lines,
                       params: QualityParams = DEFAULT_QUALITY) -> QualityBatch:
    """Same contract as :func:`services.refine.quality.evaluate_batch`, one pose at a time."""
    inputs = validate_inputs(silhouette, poses, open_width_px, finger_width_px, n_lines)
    dw = line_offsets_px(inputs.finger_width_px, inputs.n_lines)
    out = QualityBatch.allocate(inputs.poses, dw, inputs.open_width_px, inputs.finger_width_px)
    cos_t, sin_t = pose_directions(inputs.poses[:, 2])
    for k, (x, y, _) in enumerate(inputs.poses):
        _evaluate_pose(inputs.silhouette, x, y, cos_t[k], sin_t[k], inputs.open_width_px, dw, out, k, params)
    return out


def _on_object(mask: np.ndarray, px: float, py: float) -> bool:
    """The pixel value at an image point (nearest pixel); beyond the image is background."""
    col, row = int(np.rint(px)), int(np.rint(py))
    return 0 <= row < mask.shape[0] and 0 <= col < mask.shape[1] and bool(mask[row, col])


def _outermost_intersection(on_object, start: int, direction: int, step: int, last: int) -> int | None:
    """Index j of the outermost grasp point seen from the end point ``start`` (sec. 3.2.1): a coarse
    search inwards with step d_step for a point of value 1, then a fine backward search with step 1
    to where the run of 1s begins (its outward neighbour is 0: [0, 1, ...]). None: no grasp point."""
    j = start + direction * step
    while 0 < j < last:
        if on_object(j):
            while on_object(j - direction):  # stops at the previous coarse point at the latest
                j -= direction
            return j
        j += direction * step
    return None


def _angle_deg(u, v) -> float:
    """The angle between two 2-D vectors, in [0, 180] degrees."""
    cross = u[0] * v[1] - u[1] * v[0]
    dot = u[0] * v[0] + u[1] * v[1]
    return math.degrees(np.arctan2(abs(cross), dot))


def _evaluate_pose(mask, x, y, cos_t, sin_t, open_width_px, dw, out: QualityBatch, k: int,
                   params: QualityParams) -> None:
    n_lines = len(dw)
    dr = closing_offsets_px(open_width_px)
    last = len(dr) - 1
    step = coarse_step(last)
    origins = [line_origins(x, y, cos_t, sin_t, dw[i]) for i in range(n_lines)]

    def point(i: int, j: int):
        return points_on_lines(*origins[i], cos_t, sin_t, dr[j])

    # Collision indicator I_c (sec. 3.2.1): an end point of a grasp line on the object means a
    # finger lands on it; the extraction stops.
    if any(_on_object(mask, *point(i, 0)) or _on_object(mask, *point(i, last)) for i in range(n_lines)):
        out.collision[k] = True
        return

    # GRPV, eq. (3.4): the outermost intersection of every line on each side.
    grasp_j = {LEFT: [], RIGHT: []}
    for i in range(n_lines):
        on_line = lambda j, i=i: _on_object(mask, *point(i, j))  # noqa: E731
        grasp_j[LEFT].append(_outermost_intersection(on_line, 0, +1, step, last))
        grasp_j[RIGHT].append(_outermost_intersection(on_line, last, -1, step, last))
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
