"""Pictures of the refinement, one per stage, in the spirit of Figs. 6.6-6.16 (OpenCV only).

Each picture is a slice of the cloud in the frame G of the pose *before* the stage, seen along one
axis of G, with the gripper's boxes before (red) and after (green) the stage:

* direction: side views along x (pitch, y-z plane) and along y (yaw, x-z plane) of the ROI
  of eq. (6.9);
* coarse, final: the view along the approach (x-y plane) of the grasp region, with the primary
  contacts;
* depth: the x-z plane with ROI-1 to ROI-3 of eqs. (6.25)-(6.27);
* finetune: the silhouette with its skeleton and the grasp rectangles (sec. 6.4).

Object points are white, obstacle (scene) points orange.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from services.core.gripper import GRIPPER, Box, Gripper2F85

from .depth import depth_rois
from .finetune import gripper_in_pixels, pose_in_plane
from .geometry import to_frame
from .result import RefinementResult
from .silhouette import skeleton_points

BEFORE = (60, 60, 230)  # BGR red
AFTER = (80, 200, 80)  # green
OBJECT = (235, 235, 235)
OBSTACLE = (60, 150, 255)
ROI = (200, 160, 60)
CONTACT = (255, 80, 255)
PANEL_PX = 420
HEADER_PX = 46
_AXIS_NAMES = "xyz"


class _Panel:
    """A square view of two axes of G, metres to pixels; the first axis runs right, the second down."""

    def __init__(self, axes: tuple[int, int], centre_m: np.ndarray, span_m: float, title: str):
        self.axes, self.centre, self.scale = axes, np.asarray(centre_m, float), PANEL_PX / span_m
        self.img = np.full((PANEL_PX + HEADER_PX, PANEL_PX, 3), 24, np.uint8)
        self.text([title, f"right: G {_AXIS_NAMES[axes[0]]}, down: G {_AXIS_NAMES[axes[1]]}, "
                          f"{1000 / self.scale * 50:.0f} mm per 50 px"])

    def px(self, points_G: np.ndarray) -> np.ndarray:
        uv = (np.asarray(points_G)[..., list(self.axes)] - self.centre) * self.scale + PANEL_PX / 2
        return np.rint(uv + (0, HEADER_PX)).astype(np.int32)

    def points(self, points_G: np.ndarray, colour, radius: int = 1) -> None:
        for u, v in self.px(points_G):
            cv2.circle(self.img, (int(u), int(v)), radius, colour, -1, cv2.LINE_AA)

    def box(self, box: Box, T_view_box: np.ndarray, colour, thickness: int = 1) -> None:
        corners = box.corners() @ T_view_box[:3, :3].T + T_view_box[:3, 3]
        hull = cv2.convexHull(self.px(corners).reshape(-1, 1, 2))
        cv2.polylines(self.img, [hull], True, colour, thickness, cv2.LINE_AA)

    def gripper(self, T_view_gripper: np.ndarray, colour, gripper: Gripper2F85, widen: int = 0) -> None:
        for name, box in gripper.collision_boxes().items():
            self.box(box, T_view_gripper, colour, (2 if name.startswith("finger") else 1) + widen)

    def text(self, lines: list[str], colour=(255, 255, 255)) -> None:
        self.img[:HEADER_PX] = 24
        for k, line in enumerate(lines):
            cv2.putText(self.img, line, (6, 17 + 19 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)


def _slice(points_G: np.ndarray, box: Box) -> np.ndarray:
    return points_G[box.contains(points_G)]


def _two_poses(T_before: np.ndarray, T_after: np.ndarray, object_base, obstacle_base, view_box: Box,
               axes: tuple[int, int], title: str, gripper: Gripper2F85, extra=None) -> np.ndarray:
    obj = _slice(to_frame(T_before, object_base), view_box)
    obs = _slice(to_frame(T_before, obstacle_base), view_box) if len(obstacle_base) else np.zeros((0, 3))
    lo, hi = np.asarray(view_box.lo), np.asarray(view_box.hi)
    panel = _Panel(axes, (lo + hi)[list(axes)] / 2, float(np.max((hi - lo)[list(axes)])), title)
    panel.points(obs, OBSTACLE)
    panel.points(obj, OBJECT)
    if extra is not None:
        extra(panel)
    panel.gripper(np.linalg.solve(T_before, T_after), AFTER, gripper, widen=2)  # under: both show if equal
    panel.gripper(np.eye(4), BEFORE, gripper)
    return panel.img


def _grow(box: Box, margin_m: tuple[float, float, float]) -> Box:
    m = np.asarray(margin_m)
    return Box(tuple(np.asarray(box.lo) - m), tuple(np.asarray(box.hi) + m))


def draw_stages(result: RefinementResult, object_points_base: np.ndarray, scene_points_base: np.ndarray | None = None,
                gripper: Gripper2F85 = GRIPPER) -> dict[str, np.ndarray]:
    """BGR images by stage name ('direction', 'coarse', 'depth', 'finetune', 'final')."""
    obj = np.asarray(object_points_base, float)
    obj = obj[np.isfinite(obj).all(axis=1)]
    scene = np.zeros((0, 3)) if scene_points_base is None else np.asarray(scene_points_base, float)
    scene = scene[np.isfinite(scene).all(axis=1)]
    P = result.stage_poses
    out = {}

    roi = _grow(gripper.pitch_yaw_roi(), (0.0, 0.0, 0.02))
    d = result.direction
    note = "" if d is None else f"pitch {np.degrees(d.pitch_rad):+.1f} deg, yaw {np.degrees(d.yaw_rad):+.1f} deg"
    views = [_two_poses(P["initial"], P["direction"], obj, scene, roi, (1, 2), f"6.1 pitch: {note}", gripper),
             _two_poses(P["initial"], P["direction"], obj, scene, roi, (0, 2), "6.1 yaw", gripper)]
    out["direction"] = np.hstack(views)

    region = _grow(gripper.grasp_region(), (0.03, 0.03, 0.0))
    c = result.coarse
    note = "" if c is None else (f"roll {np.degrees(sum(c.roll_rad)):+.1f} deg, dx {c.dx_m * 1e3:+.1f} mm, "
                                 f"dy {c.dy_m * 1e3:+.1f} mm")

    def contacts(coarse_result, T_before, T_after):
        def draw(panel):
            if coarse_result is not None and coarse_result.primary_contacts_G is not None:
                p = coarse_result.primary_contacts_G @ np.linalg.solve(T_before, T_after)[:3, :3].T
                p = p + np.linalg.solve(T_before, T_after)[:3, 3]
                panel.points(p, CONTACT, 4)
        return draw

    out["coarse"] = _two_poses(P["direction"], P["coarse"], obj, scene, region, (0, 1), f"6.2 coarse: {note}", gripper,
                               contacts(c, P["direction"], P["coarse"]))

    dp = result.depth
    note = "no object ahead" if dp is None or dp.no_depth_data else (
        f"dz {dp.dz_m * 1e3:+.1f} mm (min {dp.dz_min_m * 1e3:+.1f}, max1 {dp.dz_max1_m * 1e3:+.1f}, "
        f"max2 {dp.dz_max2_m * 1e3:+.1f})")
    view = Box((-0.09, -gripper.grasp_region_height_m / 2, -0.09), (0.09, gripper.grasp_region_height_m / 2, 0.15))

    def rois(panel):
        if dp is not None and not dp.no_depth_data:
            for box in depth_rois(gripper, dp.oz_min_m):
                panel.box(box, np.eye(4), ROI)

    out["depth"] = _two_poses(P["coarse"], P["depth"], obj, scene, view, (0, 2), f"6.3 depth: {note}", gripper, rois)
    out["finetune"] = _finetune_image(result, gripper)
    f = result.final_tuning
    note = "" if f is None else (f"roll {np.degrees(sum(f.roll_rad)):+.1f} deg, dx {f.dx_m * 1e3:+.1f} mm, "
                                 f"dy {f.dy_m * 1e3:+.1f} mm" + ("" if result.final_tuning_kept else " (not kept)"))
    out["final"] = _two_poses(P["finetune"], P["final"], obj, scene, region, (0, 1), f"6.4 final tuning: {note}",
                              gripper, contacts(f, P["finetune"], P["final"]))
    return out


def _finetune_image(result: RefinementResult, gripper: Gripper2F85) -> np.ndarray:
    sil = result.silhouette
    if sil is None:
        panel = _Panel((0, 1), np.zeros(2), 0.2, "6.4 finetuning: no silhouette")
        return panel.img
    r_px, w_px = gripper_in_pixels(sil.pixel_m, gripper)
    # Crop to the object and the gripper's reach around it, then enlarge.
    rows, cols = np.nonzero(sil.mask)
    margin = int(r_px / 2) + 4
    h, w = sil.mask.shape
    r0, r1 = max(rows.min() - margin, 0), min(rows.max() + margin + 1, h)
    c0, c1 = max(cols.min() - margin, 0), min(cols.max() + margin + 1, w)
    scale = max(1, PANEL_PX // max(r1 - r0, c1 - c0))
    img = cv2.cvtColor((sil.mask[r0:r1, c0:c1] * 150).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    for x, y in skeleton_points(sil) - (c0, r0):
        if 0 <= x < c1 - c0 and 0 <= y < r1 - r0:
            img[int(y) * scale:(int(y) + 1) * scale, int(x) * scale:(int(x) + 1) * scale] = (255, 160, 60)
    # widest first, so that coinciding poses all show
    for stage, colour, width in (("final", (80, 230, 230), 5), ("finetune", AFTER, 3), ("depth", BEFORE, 1)):
        pose = pose_in_plane(sil, result.stage_poses[stage])
        if pose is None:
            continue
        (x, y, theta), c, s = pose, np.cos(pose[2]), np.sin(pose[2])
        corners = np.array([[-r_px / 2, -w_px / 2], [r_px / 2, -w_px / 2], [r_px / 2, w_px / 2], [-r_px / 2, w_px / 2]])
        pts = (corners @ np.array([[c, s], [-s, c]]) + (x - c0, y - r0) + 0.5) * scale
        cv2.polylines(img, [np.rint(pts).astype(np.int32)], True, colour, width, cv2.LINE_AA)
    before = result.quality_before.score if result.quality_before else float("nan")
    after = result.quality_after.score if result.quality_after else float("nan")
    fine = result.finetune
    lines = [f"6.4 finetuning ({sil.source} silhouette): score {before:.3f} -> {after:.3f}",
             "red: depth-refined, green: finetuned, yellow: final" +
             ("" if fine is None else f"; {fine.iterations} skeleton points visited")]
    if img.shape[1] < PANEL_PX:  # room for the header text
        img = cv2.copyMakeBorder(img, 0, 0, 0, PANEL_PX - img.shape[1], cv2.BORDER_CONSTANT, value=(24, 24, 24))
    header = np.full((HEADER_PX, img.shape[1], 3), 24, np.uint8)
    for k, line in enumerate(lines):
        cv2.putText(header, line, (6, 17 + 19 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return np.vstack([header, img])


def write_stages(result: RefinementResult, object_points_base, scene_points_base, out_dir: str | Path,
                 gripper: Gripper2F85 = GRIPPER) -> list[Path]:
    """Write ``<stage>.png`` for every stage into out_dir; returns the paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for stage, img in draw_stages(result, object_points_base, scene_points_base, gripper).items():
        path = out_dir / f"{stage}.png"
        if not cv2.imwrite(str(path), img):
            raise OSError(f"could not write {path}")
        paths.append(path)
    return paths
