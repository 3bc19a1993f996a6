"""Scoring a segmenter against the simulated world's ground truth (tests and ``bench/vision.py``).

* :func:`rgbd_of` turns a simulated frame into the vision modules' :class:`RGBD`.
* :func:`touching_scene` builds clutter where objects touch: the world's random placement keeps
  1 cm between objects, so each object is slid towards the cluster until it touches the others.
* :func:`click_points` picks, per visible object, the pixel a user would click: the one deepest
  inside its ground-truth mask.
* :func:`clicked_ious` runs the user-point selection (sec. 4.2) at those pixels and scores the
  selected masks by IoU.

Only evaluation uses the simulator's ground truth; nothing that plans or segments may.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from schemas.sensing import Intrinsics
from services.core.frames import RGBD
from services.vision.segmentation.base import Instance

#: An object is clickable when at least this many of its pixels are visible (0.5 % of a 640x480
#: image): a user does not point at a sliver peeking out from behind another object.
MIN_CLICKABLE_PX = 1500
#: Sliding objects together: step (m) and the gap (m) at which two objects count as touching.
SLIDE_STEP_M = 0.002
TOUCH_GAP_M = 0.001
SLIDE_MAX_STEPS = 300

#: Shape classes (``shape_classes.py``) that fairly name each library object as it may lie.
EXPECTED_CLASSES: dict[str, tuple[str, ...]] = {
    "spoon": ("flat",), "toothbrush": ("flat",), "cell_phone": ("flat",), "marker": ("flat", "elongated"),
    "box_cube": ("box",), "box_long": ("box", "elongated"), "box_flat": ("box", "flat"),
    "box_tall": ("box",), "box_small": ("box",), "remote": ("box", "flat", "elongated"),
    "cup": ("cup",), "glass": ("cup", "cylinder"), "mug": ("cup",),
    "bottle": ("cylinder",), "bottle_small": ("cylinder",), "can": ("cylinder",),
    "bowl": ("bowl",), "tape_roll": ("ring", "bowl"),
    "tennis_ball": ("ball",), "golf_ball": ("ball",), "orange": ("ball",),
    "banana": ("curved", "elongated"),
}


def rgbd_of(frame) -> RGBD:
    """A simulated frame (``services.sim.camera.Frame``) as an RGBD; the instance ids stay behind."""
    k = frame.intrinsics
    return RGBD(color_rgb=frame.color_rgb, depth_m=frame.depth_m, T_base_cam=frame.T_base_cam,
                intrinsics=Intrinsics(width_px=k.width_px, height_px=k.height_px, fx_px=k.fx_px, fy_px=k.fy_px,
                                      cx_px=k.cx_px, cy_px=k.cy_px),
                stamp_s=frame.stamp_s, camera=frame.camera)


def look_at(eye_base: Sequence[float], target_base: Sequence[float], T_gripper_cam: np.ndarray) -> np.ndarray:
    """T_base_gripper that puts the camera at ``eye_base`` looking at ``target_base``, image rows horizontal."""
    eye, target = np.asarray(eye_base, float), np.asarray(target_base, float)
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-6 else np.array([0.0, -1.0, 0.0])
    T_base_cam = np.eye(4)
    T_base_cam[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T_base_cam[:3, 3] = eye
    return T_base_cam @ np.linalg.inv(T_gripper_cam)


def touching_scene(world, seed: int, objects: Sequence[str], region_half_m: tuple[float, float] = (0.15, 0.18)):
    """Reset ``world`` (a ``SimWorld``) with ``objects``, then slide each towards the cluster's centre
    until it touches one already placed, and let the scene settle. Returns the ground truth."""
    import mujoco

    world.reset(seed, list(objects), region_half_m=region_half_m)
    m, d = world.model, world.data
    bodies = [m.body(f"obj{k}").id for k in range(len(objects))]
    geoms = [np.flatnonzero((m.geom_bodyid == b) & (m.geom_contype > 0)) for b in bodies]
    qpos = [m.jnt_qposadr[m.body_jntadr[b]] for b in bodies]

    def gap(k: int, others: list[int]) -> float:
        return min(mujoco.mj_geomDistance(m, d, g1, g2, 0.05, None)
                   for j in others for g1 in geoms[k] for g2 in geoms[j])

    xy = np.array([d.qpos[a:a + 2] for a in qpos])
    center = xy.mean(axis=0)
    order = list(np.argsort(np.linalg.norm(xy - center, axis=1)))
    placed = [order[0]]
    for k in order[1:]:
        a = qpos[k]
        for _ in range(SLIDE_MAX_STEPS):
            g = gap(k, placed)
            to_center = center - d.qpos[a:a + 2]
            dist = np.linalg.norm(to_center)
            if g <= TOUCH_GAP_M or dist < 1e-4:
                break
            d.qpos[a:a + 2] += to_center / dist * min(SLIDE_STEP_M, max(g - TOUCH_GAP_M / 2, 1e-4), dist)
            mujoco.mj_kinematics(m, d)
        placed.append(k)
    mujoco.mj_forward(m, d)
    world.settle()
    return world.ground_truth()


def contact_gaps_m(world) -> list[float]:
    """Each object's smallest gap (m) to any other object of ``world``'s scene (negative: penetration)."""
    import mujoco

    m, d = world.model, world.data
    n = len(world.objects)
    geoms = [np.flatnonzero((m.geom_bodyid == m.body(f"obj{k}").id) & (m.geom_contype > 0)) for k in range(n)]
    return [min(mujoco.mj_geomDistance(m, d, g1, g2, 0.05, None)
                for j in range(n) if j != k for g1 in geoms[k] for g2 in geoms[j]) for k in range(n)]


def click_points(instance_ids: np.ndarray, min_px: int = MIN_CLICKABLE_PX) -> dict[int, tuple[int, int]]:
    """Object id -> (u, v): the pixel deepest inside each visible object's mask (ids > 0)."""
    out = {}
    for k in np.unique(instance_ids):
        if k <= 0:
            continue
        mask = (instance_ids == k).astype(np.uint8)
        if np.count_nonzero(mask) < min_px:
            continue
        depth_in = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
        v, u = np.unravel_index(int(np.argmax(depth_in)), depth_in.shape)
        out[int(k)] = (int(u), int(v))
    return out


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return np.count_nonzero(a & b) / union if union else 0.0


@dataclass(frozen=True)
class ClickResult:
    object_id: int
    pixel_uv: tuple[int, int]
    iou: float
    class_name: str          # of the selected instance ("" when none was selected)
    confidence: float


def clicked_ious(instances: Sequence[Instance], instance_ids: np.ndarray, radius_px: float | None = None,
                 min_px: int = MIN_CLICKABLE_PX) -> list[ClickResult]:
    """Click every visible object; IoU of the instance the user-point filter selects (0 if none)."""
    from services.vision.selection import USER_POINT_RADIUS_PX, select_at_pixel

    radius = USER_POINT_RADIUS_PX if radius_px is None else radius_px
    out = []
    for k, (u, v) in click_points(instance_ids, min_px).items():
        chosen = select_at_pixel(instances, (u, v), radius)
        score = iou(chosen.mask, instance_ids == k) if chosen is not None else 0.0
        out.append(ClickResult(k, (u, v), score, chosen.class_name if chosen else "",
                               chosen.confidence if chosen else 0.0))
    return out
