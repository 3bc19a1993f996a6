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
from scipy.special import ndtr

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


# ------------------------------------------------------------------------------------------------
# Depth sensor models. Both take clean z-depth and the per-pixel instance ids and surface albedo luma
# of the render, and share the artefact steps below; the world uses the D435 model with its
# defaults, the data generator (services/sim/randomized.py) draws their parameters per scene.


def _depth_edges(z: np.ndarray, window_px: int, jump_m: float, planar: bool = False) -> np.ndarray:
    """Pixels whose window spans a depth step larger than jump_m (occluding contours).

    ``planar``: a step is measured against the plane through the neighbours instead (the second
    difference of inverse depth, which is affine in the pixel coordinates on any plane), so that a
    table seen at a grazing angle, whose depth changes fast from pixel to pixel, is no edge."""
    k = np.ones((window_px, window_px), np.uint8)
    if not planar:
        return (cv2.dilate(z, k) - cv2.erode(z, k)) > jump_m
    inv = np.where(z > 0, 1.0 / np.maximum(z, 1e-6), 0).astype(np.float32)
    s = max(1, window_px // 2)
    pad = np.pad(inv, s, mode="edge")
    h, w = z.shape
    d2x = np.abs(pad[s:s + h, 2 * s:] + pad[s:s + h, :w] - 2 * inv)
    d2y = np.abs(pad[2 * s:, s:s + w] + pad[:h, s:s + w] - 2 * inv)
    step_m = np.maximum(d2x, d2y) * z * z                 # an inverse-depth error back in metres
    return cv2.dilate((step_m > jump_m).view(np.uint8), k).astype(bool)


def _dark_hole_p(albedo_luma: np.ndarray, dark_luma: float, dark_hole_p: float) -> np.ndarray:
    """Chance of no reading on a dark surface: rises linearly from 0 at dark_luma to dark_hole_p at black."""
    return np.clip((dark_luma - albedo_luma.astype(np.float32)) * (dark_hole_p / dark_luma), 0, None)


def _thin_parts(instance_ids: np.ndarray, thin_px: int) -> np.ndarray:
    """Pixels of parts narrower than thin_px: what a morphological opening of each instance's mask removes."""
    k_thin = np.ones((thin_px, thin_px), np.uint8)
    thin = np.zeros(instance_ids.shape, bool)
    present = np.flatnonzero(np.bincount(instance_ids.ravel() - instance_ids.min()))
    for i in present + instance_ids.min():
        mask = (instance_ids == i).view(np.uint8)
        thin |= mask.astype(bool) & (cv2.morphologyEx(mask, cv2.MORPH_OPEN, k_thin) == 0)
    return thin


def occlusion_shadow(z: np.ndarray, fx_baseline_px_m: float, side: int = 1) -> np.ndarray:
    """Pixels the second view of an active or stereo sensor cannot see (no reading there).

    The second imager (or the projector) sits ``baseline`` along +x (``side`` = 1) of the reference
    one; a pixel is hidden when a nearer surface ``k`` pixels towards that side has a disparity
    larger by more than ``k`` (disparity = fx * baseline / z). That is the band of holes real
    RealSense and Kinect frames show beside the edge of every object standing in front of something.
    With g = disparity - side * x the test is "some pixel further along the row has a larger g":
    a running maximum, one pass per row. The band at the image border that the second view does not
    cover (the black stripe at the left of every D435 frame) is hidden as well.
    """
    disparity = np.where(z > 0, fx_baseline_px_m / np.maximum(z, 1e-6), 0).astype(np.float32)
    x = np.arange(z.shape[1], dtype=np.float32)
    if side > 0:
        g = disparity - x
        ahead = np.maximum.accumulate(g[:, ::-1], axis=1)[:, ::-1]       # max over j >= x
        ahead = np.concatenate([ahead[:, 1:], np.full((z.shape[0], 1), -np.inf, np.float32)], axis=1)
    else:
        g = disparity + x
        ahead = np.maximum.accumulate(g, axis=1)                         # max over j <= x
        ahead = np.concatenate([np.full((z.shape[0], 1), -np.inf, np.float32), ahead[:, :-1]], axis=1)
    # The border band the second view does not cover: a pixel whose match would fall outside its image.
    outside = (x[None, :] < disparity) if side > 0 else (x[None, :] + disparity > z.shape[1] - 1)
    return (ahead > g) | (outside & (z > 0))


def _flying_pixels(rng: np.random.Generator, z: np.ndarray, edge: np.ndarray, p: float, window_px: int) -> np.ndarray:
    """Depth at a fraction p of the edge pixels replaced by a value between the fore- and background
    around it: the mixed readings a sensor's matching window or a ToF pixel makes at a contour."""
    if p <= 0:
        return z
    k = np.ones((window_px, window_px), np.uint8)
    near, far = cv2.erode(z, k), cv2.dilate(z, k)
    fly = edge & (rng.random(z.shape, dtype=np.float32) < p)
    t = rng.random(z.shape, dtype=np.float32)
    return np.where(fly, near + t * (far - near), z)


def _uniform(rng: np.random.Generator, shape: tuple[int, int], blob_px: float) -> np.ndarray:
    """Uniform [0, 1) per pixel; with blob_px > 0 spatially correlated over about that many pixels,
    so that thresholding it gives holes in blobs and runs, as real depth images have, not salt and pepper."""
    if blob_px <= 0:
        return rng.random(shape, dtype=np.float32)
    return ndtr(_normal(rng, shape, blob_px)).astype(np.float32)


def _normal(rng: np.random.Generator, shape: tuple[int, int], blob_px: float) -> np.ndarray:
    """Standard normal per pixel; with blob_px > 0 smoothed over about that many pixels (the matching
    window of a stereo sensor correlates its error) and scaled back to unit deviation."""
    g = rng.standard_normal(shape, dtype=np.float32)
    if blob_px <= 0:
        return g
    g = cv2.GaussianBlur(g, (0, 0), blob_px)
    return g / max(float(g.std()), 1e-6)


@dataclass(frozen=True)
class DepthNoise:
    """A D435-like depth error model.

    * Noise: Gaussian in disparity, so the z error grows with the square of depth:
      sigma_z = z^2 * subpixel / (f_stereo * baseline) (Intel's depth RMS formula).
    * Holes (reading 0): outside the working range; near depth edges (stereo occlusion and
      matching failures at discontinuities); on parts thinner than a few pixels; on dark surfaces
      that return little of the IR projector pattern; optionally on shiny surfaces and in the
      band the right imager cannot see (``stereo_shadow``).
    * Optionally flying pixels at edges (depth between fore- and background).
    * Quantization to the D435's default depth unit of 1 mm.

    The optional artefacts are off by default, so the world's frames (and every evaluation measured
    on them) stay as they were; the data generator turns them on.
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
    shiny_hole_p: float = 0.0        # [choice] chance of a hole on a specular surface (off: the world's default)
    flying_pixel_p: float = 0.0      # [choice] chance an edge pixel reads between fore- and background (off)
    stereo_shadow: bool = False      # [choice] holes where the right imager is occluded (off)
    planar_edges: bool = False       # [choice] edges against the local plane, not the raw window range (off)
    blob_px: float = 0.0             # [choice] holes and noise correlated over this many pixels (0: per pixel)

    def __post_init__(self):
        for name in ("edge_hole_p", "dark_hole_p", "shiny_hole_p", "flying_pixel_p"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"DepthNoise.{name} must be in [0, 1], got {getattr(self, name)}")
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise ValueError(f"DepthNoise.min_depth_m must be in (0, max_depth_m), got {self.min_depth_m}")

    def sigma_m(self, depth_m: np.ndarray | float) -> np.ndarray:
        z = np.asarray(depth_m)
        return z * z * (self.subpixel_px / (self.stereo_fx_px * self.baseline_m))

    def apply(self, rng: np.random.Generator, depth_m: np.ndarray, instance_ids: np.ndarray,
              albedo_luma: np.ndarray, *, shiny: np.ndarray | None = None,
              fx_px: float | None = None) -> np.ndarray:
        """Noisy depth from clean z-depth; ``albedo_luma`` (0..1) is the surface colour per pixel,
        ``shiny`` (bool, optional) marks specular surfaces, ``fx_px`` is the depth image's focal
        length (default ``stereo_fx_px``; the stereo shadow's width in pixels scales with it)."""
        z = depth_m.astype(np.float32)
        valid = (z >= self.min_depth_m) & (z <= self.max_depth_m)

        # Chance of a hole per pixel: the largest of the edge, dark- and shiny-surface chances.
        edge = _depth_edges(z, self.edge_window_px, self.edge_jump_m, self.planar_edges)
        p_hole = _dark_hole_p(albedo_luma, self.dark_luma, self.dark_hole_p)
        p_hole[edge] = np.maximum(p_hole[edge], self.edge_hole_p)
        if shiny is not None and self.shiny_hole_p > 0:
            p_hole[shiny] = np.maximum(p_hole[shiny], self.shiny_hole_p)
        holes = _uniform(rng, z.shape, self.blob_px) < p_hole
        holes |= _thin_parts(instance_ids, self.thin_px)
        if self.stereo_shadow:
            holes |= occlusion_shadow(z, (fx_px or self.stereo_fx_px) * self.baseline_m)

        # Disparity noise maps to z noise through the depth-squared law.
        noisy = z + _normal(rng, z.shape, self.blob_px) * self.sigma_m(z).astype(np.float32)
        noisy = _flying_pixels(rng, noisy, edge, self.flying_pixel_p, self.edge_window_px)
        noisy = np.round(noisy / self.depth_unit_m) * self.depth_unit_m
        valid &= (noisy >= self.min_depth_m) & (noisy <= self.max_depth_m)    # a sensor reports its range only
        return np.where(valid & ~holes, noisy, 0).astype(np.float32)


@dataclass(frozen=True)
class KinectNoise:
    """A Kinect-like (v1, structured light; also the Asus Xtion / PrimeSense family) depth error model.

    * Disparity measured in 1/8 pixel steps [Khoshelham & Elberink 2012], so depth is quantised in
      steps growing with z^2 (about 3 mm at 1 m), and Gaussian noise sigma_z = k * z^2.
    * Range 0.5 to 4 m: nothing closer than about half a metre.
    * Holes where the projector, 7.5 cm beside the IR camera, casts an occlusion shadow; at depth
      edges; on dark and shiny surfaces; on thin parts (the correlation window is 9 px wide).
    * Flying pixels at edges, and quantisation to 1 mm as the driver reports it.
    """

    baseline_m: float = 0.075        # [Khoshelham & Elberink 2012] IR projector to IR camera
    fx_px_640: float = 580.0         # [Khoshelham & Elberink 2012] IR camera focal length at 640x480
    disparity_step_px: float = 0.125  # [Khoshelham & Elberink 2012] 1/8 pixel disparity resolution
    sigma_k_per_m: float = 1.43e-3   # [Khoshelham & Elberink 2012] sigma_z = k z^2 (about 4 cm at 5 m)
    min_depth_m: float = 0.5         # [data sheet] near limit of the Kinect v1 / Xtion
    max_depth_m: float = 4.0         # [data sheet] far limit
    depth_unit_m: float = 0.001      # [driver] OpenNI reports millimetres
    edge_jump_m: float = 0.02        # [choice] as DepthNoise
    edge_window_px: int = 5          # [choice] as DepthNoise
    edge_hole_p: float = 0.4         # [choice] fewer edge holes than stereo; the shadow makes most of them
    thin_px: int = 5                 # [choice] the 9 px correlation window loses parts about half its width
    dark_luma: float = 0.1           # [choice] as DepthNoise
    dark_hole_p: float = 0.6         # [choice] as DepthNoise
    shiny_hole_p: float = 0.5        # [choice] specular surfaces send the pattern away
    flying_pixel_p: float = 0.5      # [choice] mixed readings at contours, common in Kinect clouds
    shadow: bool = True              # [Khoshelham & Elberink 2012] the projector's occlusion shadow
    blob_px: float = 1.5             # [choice] the 9 px correlation window makes holes and noise come in blobs

    def __post_init__(self):
        for name in ("edge_hole_p", "dark_hole_p", "shiny_hole_p", "flying_pixel_p"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"KinectNoise.{name} must be in [0, 1], got {getattr(self, name)}")
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise ValueError(f"KinectNoise.min_depth_m must be in (0, max_depth_m), got {self.min_depth_m}")

    def sigma_m(self, depth_m: np.ndarray | float) -> np.ndarray:
        z = np.asarray(depth_m)
        return self.sigma_k_per_m * z * z

    def apply(self, rng: np.random.Generator, depth_m: np.ndarray, instance_ids: np.ndarray,
              albedo_luma: np.ndarray, *, shiny: np.ndarray | None = None,
              fx_px: float | None = None) -> np.ndarray:
        """As :meth:`DepthNoise.apply`; ``fx_px`` defaults to the Kinect's at 640x480."""
        fb = (fx_px or self.fx_px_640) * self.baseline_m
        z = depth_m.astype(np.float32)
        valid = (z >= self.min_depth_m) & (z <= self.max_depth_m)

        edge = _depth_edges(z, self.edge_window_px, self.edge_jump_m, planar=True)
        p_hole = _dark_hole_p(albedo_luma, self.dark_luma, self.dark_hole_p)
        p_hole[edge] = np.maximum(p_hole[edge], self.edge_hole_p)
        if shiny is not None:
            p_hole[shiny] = np.maximum(p_hole[shiny], self.shiny_hole_p)
        holes = _uniform(rng, z.shape, self.blob_px) < p_hole
        holes |= _thin_parts(instance_ids, self.thin_px)
        if self.shadow:
            holes |= occlusion_shadow(z, fb)

        noisy = z + _normal(rng, z.shape, self.blob_px) * self.sigma_m(z).astype(np.float32)
        noisy = _flying_pixels(rng, noisy, edge, self.flying_pixel_p, self.edge_window_px)
        # Quantised disparity: depth takes the values fb / (n * step) only.
        step = self.disparity_step_px
        disparity = np.round(fb / np.maximum(noisy, 1e-3) / step) * step
        noisy = fb / np.maximum(disparity, step)
        noisy = np.round(noisy / self.depth_unit_m) * self.depth_unit_m
        valid &= (noisy >= self.min_depth_m) & (noisy <= self.max_depth_m)    # a sensor reports its range only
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
