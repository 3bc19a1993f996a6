"""Scoring the services against the simulated world's ground truth (tests and benchmarks).

* :func:`look_at`: the gripper pose that points the hand camera at a point.
* :func:`touching_scene` builds clutter where objects touch: the world's random placement keeps
  1 cm between objects, so each object is slid towards the cluster until it touches the others.
* Where a user clicks, from the ground-truth instance ids (``SimWorld.capture_with_ids``):
  :func:`click_centroid` and :func:`click_nearest`; :func:`click_points` (per visible object, the
  pixel deepest inside its mask), :func:`iou` and :func:`clicked_ious` (the user-point selection of
  sec. 4.2 at those pixels, scored by IoU) are ``services.vision.segmentation.scoring``'s, for
  any labelled recording.
* :func:`pose_error`: a pose against the ground truth, up to the object's symmetries.

Only evaluation uses the simulator's ground truth; nothing that plans or segments may, and no
service imports this module.
"""
from __future__ import annotations

from typing import Sequence

import mujoco
import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from services.core.frames import RGBD
from services.sim.meshes import mesh_of_spec
from services.sim.objects import ObjectSpec
# The generic scoring (interior clicks, IoU, clicked IoUs) lives with the segmentation, for any
# recording's labels; imported here so that the simulator's evaluation offers it beside its own.
from services.vision.segmentation.scoring import click_points, clicked_ious, iou  # noqa: F401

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


def look_at(eye_base: Sequence[float], target_base: Sequence[float], T_gripper_cam: np.ndarray) -> np.ndarray:
    """T_base_gripper that puts the camera optical frame at ``eye_base`` looking at ``target_base``
    (both in B, metres), its image x axis horizontal, so the image is upright."""
    eye, target = np.asarray(eye_base, float), np.asarray(target_base, float)
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-6 else np.array([0.0, -1.0, 0.0])  # straight down
    T_base_cam = np.eye(4)
    T_base_cam[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T_base_cam[:3, 3] = eye
    return T_base_cam @ np.linalg.inv(T_gripper_cam)


def touching_scene(world, seed: int, objects: Sequence[str], region_half_m: tuple[float, float] = (0.15, 0.18)):
    """Reset ``world`` (a ``SimWorld``) with ``objects``, then slide each towards the cluster's centre
    until it touches one already placed, and let the scene settle. Returns the ground truth."""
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
    m, d = world.model, world.data
    n = len(world.objects)
    geoms = [np.flatnonzero((m.geom_bodyid == m.body(f"obj{k}").id) & (m.geom_contype > 0)) for k in range(n)]
    return [min(mujoco.mj_geomDistance(m, d, g1, g2, 0.05, None)
                for j in range(n) if j != k for g1 in geoms[k] for g2 in geoms[j]) for k in range(n)]


def click_centroid(frame: RGBD, instance_ids: np.ndarray, instance: int) -> tuple[int, int]:
    """(u, v): the pixel of ``instance`` (with a depth reading) nearest to the centroid of its pixels,
    as a user clicks an object."""
    rows, cols = np.nonzero((instance_ids == instance) & (frame.depth_m > 0))
    i = np.argmin((rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2)
    return int(cols[i]), int(rows[i])


def click_nearest(frame: RGBD, instance_ids: np.ndarray, instance: int) -> tuple[int, int]:
    """(u, v): the pixel of ``instance`` nearest to the camera (a cup's or mug's rim, seen from above)."""
    depth = np.where((instance_ids == instance) & (frame.depth_m > 0), frame.depth_m, np.inf)
    row, col = np.unravel_index(np.argmin(depth), depth.shape)
    return int(col), int(row)


SYMMETRY_TOLERANCE_M = 0.002
"""A turn is a symmetry for evaluation when it moves no surface sample farther than this off the
surface: about the D435's depth noise at arm's length, so what the camera cannot tell apart (a box
whose sides differ by 1 mm turned a quarter) is no error of the pose estimate."""


def symmetries(spec: ObjectSpec) -> list[np.ndarray]:
    """Transforms S in O with mesh(S p) = mesh(p) within SYMMETRY_TOLERANCE_M, among the 24 turns
    that map the axes of O onto each other about the centre of the object's bounds: the 4 half-turns
    of a box (more when two sides are equal), 2 of the banana, the identity of a mug. (The turn about
    a round object's axis is left to ``pose_error(round_about_z=True)``.)"""
    mesh = mesh_of_spec(spec)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    vertices, triangles = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    samples = np.vstack([vertices, vertices[triangles].mean(1)])           # corners and face centres
    center = (mesh.get_min_bound() + mesh.get_max_bound()) / 2
    out = []
    for R in Rotation.create_group("O").as_matrix():                       # the cube's 24 turns
        S = np.eye(4)
        S[:3, :3] = np.round(R)
        S[:3, 3] = center - S[:3, :3] @ center
        moved = (samples @ S[:3, :3].T + S[:3, 3]).astype(np.float32)
        if scene.compute_distance(o3d.core.Tensor(moved)).numpy().max() < SYMMETRY_TOLERANCE_M:
            out.append(S)
    return out


def pose_error(T_est: np.ndarray, T_true: np.ndarray, spec: ObjectSpec, round_about_z: bool = False) -> tuple[float, float]:
    """(translation m, rotation deg) of T_est against T_true, the smallest over the object's
    symmetries; ``round_about_z``: a body of revolution about z_O, only the axis direction counts."""
    best = (np.inf, np.inf)
    for S in symmetries(spec):
        T = T_true @ S
        dt = float(np.linalg.norm(T_est[:3, 3] - T[:3, 3]))
        if round_about_z:
            cos = np.clip(T_est[:3, 2] @ T[:3, 2], -1, 1)
            dr = float(np.degrees(np.arccos(cos)))
        else:
            dr = float(np.degrees(Rotation.from_matrix(T[:3, :3].T @ T_est[:3, :3]).magnitude()))
        if dt + np.radians(dr) * 0.1 < best[0] + np.radians(best[1]) * 0.1:   # nearest twin; 1 rad ~ 0.1 m, an object's size
            best = (dt, dr)
    return best
