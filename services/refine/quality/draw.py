"""Pictures of the quality measure (OpenCV only): one pose's low-level features over the silhouette
in the manner of Fig. 3.7, and a score map over (x, y)."""
from __future__ import annotations

import math

import cv2
import numpy as np

from .batch import evaluate_batch
from .inputs import validate_inputs
from .projection import line_origins, points_on_lines
from .result import LEFT, RIGHT, QualityBatch
from .scoring import FEATURE_NAMES

# BGR colours of Fig. 3.7.
RECTANGLE = (40, 40, 230)  # the grasp rectangle (red)
GRASP_LINE = (90, 90, 90)
GRPV_COLOUR = {LEFT: (208, 224, 64), RIGHT: (160, 40, 160)}  # turquoise, purple
CONTACT = (0, 0, 255)  # red points
NORMAL = (60, 200, 60)  # green lines
SILHOUETTE = 215  # grey level of object pixels
TARGET_SIZE_PX = 640  # pictures are scaled up to about this many pixels across
_SHIFT = 4  # cv2 sub-pixel bits
_HEADER_PX = 44
_MAP_POSES_PER_CALL = 20_000


class _View:
    """Maps image points to a crop of the silhouette scaled up by an integer factor."""

    def __init__(self, x0: int, y0: int, scale: int) -> None:
        self.x0, self.y0, self.scale = x0, y0, scale

    def point(self, x: float, y: float) -> tuple[int, int]:
        # pixel (col, row) fills [col - 0.5, col + 0.5] and becomes scale x scale pixels
        one = self.scale * (1 << _SHIFT)
        return round((x - self.x0 + 0.5) * one), round((y - self.y0 + 0.5) * one) + _HEADER_PX * (1 << _SHIFT)

    def line(self, img, a, b, colour, thickness=1) -> None:
        cv2.line(img, self.point(*a), self.point(*b), colour, thickness, cv2.LINE_AA, _SHIFT)


def _canvas(silhouette: np.ndarray, x0: int, y0: int, x1: int, y1: int, scale: int) -> np.ndarray:
    """The silhouette crop [x0, x1) x [y0, y1) (beyond the image: background), scaled, in BGR,
    under a header strip for text."""
    height, width = silhouette.shape
    crop = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cy0, cx0, cy1, cx1 = max(y0, 0), max(x0, 0), min(y1, height), min(x1, width)
    crop[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0] = silhouette[cy0:cy1, cx0:cx1] * SILHOUETTE
    big = cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    big = cv2.copyMakeBorder(big, _HEADER_PX, 0, 0, 0, cv2.BORDER_CONSTANT, value=0)
    return cv2.cvtColor(big, cv2.COLOR_GRAY2BGR)


def _text(img: np.ndarray, lines: list[str]) -> None:
    for k, line in enumerate(lines):
        cv2.putText(img, line, (6, 18 + 20 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)


def _summary(q: QualityBatch, k: int) -> list[str]:
    x, y, theta = q.poses[k]
    head = f"pose x={x:.1f} y={y:.1f} theta={math.degrees(theta):.1f} deg   score {q.score[k]:.3f}"
    if q.collision[k]:
        return [head, "collision (I_c = 1)"]
    if q.missing[k]:
        return [head, "missing (I_m = 1)"]
    values = ", ".join(f"{name} {value:.2f}" for name, value in zip(FEATURE_NAMES, q.features[k]))
    return [head, values]


def draw_pose(silhouette, pose, open_width_px, finger_width_px, n_lines) -> tuple[np.ndarray, QualityBatch]:
    """One pose over the silhouette, like Fig. 3.7: grasp rectangle (red) with the fingers'
    footprints beyond it (thin red, their thickness), grasp lines (grey), the
    GRPV as segments from each finger to its grasp point (left turquoise, right purple), the
    contact region (red points) and contact normals (green). Returns (BGR image, the evaluation)."""
    mask = validate_inputs(silhouette, np.zeros((0, 3)), open_width_px, finger_width_px, n_lines).silhouette
    q = evaluate_batch(mask, np.atleast_2d(np.asarray(pose)), open_width_px, finger_width_px, n_lines)
    (x, y, theta), r, w = q.poses[0], q.open_width_px, q.finger_width_px
    half = math.ceil(0.7 * max(r, w)) + 8
    scale = max(1, TARGET_SIZE_PX // (2 * half))
    view = _View(round(x) - half, round(y) - half, scale)
    img = _canvas(mask, view.x0, view.y0, view.x0 + 2 * half + 1, view.y0 + 2 * half + 1, scale)

    c, s = math.cos(theta), math.sin(theta)

    def in_image(dr, dw):  # a point of {G} in image coordinates, eqs. (3.1)-(3.2)
        return points_on_lines(*line_origins(x, y, c, s, dw), c, s, dr)

    for dw in q.line_offset_px:
        view.line(img, in_image(-r / 2, dw), in_image(r / 2, dw), GRASP_LINE)
    corners = [in_image(sx * r / 2, sy * w / 2) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    for a, b in zip(corners, corners[1:] + corners[:1]):
        view.line(img, a, b, RECTANGLE, 2)
    t = q.finger_thickness_px  # the fingers' footprints, swept for the collision indicator
    for side in (-1, 1):
        footprint = [in_image(side * (r / 2 + u), v * w / 2) for u, v in ((0, -1), (t, -1), (t, 1), (0, 1))]
        for a, b in zip(footprint, footprint[1:]):
            view.line(img, a, b, RECTANGLE, 1)

    normal_len = 0.1 * r
    for e, finger_dr in ((LEFT, -r / 2), (RIGHT, r / 2)):
        for i, dw in enumerate(q.line_offset_px):
            if np.isnan(q.grasp_distance_px[0, e, i]):
                continue
            grasp_point = q.grasp_point_px[0, e, i]
            view.line(img, in_image(finger_dr, dw), grasp_point, GRPV_COLOUR[e], 2)
            if q.contact[0, e, i]:
                view.line(img, grasp_point, grasp_point + normal_len * q.normal[0, e, i], NORMAL, 2)
                cv2.circle(img, view.point(*grasp_point), 4 << _SHIFT, CONTACT, -1, cv2.LINE_AA, _SHIFT)
    _text(img, _summary(q, 0))
    return img, q


def score_map(
    silhouette, open_width_px, finger_width_px, n_lines, *, stride_px=4, n_thetas=36, theta_rad: float | None = None
):
    """Scores over a grid of centres every ``stride_px`` pixels, each at its best theta among
    ``n_thetas`` angles in [0, pi) (theta and theta + pi are the same gripper), or at ``theta_rad``.
    Only centres within r/2 + w/2 of the object's bounding box are evaluated (others miss).

    Returns (scores (rows, cols) float64, best theta per cell (rows, cols), xs (cols,), ys (rows,)).
    """
    mask = validate_inputs(silhouette, np.zeros((0, 3)), open_width_px, finger_width_px, n_lines).silhouette
    rows, cols = np.nonzero(mask)
    reach = math.ceil(open_width_px / 2 + finger_width_px / 2)
    height, width = mask.shape
    xs = np.arange(max(cols.min() - reach, 0), min(cols.max() + reach, width - 1) + 1, stride_px)
    ys = np.arange(max(rows.min() - reach, 0), min(rows.max() + reach, height - 1) + 1, stride_px)
    thetas = np.array([theta_rad]) if theta_rad is not None else np.arange(n_thetas) * (math.pi / n_thetas)
    gy, gx, gt = np.meshgrid(ys, xs, thetas, indexing="ij")
    poses = np.column_stack([gx.ravel(), gy.ravel(), gt.ravel()])
    parts = np.array_split(poses, -(-len(poses) // _MAP_POSES_PER_CALL))  # keeps only the scores in memory
    scores = np.concatenate(
        [evaluate_batch(mask, part, open_width_px, finger_width_px, n_lines).score for part in parts]
    )
    scores = scores.reshape(len(ys), len(xs), len(thetas))
    best = scores.argmax(axis=2)
    return scores.max(axis=2), thetas[best], xs, ys


def draw_score_map(silhouette, open_width_px, finger_width_px, n_lines, **grid) -> tuple[np.ndarray, np.ndarray]:
    """The score map as a picture: colour = score (viridis, dark = 0; each cell covers the stride
    around its centre), the silhouette outline in white and the best pose's grasp rectangle in red.
    ``grid`` goes to :func:`score_map`. Returns (BGR image, best pose (x, y, theta))."""
    mask = validate_inputs(silhouette, np.zeros((0, 3)), open_width_px, finger_width_px, n_lines).silhouette
    scores, best_theta, xs, ys = score_map(mask, open_width_px, finger_width_px, n_lines, **grid)
    k = np.unravel_index(np.argmax(scores), scores.shape)
    best_pose = np.array([xs[k[1]], ys[k[0]], best_theta[k]], dtype=float)

    stride = int(xs[1] - xs[0]) if len(xs) > 1 else int(ys[1] - ys[0]) if len(ys) > 1 else 1
    block = np.repeat(np.repeat(np.rint(scores * 255).astype(np.uint8), stride, axis=0), stride, axis=1)
    cells = np.zeros(mask.shape, np.uint8)
    top, left = max(int(ys[0]) - stride // 2, 0), max(int(xs[0]) - stride // 2, 0)
    h, w = min(block.shape[0], mask.shape[0] - top), min(block.shape[1], mask.shape[1] - left)
    cells[top : top + h, left : left + w] = block[:h, :w]
    scale = max(1, TARGET_SIZE_PX // max(mask.shape))
    cells = cv2.resize(cells, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    img = cv2.applyColorMap(cells, cv2.COLORMAP_VIRIDIS)
    img = cv2.copyMakeBorder(img, _HEADER_PX, 0, 0, 0, cv2.BORDER_CONSTANT, value=0)
    view = _View(0, 0, scale)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    outlines = [np.array([view.point(px, py) for px, py in contour[:, 0, :]], np.int32) for contour in contours]
    cv2.polylines(img, outlines, True, (255, 255, 255), 1, cv2.LINE_AA, _SHIFT)
    x, y, theta = best_pose
    c, s = math.cos(theta), math.sin(theta)
    r, w = float(open_width_px), float(finger_width_px)
    corners = [
        points_on_lines(*line_origins(x, y, c, s, sy * w / 2), c, s, sx * r / 2)
        for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))
    ]
    for a, b in zip(corners, corners[1:] + corners[:1]):
        view.line(img, a, b, RECTANGLE, 2)
    fixed = grid.get("theta_rad")
    mode = "best theta per cell" if fixed is None else f"theta {math.degrees(fixed):.1f} deg"
    title = f"score map ({mode}), max {scores.max():.3f}"
    _text(img, [title, f"best pose x={x:.0f} y={y:.0f} theta={math.degrees(theta):.1f} deg"])
    return img, best_pose
