"""The eye-in-hand RGB-D camera: D435-like intrinsics, headless MuJoCo rendering and a depth noise model.

Frames: the camera optical frame C (z forward, x right, y down). MuJoCo cameras look along their
-z with y up, so C = MuJoCo camera frame rotated 180 deg about x (``R_MJCAM_OPTICAL``).
Depth images hold z-depth along the optical axis in metres, 0 where the sensor has no reading
(the RealSense convention). Frames are :class:`services.core.frames.RGBD`, as from any camera; the
ground-truth instance ids travel beside them (``SimWorld.capture_with_ids``), for evaluation only:
0 = table and background, -1 = the robot itself, 1..N = the scene's objects in the order they were
given to ``SimWorld.reset``.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from schemas.sensing import Intrinsics

BACKGROUND_ID = 0
ROBOT_ID = -1


#: D435 colour stream at 640x480 (data sheet: 69 x 42 deg FOV -> fx = fy ~ 615 px). MuJoCo renders
#: square pixels with the principal point at the image centre, so cx, cy are exactly centred.
D435_COLOR_640x480 = Intrinsics(width_px=640, height_px=480, fx_px=615.0, fy_px=615.0, cx_px=320.0, cy_px=240.0)

#: Where the camera sits on the gripper (T_gripper_cam): beside the housing, just behind the palm
#: plane (so the housing does not block the view), 50 mm off the finger axis along +y and tilted
#: 10 deg so that its optical axis meets the approach axis about 0.25 m in front of the gripper
#: [choice, like the wrist camera of a Kinova Gen3 bracelet].
CAMERA_OFFSET_G_M = (0.0, 0.05, -0.033)
CAMERA_TILT_RAD = np.radians(10.0)


def T_gripper_cam_default() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("x", CAMERA_TILT_RAD).as_matrix()  # tilts z_C towards -y_G
    T[:3, 3] = CAMERA_OFFSET_G_M
    return T


R_MJCAM_OPTICAL = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class DepthNoise:
    """A D435-like depth error model.

    * Noise: Gaussian in disparity, so the z error grows with the square of depth:
      sigma_z = z^2 * subpixel / (f_stereo * baseline) (Intel's depth RMS formula).
    * Holes (reading 0): outside the working range; near depth edges (stereo occlusion and
      matching failures at discontinuities); on parts thinner than a few pixels; on dark surfaces
      that return little of the IR projector pattern.
    * Quantization to the D435's default depth unit of 1 mm.
    """

    baseline_m: float = 0.050        # [data sheet] D435 stereo baseline
    stereo_fx_px: float = 383.0      # [choice] depth imager focal length at 640x480, as D435 units report
    subpixel_px: float = 0.08        # [Intel's depth RMS formula] typical subpixel RMS
    min_depth_m: float = 0.105       # [choice] after the data sheet's min-Z of about 0.1 m at low resolution
    max_depth_m: float = 3.0         # [choice] tabletop range; beyond it the sensor says nothing useful here
    depth_unit_m: float = 0.001      # [data sheet] default depth unit
    edge_jump_m: float = 0.02        # [choice] a depth step this large within the window is an edge
    edge_window_px: int = 5          # [choice] odd window size of the edge test
    edge_hole_p: float = 0.6         # [choice] chance an edge pixel reads 0
    thin_px: int = 4                 # [choice] parts narrower than this (pixels) read 0
    dark_luma: float = 0.12          # [choice] albedo luma below this starts losing readings
    dark_hole_p: float = 0.7         # [choice] chance of a hole on a pure black surface

    def sigma_m(self, depth_m: np.ndarray | float) -> np.ndarray:
        z = np.asarray(depth_m)
        return z * z * (self.subpixel_px / (self.stereo_fx_px * self.baseline_m))

    def apply(self, rng: np.random.Generator, depth_m: np.ndarray, instance_ids: np.ndarray,
              albedo_luma: np.ndarray) -> np.ndarray:
        """Noisy depth from clean z-depth; ``albedo_luma`` (0..1) is the surface colour per pixel."""
        z = depth_m.astype(np.float32)
        valid = (z >= self.min_depth_m) & (z <= self.max_depth_m)

        # Chance of a hole per pixel: the largest of the edge and dark-surface chances.
        k = np.ones((self.edge_window_px, self.edge_window_px), np.uint8)
        edge = (cv2.dilate(z, k) - cv2.erode(z, k)) > self.edge_jump_m
        p_hole = np.clip((self.dark_luma - albedo_luma.astype(np.float32)) * (self.dark_hole_p / self.dark_luma),
                         0, None)
        p_hole[edge] = np.maximum(p_hole[edge], self.edge_hole_p)
        holes = rng.random(z.shape, dtype=np.float32) < p_hole

        # Parts narrower than thin_px vanish: what a morphological opening of their mask removes.
        k_thin = np.ones((self.thin_px, self.thin_px), np.uint8)
        present = np.flatnonzero(np.bincount(instance_ids.ravel() - instance_ids.min()))
        for i in present + instance_ids.min():
            mask = (instance_ids == i).view(np.uint8)
            holes |= mask.astype(bool) & (cv2.morphologyEx(mask, cv2.MORPH_OPEN, k_thin) == 0)

        # Disparity noise maps to z noise through the depth-squared law.
        noisy = z + rng.standard_normal(z.shape, dtype=np.float32) * self.sigma_m(z).astype(np.float32)
        noisy = np.round(noisy / self.depth_unit_m) * self.depth_unit_m
        return np.where(valid & ~holes, noisy, 0).astype(np.float32)


def check_renderable(k: Intrinsics) -> None:
    """MuJoCo renders square pixels with the principal point at the image centre; other intrinsics
    would describe frames the renderer does not make."""
    if k.fx_px != k.fy_px or (k.cx_px, k.cy_px) != (k.width_px / 2, k.height_px / 2):
        raise ValueError(f"intrinsics: the simulated camera needs fx_px == fy_px and (cx_px, cy_px) at the image "
                         f"centre ({k.width_px / 2}, {k.height_px / 2}), got fx_px={k.fx_px}, fy_px={k.fy_px}, "
                         f"cx_px={k.cx_px}, cy_px={k.cy_px}")


class Renderer:
    """Renders colour, clean depth and geom ids of one MuJoCo camera, headless (EGL)."""

    def __init__(self, model: mujoco.MjModel, camera_name: str, intrinsics: Intrinsics,
                 visible_groups: tuple[int, ...] = (0, 1, 2)):
        try:
            self._renderer = mujoco.Renderer(model, intrinsics.height_px, intrinsics.width_px)
        except mujoco.FatalError as exc:
            raise RuntimeError(f"no OpenGL context ({exc}). MuJoCo picks its GL backend when first imported: "
                               f"import services.sim before mujoco, or set MUJOCO_GL=egl in the environment") from exc
        for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_FOG", "mjRND_HAZE"):
            self._renderer.scene.flags[getattr(mujoco.mjtRndFlag, flag)] = False  # 3x faster, no effect on depth
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = [int(g in visible_groups) for g in range(len(self._option.geomgroup))]
        self._camera = camera_name

    def render(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb uint8 HxWx3, z-depth float32 HxW in metres, geom id int32 HxW with -1 for none)."""
        r = self._renderer
        r.update_scene(data, self._camera, self._option)
        rgb = r.render()
        r.enable_depth_rendering()
        depth = r.render()
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        seg = r.render()
        r.disable_segmentation_rendering()
        geom_ids = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1).astype(np.int32)  # int(): an enum compares per element in Python
        return rgb, depth, geom_ids

    def close(self) -> None:
        self._renderer.close()
