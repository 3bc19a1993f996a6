"""Simulated frames for the detection tests: a world, a scene, a frame, a click."""
from __future__ import annotations

import numpy as np

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from schemas.sensing import Intrinsics
from services.sim.camera import Frame
from services.sim.world import SimWorld
from services.core.frames import RGBD


def rgbd_of(frame: Frame, with_pose: bool = True) -> RGBD:
    """The shared frame type from a simulated frame (intrinsics as the schema type)."""
    k = frame.intrinsics
    return RGBD(color_rgb=frame.color_rgb, depth_m=frame.depth_m,
                intrinsics=Intrinsics(width_px=k.width_px, height_px=k.height_px, fx_px=k.fx_px, fy_px=k.fy_px,
                                      cx_px=k.cx_px, cy_px=k.cy_px),
                T_base_cam=frame.T_base_cam if with_pose else None, stamp_s=frame.stamp_s)


def capture(world: SimWorld, seed: int, objects: list[str], placement: str = "center", **reset_options):
    """Reset the world to a scene and take one frame from the home view: (object states, frame)."""
    states = world.reset(seed, objects, placement=placement, **reset_options)
    return states, world.capture(1)[0]


def click_center(frame: Frame, instance: int) -> tuple[int, int]:
    """The pixel of ``instance`` nearest to the centroid of its pixels, as a user clicks an object."""
    rows, cols = np.nonzero((frame.instance_ids == instance) & (frame.depth_m > 0))
    i = np.argmin((rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2)
    return int(cols[i]), int(rows[i])


def click_nearest(frame: Frame, instance: int) -> tuple[int, int]:
    """The pixel of ``instance`` nearest to the camera (a cup's or mug's rim, seen from above)."""
    depth = np.where((frame.instance_ids == instance) & (frame.depth_m > 0), frame.depth_m, np.inf)
    row, col = np.unravel_index(np.argmin(depth), depth.shape)
    return int(col), int(row)
