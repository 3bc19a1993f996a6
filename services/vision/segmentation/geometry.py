"""Depth-image geometry for model-free segmentation: sensor noise, hole filling, the support plane,
depth jumps and concave creases.

Everything is in the camera optical frame C (x right, y down, z forward); depth is z in metres,
0 where the sensor has no reading. Thresholds scale with the depth noise measured in the frame
itself (sigma_z = a z^2, the stereo law), so one set of constants serves the simulated D435, a
real D435 and noisier sensors alike: nothing here is tuned to one camera.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from services.core.support import (PlaneFitParams, SupportPlane, fit_support_plane, fit_support_under_click,
                                   up_in_camera)

# --- noise ---------------------------------------------------------------------------------------
#: Window (px) of the local mean a pixel's noise is measured against; the stereo law sigma = a z^2
#: is fitted to the residuals of fully valid windows (their median absolute deviation).
NOISE_WINDOW_PX = 5
#: Smallest depth noise assumed (m): 1 mm depth quantization (the D435's default unit) alone gives
#: 0.29 mm, and a threshold resting on a smaller sigma would follow quantization steps.
SIGMA_FLOOR_M = 0.0005
#: Scale from a median absolute deviation to a Gaussian sigma.
MAD_TO_SIGMA = 1.4826

# --- depth jumps ---------------------------------------------------------------------------------
#: A step between neighbouring pixels is a jump (an occlusion edge) beyond the largest of these:
JUMP_MIN_M = 0.006          # a fixed floor: 6 mm, twice the thinnest wall a surface could slope by in a pixel
JUMP_RELATIVE = 0.025       # 2.5 % of the depth: a surface up to 85 deg from facing the camera steps
                            # less than this per pixel at a 615 px focal length (D435 640x480)
JUMP_SIGMAS = 8.0           # 8 sigma of the measured noise (difference of two pixels: 5.7 sigma of each)
#: Window (px) of the valid depths around a hole: a hole whose surroundings span a jump is part of
#: that edge (stereo leaves hole bands at occlusion edges).
JUMP_HOLE_WINDOW_PX = 5

# --- hole filling --------------------------------------------------------------------------------
FILL_SIGMA_PX = 1.5         # Gaussian of the normalized convolution that fills holes inside smooth surfaces
FILL_ITERATIONS = 2         # each pass fills holes up to about 2 px deep from their rim
FILL_MIN_SUPPORT = 0.25     # share of valid weight a hole pixel needs around it to be filled

# --- the support plane ---------------------------------------------------------------------------
PLANE_SUBSAMPLE_PX = 4      # the fit takes every 4th pixel each way: 19 k points at 640x480, plenty for one plane
PLANE_MIN_DISTANCE_M = 0.002  # RANSAC inlier distance floor ...
PLANE_SIGMAS = 3.0          # ... or 3 sigma of the noise at the scene's median depth
#: The whole frame is searched (not a crop around a click), where the table may hold a smaller share:
#: 300 RANSAC iterations [choice]; a steep or badly calibrated real view still finds its table
#: with 30 deg of tilt allowed from base +z [choice], given a camera pose. 10 % and 3 planes: the defaults.
PLANE_FIT = PlaneFitParams(max_points=20_000, ransac_iterations=300, max_tilt_deg=30.0)
#: Side (px) of the window whose median depth is the clicked point: a click on a hole a few pixels
#: wide (at an edge, on a dark spot) still means the surface around it [choice: the detector's 9 px].
CLICK_PROBE_PX = 9
#: A pixel is on the support when within the larger of these of the plane, above it beyond:
HEIGHT_MIN_M = 0.006        # 6 mm: a phone lying flat (7-9 mm) still stands out of a clean D435 frame
HEIGHT_SIGMAS = 4.0         # 4 sigma of the noise at that pixel's depth

# --- concave creases -----------------------------------------------------------------------------
NORMALS_WINDOW_PX = 7       # OpenCV's FALS normals window (its largest): 4 mm across at 0.4 m
SMOOTH_DIAMETER_PX = 7      # bilateral smoothing of the depth before normals ...
SMOOTH_RANGE_MIN_M = 0.01   # ... mixing depths within 1 cm ...
SMOOTH_RANGE_SIGMAS = 4.0   # ... or 4 sigma of the noise, so noise is averaged but edges are not
CREASE_HALF_BASELINE_PX = 5  # normals compared 5 px each side of a pixel: a fold spread by the smoothing still shows
#: (n2 - n1) . (p2 - p1)/|p2 - p1| below minus this is a concave fold: 2 sin(14.5 deg), a 29 deg fold.
CREASE_MIN = 0.5
#: On the support (which is flat), this quantile of the same statistic is pure noise; the crease
#: threshold rises to it when the frame is noisier than the floor above allows for.
CREASE_NOISE_QUANTILE = 0.999
CREASE_MIN_FLAT_PX = 500    # support pixels needed to measure that quantile


@dataclass(frozen=True)
class DepthGeometry:
    """Per-pixel geometry of one depth image (all arrays (H, W) unless noted)."""

    depth_m: np.ndarray          # float32, holes inside smooth surfaces filled
    valid: np.ndarray            # bool, depth_m > 0
    points_cam: np.ndarray       # (H, W, 3) float32, zeros where not valid
    noise_coeff: float           # a in sigma_z = a z^2 (1/m)
    plane: SupportPlane | None
    height_m: np.ndarray         # float32 height above the support (0 where no plane or no depth)
    support: np.ndarray          # bool: on the support plane
    above: np.ndarray            # bool: clearly above it (everything valid when there is no plane)
    below: np.ndarray            # bool: clearly below it (beyond the table edge: background)
    jump: np.ndarray             # bool: depth discontinuities, hole bands at them included
    concave: np.ndarray          # bool: concave folds (where touching objects and the support meet)
    crease_threshold: float      # the crease threshold used in this frame

    def sigma_m(self, depth_m: np.ndarray | float) -> np.ndarray:
        """The depth noise (m) this frame shows at ``depth_m``."""
        z = np.asarray(depth_m, dtype=np.float32)
        return np.maximum(self.noise_coeff * z * z, SIGMA_FLOOR_M)


def noise_coefficient(depth_m: np.ndarray) -> float:
    """a in sigma_z = a z^2, from each fully valid window's centre minus its mean."""
    valid = (depth_m > 0).astype(np.float32)
    k = (NOISE_WINDOW_PX, NOISE_WINDOW_PX)
    full = cv2.blur(valid, k) > 0.999
    if np.count_nonzero(full) < 100:
        return 0.0                    # nearly no depth to measure on: the thresholds' floors rule
    z = depth_m[full]
    r = (z - cv2.blur(depth_m, k)[full]) / (z * z)
    mad = float(np.median(np.abs(r - np.median(r))))
    # The window mean contains the centre pixel: the residual's variance is sigma^2 (1 - 1/n).
    return MAD_TO_SIGMA * mad / np.sqrt(1.0 - 1.0 / NOISE_WINDOW_PX ** 2)


def jump_threshold_m(depth_m: np.ndarray, noise_coeff: float) -> np.ndarray:
    z = np.asarray(depth_m, dtype=np.float32)
    return np.maximum(np.maximum(JUMP_MIN_M, JUMP_RELATIVE * z), JUMP_SIGMAS * noise_coeff * z * z)


def _window_range(depth_m: np.ndarray, valid: np.ndarray, size_px: int) -> tuple[np.ndarray, np.ndarray]:
    """(max, max - min) of the valid depths in each size x size window (max 0 where none is valid)."""
    kernel = np.ones((size_px, size_px), np.uint8)
    z_max = cv2.dilate(np.where(valid, depth_m, 0).astype(np.float32), kernel)
    z_min = -cv2.dilate(np.where(valid, -depth_m, -np.float32(1e6)).astype(np.float32), kernel)
    return z_max, z_max - z_min


def fill_holes(depth_m: np.ndarray, noise_coeff: float) -> np.ndarray:
    """Holes inside smooth surfaces filled by normalized convolution; holes at depth jumps stay 0."""
    z = depth_m.astype(np.float32, copy=True)
    for _ in range(FILL_ITERATIONS):
        valid = z > 0
        weight = cv2.GaussianBlur(valid.astype(np.float32), (0, 0), FILL_SIGMA_PX)
        mean = cv2.GaussianBlur(z, (0, 0), FILL_SIGMA_PX) / np.maximum(weight, 1e-6)
        _, spread = _window_range(z, valid, JUMP_HOLE_WINDOW_PX)
        fill = ~valid & (weight > FILL_MIN_SUPPORT) & (spread < jump_threshold_m(mean, noise_coeff))
        z[fill] = mean[fill]
    return z


def depth_jumps(depth_m: np.ndarray, valid: np.ndarray, noise_coeff: float) -> np.ndarray:
    """Pixels beside a step larger than the jump threshold, and holes whose surroundings span one."""
    thr = jump_threshold_m(depth_m, noise_coeff)
    jump = np.zeros(depth_m.shape, bool)
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        step = (np.abs(depth_m[b] - depth_m[a]) > np.minimum(thr[a], thr[b])) & valid[a] & valid[b]
        jump[a] |= step
        jump[b] |= step
    z_max, spread = _window_range(depth_m, valid, JUMP_HOLE_WINDOW_PX)
    jump |= ~valid & (z_max > 0) & (spread > jump_threshold_m(z_max, noise_coeff))
    return jump


def image_support_plane(points_cam: np.ndarray, valid: np.ndarray, distance_m: float,
                        T_base_cam: np.ndarray | None = None, seed: int = 0) -> SupportPlane | None:
    """The support plane of a depth image ((H, W, 3) points in C, valid mask): the core fit on a
    PLANE_SUBSAMPLE_PX pixel grid, facing the camera and, given the camera pose, facing base +z."""
    sub = (slice(None, None, PLANE_SUBSAMPLE_PX), slice(None, None, PLANE_SUBSAMPLE_PX))
    return fit_support_plane(points_cam[sub][valid[sub]], distance_m=distance_m, up=up_in_camera(T_base_cam),
                             params=PLANE_FIT, seed=seed)


def click_point_cam(points_cam: np.ndarray, valid: np.ndarray, click_uv: tuple[float, float]) -> np.ndarray | None:
    """The clicked surface's 3-D point in C: the median of the valid points in the CLICK_PROBE_PX
    window at ``click_uv`` (u = column, v = row), None when the sensor saw nothing there."""
    h, w = valid.shape
    u, v = int(round(click_uv[0])), int(round(click_uv[1]))
    half = CLICK_PROBE_PX // 2
    rows, cols = slice(max(v - half, 0), min(v + half + 1, h)), slice(max(u - half, 0), min(u + half + 1, w))
    window = valid[rows, cols]
    if not window.any():
        return None
    return np.median(points_cam[rows, cols][window], axis=0).astype(np.float64)


def click_support_plane(points_cam: np.ndarray, valid: np.ndarray, distance_m: float, click_uv: tuple[float, float],
                        T_base_cam: np.ndarray | None = None, seed: int = 0) -> SupportPlane | None:
    """The support plane under the object clicked at ``click_uv``: the core's fit under a click (the
    detector's too) on the PLANE_SUBSAMPLE_PX grid; the whole image's plane when the click has no depth."""
    point = click_point_cam(points_cam, valid, click_uv)
    if point is None:
        return image_support_plane(points_cam, valid, distance_m, T_base_cam, seed)
    sub = (slice(None, None, PLANE_SUBSAMPLE_PX), slice(None, None, PLANE_SUBSAMPLE_PX))
    return fit_support_under_click(points_cam[sub][valid[sub]], point, distance_m=distance_m, T_base_cam=T_base_cam,
                                   seed=seed)


def concave_creases(depth_m: np.ndarray, valid: np.ndarray, K: np.ndarray, noise_coeff: float,
                    jump: np.ndarray, flat: np.ndarray) -> tuple[np.ndarray, float]:
    """Concave folds of the surface (LCCP's convexity test on normals a baseline apart) and the
    threshold used. ``flat`` marks pixels known to be flat (the support), to measure the noise floor."""
    h, w = depth_m.shape
    z_ref = float(np.median(depth_m[valid])) if valid.any() else 1.0
    sigma_ref = max(noise_coeff * z_ref * z_ref, SIGMA_FLOOR_M)
    smooth = cv2.bilateralFilter(depth_m.astype(np.float32), SMOOTH_DIAMETER_PX,
                                 max(SMOOTH_RANGE_MIN_M, SMOOTH_RANGE_SIGMAS * sigma_ref), SMOOTH_DIAMETER_PX / 2)
    smooth = np.where(valid, smooth, 0).astype(np.float32)
    Kf = np.asarray(K, dtype=np.float32)
    points = cv2.depthTo3d(smooth, Kf)
    normals = cv2.RgbdNormals_create(h, w, cv2.CV_32F, Kf, NORMALS_WINDOW_PX, 50,
                                     cv2.RgbdNormals_RGBD_NORMALS_METHOD_FALS).apply(points)
    points, normals = points[..., :3], np.nan_to_num(normals[..., :3])
    k = CREASE_HALF_BASELINE_PX
    fold = np.full((h, w), np.inf, np.float32)   # the most concave value over the two image axes
    for axis in (0, 1):
        lo, hi, mid = [slice(None)] * 2, [slice(None)] * 2, [slice(None)] * 2
        lo[axis], hi[axis], mid[axis] = slice(0, -2 * k), slice(2 * k, None), slice(k, -k)
        lo, hi, mid = tuple(lo), tuple(hi), tuple(mid)
        dp = points[hi] - points[lo]
        dist = np.sqrt(np.einsum("ijk,ijk->ij", dp, dp)) + 1e-9
        c = np.einsum("ijk,ijk->ij", normals[hi] - normals[lo], dp) / dist
        ok = valid[lo] & valid[hi] & ~jump[mid]
        fold[mid] = np.minimum(fold[mid], np.where(ok, c, np.inf))
    # The support is flat: what the statistic reaches there is noise. Keep well away from objects.
    margin = np.ones((2 * k + NORMALS_WINDOW_PX + 2,) * 2, np.uint8)
    flat_in = cv2.erode(flat.astype(np.uint8), margin).astype(bool) & np.isfinite(fold)
    threshold = CREASE_MIN
    if np.count_nonzero(flat_in) >= CREASE_MIN_FLAT_PX:
        threshold = max(CREASE_MIN, float(np.quantile(-fold[flat_in], CREASE_NOISE_QUANTILE)))
    return fold < -threshold, threshold


#: ``analyze_depth(plane=FIT_PLANE)``: fit the support plane (rather than take a given one).
FIT_PLANE = "fit"


def analyze_depth(depth_m: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray | None = None,
                  click_uv: tuple[float, float] | None = None, *, noise_coeff: float | None = None,
                  plane: SupportPlane | None | str = FIT_PLANE, edges: bool = True) -> DepthGeometry:
    """All of the above for one depth image with camera matrix K (3x3); the support is the plane
    under the object clicked at ``click_uv`` when given, else the whole image's.

    A crop of a frame already analysed passes that frame's ``noise_coeff`` and ``plane`` (in C, the
    same for any crop): both are measured best on the whole image. ``edges=False`` skips the depth
    jumps and creases (all False): a quick look at where the support and what stands on it are."""
    raw = np.asarray(depth_m, dtype=np.float32)
    raw = np.where(np.isfinite(raw) & (raw > 0), raw, 0).astype(np.float32)
    a = noise_coefficient(raw) if noise_coeff is None else float(noise_coeff)
    depth = fill_holes(raw, a)
    valid = depth > 0
    Kf = np.asarray(K, dtype=np.float32)
    points = np.where(valid[..., None], cv2.depthTo3d(depth, Kf)[..., :3], 0).astype(np.float32)
    if isinstance(plane, str):
        if plane != FIT_PLANE:
            raise ValueError(f"plane must be a SupportPlane, None or FIT_PLANE, got {plane!r}")
        z_ref = float(np.median(depth[valid])) if valid.any() else 1.0
        plane_distance = max(PLANE_MIN_DISTANCE_M, PLANE_SIGMAS * a * z_ref * z_ref)
        plane = (image_support_plane(points, valid, plane_distance, T_base_cam) if click_uv is None
                 else click_support_plane(points, valid, plane_distance, click_uv, T_base_cam))
    sigma = np.maximum(a * depth * depth, SIGMA_FLOOR_M)
    if plane is not None:
        height = np.where(valid, points @ plane.normal.astype(np.float32) + np.float32(plane.offset_m), 0)
        height = height.astype(np.float32)
        tol = np.maximum(HEIGHT_MIN_M, HEIGHT_SIGMAS * sigma)
        support, above, below = valid & (np.abs(height) < tol), valid & (height >= tol), valid & (height <= -tol)
    else:
        height = np.zeros_like(depth)
        support, above, below = np.zeros_like(valid), valid.copy(), np.zeros_like(valid)
    if edges:
        jump = depth_jumps(depth, valid, a)
        concave, crease_threshold = concave_creases(depth, valid, Kf, a, jump, support)
    else:
        jump, concave, crease_threshold = np.zeros_like(valid), np.zeros_like(valid), CREASE_MIN
    return DepthGeometry(depth_m=depth, valid=valid, points_cam=points, noise_coeff=a, plane=plane,
                         height_m=height, support=support, above=above, below=below, jump=jump, concave=concave,
                         crease_threshold=crease_threshold)
