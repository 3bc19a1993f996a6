"""Class names without learned weights: a shape classifier over the object library's categories.

A learned segmenter names objects ("cup", "sports ball"); the model-free backend can only say what
shape an instance has, from its visible 3-D points measured against the support plane:

=========== ===================================================================================
``flat``     under 2 cm tall: phone, spoon, toothbrush, a marker (the thin flat group, sec. 8.3)
``box``      a rectangular footprint
``cylinder`` a round footprint with a closed top: bottle, can, glass seen from the side
``cup``      round, open at the top (its inside lies well below its rim), taller than half its width
``bowl``     the same, but wide and low
``ring``     round with a hole through which the support shows: tape roll
``ball``     the points fit a sphere resting on the support
``elongated`` over 2.5 times as long as wide and straight: marker, a bottle lying down
``curved``   elongated with a bent centre line: banana
``object``   none of these fits well
=========== ===================================================================================

Each class gets a membership score in [0, 1] from smooth ramps on the features; the scores,
with a constant score for ``object``, are normalized to sum to 1; the confidence is the winner's
share times how often that class was right on simulated clutter (:data:`CLASS_RELIABILITY`).
Ambiguous shapes (a marker 18 mm tall is half flat, half elongated) therefore get low
confidences: the burst voting of sec. 4.2 then weighs them less. Only the visible part is
measured, so an object cut by the image border or seen from a low angle is named less surely.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage as ndi

from services.vision.segmentation.base import bbox_of
from services.vision.segmentation.geometry import DepthGeometry

FLAT = "flat"
BOX = "box"
CYLINDER = "cylinder"
CUP = "cup"
BOWL = "bowl"
RING = "ring"
BALL = "ball"
ELONGATED = "elongated"
CURVED = "curved"
OBJECT = "object"
CLASSES = (FLAT, BOX, CYLINDER, CUP, BOWL, RING, BALL, ELONGATED, CURVED, OBJECT)

#: The thin flat group is "under 2 cm tall" (DESIGN.md, sec. 8.3); the ramp spans +-5 mm of it
#: because the top of a flat object is measured through the depth noise.
FLAT_HEIGHT_M = (0.015, 0.025)
#: Containers: the inside, within half the footprint radius of its centre, lies this share of the
#: height below the top (a cup's bottom is near 0; a closed can's top is at 1).
CONTAINER_INNER_DROP = (0.25, 0.45)
#: ... and the rim (the top band) surrounds that inside: this share of 12 directions around the
#: footprint's centre hold rim points (a box seen from the side shows its top edge on one side only).
CONTAINER_RIM_COVERAGE = (0.6, 0.85)
RIM_DIRECTIONS = 12
#: Cups are at least about as tall as half their diameter; bowls lower (height / diameter).
CUP_ASPECT = (0.45, 0.7)
#: The top face: points within this band below the highest (the larger of the two); the top of a
#: box or a can, the rim of a cup. Its outline tells a box from a cylinder from above or aslant.
TOP_BAND_M = 0.01
TOP_BAND_SHARE = 0.1
#: Top outline's fill of its minimum-area rectangle: a rectangle fills it (1), a disk by pi/4 = 0.785.
BOX_RECT_FILL = (0.82, 0.92)
#: Top outline's fill of its enclosing circle: a disk fills it (1), a square by 2/pi = 0.64.
ROUND_CIRCLE_FILL = (0.72, 0.85)
#: A ring's hole (support seen inside the mask's outline) holds at least this share of the outline.
RING_HOLE_SHARE = (0.04, 0.12)
#: A ball's points lie within this share of the radius of a sphere (RMS) ...
BALL_RMS_SHARE = (0.04, 0.12)
#: ... whose centre sits about one radius above the support (a resting ball), within this share,
BALL_REST_SHARE = (0.2, 0.45)
#: ... and lies behind the visible surface (convex towards the camera; a bowl's inside is concave):
#: the centre's distance from the camera exceeds the points' median by this share of the radius.
BALL_BEHIND_SHARE = (0.3, 0.7)
#: Elongated: footprint length over width, for an object lying down: lower than this share of its
#: length (an upright can seen from the side has a long thin footprint too: its visible wall).
ELONGATED_ASPECT = (2.2, 3.0)
LYING_HEIGHT_SHARE = (0.5, 0.8)
#: Curved: the sagitta of a parabola fitted to the footprint's centre line, over the width.
CURVED_SAGITTA_SHARE = (0.3, 0.6)
#: The catch-all class's score: a shape scoring less than this on every class is an ``object``.
OBJECT_SCORE = 0.15
#: Share of the instances named so that were right (the object's library category agreed with
#: evaluation.EXPECTED_CLASSES), measured on 248 clicked objects in 50 simulated cluttered views (not
#: the test scenes) and on bench/vision.py's scenes, the lower of the two where they differ much
#: (curved: 0.64 and 0.33; re-measure on real recordings). Capped at 0.95: no shape names an object
#: surely; 0.9 where fewer than 10 instances were seen. It makes the confidence, which the burst
#: voting weighs (sec. 4.2), say how far a class can be trusted, not only how clearly the shape won.
CLASS_RELIABILITY = {FLAT: 0.95, BOX: 0.94, CYLINDER: 0.6, CUP: 0.95, BOWL: 0.9, RING: 0.9, BALL: 0.85,
                     ELONGATED: 0.85, CURVED: 0.35, OBJECT: 1.0}
#: Confidence factor of an instance touching the image border (its footprint is partial).
BORDER_FACTOR = 0.7
#: Points needed for the 3-D features.
MIN_POINTS = 30


def _ramp(x: float, lo_hi: tuple[float, float]) -> float:
    lo, hi = lo_hi
    return float(np.clip((x - lo) / (hi - lo), 0.0, 1.0))


@dataclass(frozen=True)
class ShapeFeatures:
    height_m: float
    length_m: float
    width_m: float
    rect_fill: float
    circle_fill: float
    diameter_m: float
    inner_drop: float          # (top - inside height) / top, 0 when there is no inside to see
    rim_coverage: float        # share of directions around the footprint centre holding top-band points
    hole_share: float
    sphere_rms_share: float
    sphere_rest_share: float
    sphere_behind_share: float
    sagitta_share: float
    on_border: bool


def _sphere_fit(points: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Centre, radius and RMS distance off the sphere of the algebraic least-squares sphere."""
    A = np.column_stack([2 * points, np.ones(len(points))])
    b = (points ** 2).sum(1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    center = sol[:3]
    radius = float(np.sqrt(max(sol[3] + center @ center, 1e-12)))
    rms = float(np.sqrt(np.mean((np.linalg.norm(points - center, axis=1) - radius) ** 2)))
    return center, radius, rms


def shape_features(mask: np.ndarray, geometry: DepthGeometry) -> ShapeFeatures | None:
    """The features of one instance, or None without a support plane or enough depth."""
    plane = geometry.plane
    sel = mask & geometry.valid & ~geometry.jump
    if plane is None or np.count_nonzero(sel) < MIN_POINTS:
        return None
    pts = geometry.points_cam[sel].astype(np.float64)
    heights = geometry.height_m[sel].astype(np.float64)
    n = plane.normal
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    xy = np.column_stack([pts @ e1, pts @ e2]).astype(np.float32)
    top = float(np.percentile(heights, 98))

    (_, _), (rw, rl), _ = cv2.minAreaRect(xy)
    (cx, cy), radius = cv2.minEnclosingCircle(xy)
    length, width = max(rw, rl), min(rw, rl)
    top_xy = xy[heights >= top - max(TOP_BAND_M, TOP_BAND_SHARE * top)]
    top_hull_area = max(float(cv2.contourArea(cv2.convexHull(top_xy))), 1e-8)
    (_, _), (tw, tl), _ = cv2.minAreaRect(top_xy)
    (_, _), top_radius = cv2.minEnclosingCircle(top_xy)

    # The inside of a container: points near the footprint's centre, well below the top.
    centre_d = np.hypot(xy[:, 0] - cx, xy[:, 1] - cy)
    inner = heights[centre_d < 0.5 * radius]
    inner_drop = float(np.clip((top - np.median(inner)) / max(top, 1e-6), 0, 1)) if len(inner) >= MIN_POINTS else 0.0

    angles = np.arctan2(top_xy[:, 1] - cy, top_xy[:, 0] - cx)
    bins = np.floor((angles + np.pi) / (2 * np.pi) * RIM_DIRECTIONS).astype(int) % RIM_DIRECTIONS
    rim_coverage = len(np.unique(bins)) / RIM_DIRECTIONS

    # A hole in the mask through which the support is seen (a ring); on the mask's box only.
    u0, v0, u1, v1 = bbox_of(mask)
    crop = mask[v0:v1, u0:u1]
    filled = ndi.binary_fill_holes(crop)
    hole = filled & ~crop & geometry.support[v0:v1, u0:u1]
    hole_share = float(np.count_nonzero(hole)) / max(np.count_nonzero(filled), 1)

    center, r_s, rms = _sphere_fit(pts)
    center_height = float(center @ n + plane.offset_m)
    rest_share = abs(center_height - r_s) / max(r_s, 1e-6)
    behind_share = (float(np.linalg.norm(center)) - float(np.median(np.linalg.norm(pts, axis=1)))) / max(r_s, 1e-6)

    # The centre line: a parabola across the footprint's long axis.
    sagitta_share = 0.0
    if length > 2 * max(width, 1e-6):
        centered = xy - xy.mean(0)
        _, _, vt = np.linalg.svd(centered, full_matrices=False)
        along, across = centered @ vt[0], centered @ vt[1]
        a2 = np.polyfit(along, across, 2)[0]
        sagitta_share = abs(a2) * (length / 2) ** 2 / max(width, 1e-6)

    on_border = bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
    return ShapeFeatures(height_m=top, length_m=float(length), width_m=float(width),
                         rect_fill=top_hull_area / max(tw * tl, 1e-8),
                         circle_fill=top_hull_area / max(np.pi * top_radius ** 2, 1e-8),
                         diameter_m=2 * float(radius), inner_drop=inner_drop, rim_coverage=rim_coverage,
                         hole_share=hole_share,
                         sphere_rms_share=rms / max(r_s, 1e-6), sphere_rest_share=rest_share,
                         sphere_behind_share=behind_share,
                         sagitta_share=float(sagitta_share), on_border=on_border)


def class_scores(f: ShapeFeatures) -> dict[str, float]:
    """Membership of every class (before normalization)."""
    flat = 1.0 - _ramp(f.height_m, FLAT_HEIGHT_M)
    solid = 1.0 - flat
    round_ = _ramp(f.circle_fill, ROUND_CIRCLE_FILL)
    ring = _ramp(f.hole_share, RING_HOLE_SHARE) * round_
    container = _ramp(f.inner_drop, CONTAINER_INNER_DROP) * _ramp(f.rim_coverage, CONTAINER_RIM_COVERAGE) * (1.0 - ring)
    cup_like = _ramp(f.height_m / max(f.diameter_m, 1e-6), CUP_ASPECT)
    ball = ((1.0 - _ramp(f.sphere_rms_share, BALL_RMS_SHARE)) * (1.0 - _ramp(f.sphere_rest_share, BALL_REST_SHARE))
            * _ramp(f.sphere_behind_share, BALL_BEHIND_SHARE))
    elongation = (_ramp(f.length_m / max(f.width_m, 1e-6), ELONGATED_ASPECT)
                  * (1.0 - _ramp(f.height_m / max(f.length_m, 1e-6), LYING_HEIGHT_SHARE)))
    curved = elongation * _ramp(f.sagitta_share, CURVED_SAGITTA_SHARE)
    closed = solid * (1.0 - container) * (1.0 - ring) * (1.0 - ball)
    scores = {
        FLAT: flat,
        BOX: closed * _ramp(f.rect_fill, BOX_RECT_FILL) * (1.0 - round_) * (1.0 - elongation),
        CYLINDER: closed * round_ * (1.0 - elongation),
        CUP: solid * container * cup_like,
        BOWL: solid * container * (1.0 - cup_like),
        RING: solid * ring,
        BALL: solid * ball,
        ELONGATED: closed * elongation * (1.0 - curved),
        CURVED: solid * (1.0 - container) * curved,
        OBJECT: OBJECT_SCORE,
    }
    return scores


class ShapeClassifier:
    """Names an instance by its shape; see the module docstring for the classes."""

    classes = CLASSES

    def classify(self, mask: np.ndarray, geometry: DepthGeometry) -> tuple[str, float, dict[str, float]]:
        """(class name, confidence in [0, 1], normalized score of every class)."""
        features = shape_features(mask, geometry)
        if features is None:
            return OBJECT, OBJECT_SCORE, {OBJECT: OBJECT_SCORE}   # no shape to measure: barely a guess
        raw = class_scores(features)
        total = sum(raw.values())
        scores = {k: v / total for k, v in raw.items()}
        name = max(scores, key=scores.get)
        confidence = scores[name] * CLASS_RELIABILITY[name]
        if features.on_border and name != OBJECT:
            confidence *= BORDER_FACTOR
        return name, float(confidence), scores
