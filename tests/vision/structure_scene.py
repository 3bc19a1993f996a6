"""A ray-cast RGB-D frame of what real frames show and our renders do not: a small table with a box
on it, the larger floor beneath, a lower bench behind the table, a robot-like base rising from the
floor beside the table (at the image border), a shelf higher than the table and a frame profile
passing overhead.

Everything is an axis-aligned box in the base frame B (z up); the frame is rendered at any size
with the same camera, so the same scene serves 320x240, 640x480 and 1280x720 tests.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from schemas.sensing import Intrinsics
from services.core.frames import RGBD

TABLE_TOP_Z_M = 0.70
BOX_HEIGHT_M = 0.10
#: name: ((x0, y0, z0), (x1, y1, z1)) in B, RGB
BODIES: dict[str, tuple[tuple[tuple[float, float, float], tuple[float, float, float]], tuple[int, int, int]]] = {
    "floor": (((-5.0, -5.0, -0.1), (5.0, 5.0, 0.0)), (90, 90, 95)),
    "table": (((-0.15, -0.14, TABLE_TOP_Z_M - 0.03), (0.15, 0.12, TABLE_TOP_Z_M)), (200, 160, 120)),
    # A bench behind the table, 15 cm lower and larger in view: a plane under the box, not its support.
    "bench": (((-0.80, 0.12, 0.50), (0.80, 0.90, 0.55)), (120, 70, 50)),
    "box": (((0.0, 0.0, TABLE_TOP_Z_M), (0.08, 0.06, TABLE_TOP_Z_M + BOX_HEIGHT_M)), (40, 90, 200)),
    # Rises from the floor beside the table, higher than the table: a robot's base or column.
    "robot_base": (((0.23, -0.12, 0.0), (0.40, 0.12, 0.95)), (150, 150, 155)),
    # A shelf board beside the table, higher than the box's top.
    "shelf": (((-0.50, -0.15, 0.84), (-0.22, 0.30, 0.86)), (230, 230, 225)),
    # An aluminium frame profile crossing the whole view, 0.4 m over the table.
    "profile": (((-3.0, -0.08, 1.08), (3.0, -0.04, 1.12)), (175, 180, 185)),
}
EYE_B = np.array([0.02, -0.40, 1.50])
TARGET_B = np.array([0.02, 0.02, TABLE_TOP_Z_M])
#: Focal length at 640 px wide (a D435's colour camera); other sizes scale it.
FX_640_PX = 615.0


@dataclass(frozen=True)
class StructureFrame:
    frame: RGBD
    T_base_cam: np.ndarray         # the camera's pose, also when ``frame`` carries none
    body_ids: np.ndarray           # (H, W) int: index into BODY_NAMES of what each pixel sees
    box_top_uv: tuple[int, int]    # the pixel of the box top's centre

    def mask_of(self, name: str) -> np.ndarray:
        return self.body_ids == BODY_NAMES.index(name)

    def pixel_of(self, point_b) -> tuple[int, int]:
        return _project(self.frame.intrinsics, self.T_base_cam, np.asarray(point_b, float))


BODY_NAMES = tuple(BODIES)


def camera_pose() -> np.ndarray:
    """T_base_cam looking from EYE_B at TARGET_B (optical frame: x right, y down, z forward)."""
    z = TARGET_B - EYE_B
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = EYE_B
    return T


def _project(k: Intrinsics, T_base_cam: np.ndarray, point_b: np.ndarray) -> tuple[int, int]:
    T_cam_base = np.linalg.inv(T_base_cam)
    p = T_cam_base[:3, :3] @ point_b + T_cam_base[:3, 3]
    return int(round(k.fx_px * p[0] / p[2] + k.cx_px)), int(round(k.fy_px * p[1] / p[2] + k.cy_px))


@functools.lru_cache(maxsize=None)
def structure_frame(width_px: int = 640, height_px: int = 480, noise_m: float = 0.0005, seed: int = 0,
                    with_pose: bool = True) -> StructureFrame:
    """The scene at ``width_px`` x ``height_px``, 1 mm depth units and Gaussian noise ``noise_m``."""
    f = FX_640_PX * width_px / 640.0
    k = Intrinsics(width_px=width_px, height_px=height_px, fx_px=f, fy_px=f,
                   cx_px=(width_px - 1) / 2, cy_px=(height_px - 1) / 2)
    T = camera_pose()
    v, u = np.mgrid[0:height_px, 0:width_px]
    rays_c = np.stack([(u - k.cx_px) / f, (v - k.cy_px) / f, np.ones_like(u, float)], -1).reshape(-1, 3)
    rays_b = rays_c @ T[:3, :3].T
    best_t = np.full(len(rays_b), np.inf)
    ids = np.zeros(len(rays_b), int)
    with np.errstate(divide="ignore", invalid="ignore"):
        for i, ((lo, hi), _) in enumerate(BODIES.values()):
            t0 = (np.asarray(lo) - EYE_B) / rays_b
            t1 = (np.asarray(hi) - EYE_B) / rays_b
            near = np.nanmax(np.minimum(t0, t1), axis=1)
            far = np.nanmin(np.maximum(t0, t1), axis=1)
            hit = (near <= far) & (near > 0) & (near < best_t)
            best_t[hit], ids[hit] = near[hit], i
    depth = (best_t * rays_c[:, 2]).reshape(height_px, width_px)   # z-depth: t along a ray of unit z
    rng = np.random.default_rng(seed)
    depth = np.round((depth + rng.normal(0, noise_m, depth.shape)) / 0.001) * 0.001
    ids = ids.reshape(height_px, width_px)
    colours = np.array([c for _, c in BODIES.values()], np.uint8)
    color = np.clip(colours[ids].astype(int) + rng.integers(-4, 5, (height_px, width_px, 3)), 0, 255).astype(np.uint8)
    frame = RGBD(color_rgb=color, depth_m=depth.astype(np.float32), intrinsics=k, T_base_cam=T if with_pose else None)
    lo, hi = BODIES["box"][0]
    top = ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2])
    return StructureFrame(frame, T, ids, _project(k, T, np.asarray(top)))
