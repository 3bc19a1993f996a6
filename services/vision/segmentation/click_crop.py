"""The learned segmenter's view of a click: a square crop of fixed physical width around it.

The crop is ``width_m`` wide at the depth under the click, whatever the camera distance and the
frame's resolution, and resampled to ``size_px`` square; so an object looks the same size to the
network in a 320x240 frame from 1 m and in a 1280x720 frame from 0.3 m. The network's input
channels (:func:`network_input`):

0-2  colour, standardised per crop (mean removed per channel, divided by the crop's spread):
     white balance and exposure differ between renders and real cameras, relative colour does not;
3    depth relative to the click's depth, in units of ``depth_scale_m``, clipped; 0 where invalid;
4    depth valid (1) or a hole (0);
5-7  surface normal in the camera frame C (x right, y down, z forward) from depth gradients,
     0 where a neighbour is a hole;
8    a Gaussian at the click (the crop's centre): where the user pointed.

Training (``train.py``) and the backend (``learned.py``) both cut with :func:`cut_crop` and build
the input with :func:`network_input`, so what the network learnt from is what it is shown.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Input channels of :func:`network_input`.
INPUT_CHANNELS = 9


@dataclass(frozen=True)
class CropParams:
    """How a click becomes the network's input."""

    width_m: float = 0.24
    """[choice] Physical width of the crop at the click's depth: a mug (0.1 m) is a third of it and
    33 crop pixels across, so its boundary is resolved; a larger object (a 0.21 m box, a drill)
    reaches the border and the backend widens the crop (``LearnedConfig.widen_factor``). With
    0.32 m, objects in the generated scenes covered a median 3 % of the crop (14 pixels across)."""
    size_px: int = 80
    """[choice] Side of the resampled crop: 3 mm a pixel at 0.24 m, a 16 mm marker is 5 pixels
    wide; 96 would cost 1.45x the training time, which on 2 busy CPU cores buys fewer samples."""
    depth_scale_m: float = 0.10
    """[choice] Relative depth is given in units of 10 cm (household objects are 2 to 25 cm tall)."""
    depth_clip: float = 3.0
    """[choice] ... clipped at +-3 units (30 cm): anything farther is 'background' to the network."""
    click_sigma_px: float = 3.0
    """[choice] Standard deviation of the click's Gaussian, in crop pixels (about 1 cm)."""
    depth_window_px: tuple[int, ...] = (2, 5, 12)
    """[choice] Half-widths (frame pixels) of the windows whose median depth is the click's depth,
    tried in turn: a hole right at the click is common (edges, dark or shiny parts)."""

    def __post_init__(self) -> None:
        if not 0.02 <= self.width_m <= 3.0:
            raise ValueError(f"width_m must be in [0.02, 3] m, got {self.width_m!r}")
        if not isinstance(self.size_px, int) or not 16 <= self.size_px <= 512 or self.size_px % 16:
            raise ValueError(f"size_px must be a multiple of 16 in [16, 512] (the network halves it 4 times), "
                             f"got {self.size_px!r}")
        if self.depth_scale_m <= 0 or self.depth_clip <= 0 or self.click_sigma_px <= 0:
            raise ValueError("depth_scale_m, depth_clip and click_sigma_px must be > 0, got "
                             f"{self.depth_scale_m!r}, {self.depth_clip!r}, {self.click_sigma_px!r}")
        if not self.depth_window_px or any(int(r) != r or r < 0 for r in self.depth_window_px):
            raise ValueError(f"depth_window_px must be non-empty integers >= 0, got {self.depth_window_px!r}")


@dataclass(frozen=True)
class CropWindow:
    """Where a crop lies in the frame: frame pixels [u0, u0 + width_px) x [v0, v0 + height_px)
    (they may reach beyond the image), and the depth (m) it was sized at."""

    u0: int
    v0: int
    width_px: int
    height_px: int
    depth_m: float
    frame_hw: tuple[int, int]

    def pitch_m(self, size_px: int, fx_px: float) -> float:
        """Metres a crop pixel spans (horizontally) at the click's depth."""
        return self.depth_m * self.width_px / (size_px * fx_px)


def click_depth(depth_m: np.ndarray, pixel_uv: tuple[float, float], params: CropParams) -> float | None:
    """The depth (m) at the click: the median of the valid readings in the smallest window of
    ``params.depth_window_px`` that has any; None when all are holes."""
    h, w = depth_m.shape
    u, v = int(round(pixel_uv[0])), int(round(pixel_uv[1]))
    for r in params.depth_window_px:
        window = depth_m[max(v - r, 0):v + r + 1, max(u - r, 0):u + r + 1]
        valid = window[window > 0]
        if valid.size:
            return float(np.median(valid))
    return None


def crop_window(frame_hw: tuple[int, int], fx_px: float, fy_px: float, pixel_uv: tuple[float, float],
                depth_m: float, width_m: float) -> CropWindow:
    """The window ``width_m`` wide (at ``depth_m``) centred on the click."""
    if not np.isfinite(depth_m) or depth_m <= 0:
        raise ValueError(f"depth_m must be a positive number, got {depth_m!r}")
    w_px = max(int(round(fx_px * width_m / depth_m)), 4)
    h_px = max(int(round(fy_px * width_m / depth_m)), 4)
    u0 = int(round(pixel_uv[0] + 0.5 - w_px / 2))
    v0 = int(round(pixel_uv[1] + 0.5 - h_px / 2))
    return CropWindow(u0, v0, w_px, h_px, float(depth_m), (int(frame_hw[0]), int(frame_hw[1])))


@dataclass(frozen=True)
class _Resampling:
    """How a window is resampled: the part inside the image (its origin on the window's grid of r x r
    blocks, r = 2^levels), the halvings, and the warp from crop pixels to the halved part's pixels."""

    rows: slice
    cols: slice
    levels: int
    matrix: np.ndarray
    size_px: int

    @property
    def empty(self) -> bool:
        return self.rows.stop <= self.rows.start or self.cols.stop <= self.cols.start


def _resampling(win: CropWindow, size_px: int) -> _Resampling:
    """Shrinking by a factor f: halvings (Gaussian pyramid, no aliasing of texture) while f >= 2,
    then one bilinear warp that maps crop pixel centres exactly onto the window (so that
    :func:`paste_back` lands on the same pixels)."""
    h, w = win.frame_hw
    fx, fy = win.width_px / size_px, win.height_px / size_px
    levels = max(int(np.floor(np.log2(max(min(fx, fy), 1.0)))), 0)
    r = 2 ** levels
    a0 = win.u0 + -(-(max(win.u0, 0) - win.u0) // r) * r
    b0 = win.v0 + -(-(max(win.v0, 0) - win.v0) // r) * r
    a1 = a0 + max(min(win.u0 + win.width_px, w) - a0, 0) // r * r
    b1 = b0 + max(min(win.v0 + win.height_px, h) - b0, 0) // r * r
    # crop pixel x -> window coordinate X = (x + 0.5) fx - 0.5 -> halved pixel (X - (a0 - u0)) / r
    # (pyrDown centres halved pixel i on source pixel 2i)
    m = np.array([[fx / r, 0.0, (0.5 * fx - 0.5 - (a0 - win.u0)) / r],
                  [0.0, fy / r, (0.5 * fy - 0.5 - (b0 - win.v0)) / r]])
    return _Resampling(slice(b0, b1), slice(a0, a1), levels, m, size_px)


def _warp(roi: np.ndarray, plan: _Resampling) -> np.ndarray:
    """The part of an image inside the window (``image[plan.rows, plan.cols]``) resampled to the crop."""
    shape = (plan.size_px, plan.size_px) + roi.shape[2:]
    if plan.empty:
        return np.zeros(shape, roi.dtype)
    for _ in range(plan.levels):
        roi = cv2.pyrDown(roi)
    out = cv2.warpAffine(roi, plan.matrix, (plan.size_px, plan.size_px),
                         flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.reshape(shape)


def cut_crop(color_rgb: np.ndarray, depth_m: np.ndarray, win: CropWindow, size_px: int,
             mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The window resampled to ``size_px`` square (zero beyond the image): colour (uint8), depth
    (float32, 0 = hole) and, when given, the share of each crop pixel that the (H, W) bool ``mask``
    covers (float32).

    Depth is averaged over the valid readings a crop pixel covers (holes do not pull it to 0); a
    crop pixel is a hole when fewer than half its readings are valid.
    """
    plan = _resampling(win, size_px)
    rows, cols = plan.rows, plan.cols
    color = _warp(np.ascontiguousarray(color_rgb[rows, cols]), plan)
    d = depth_m[rows, cols].astype(np.float32)
    valid = (d > 0).astype(np.float32)
    stacked = _warp(np.dstack([d * valid, valid]), plan)
    share = stacked[..., 1]
    depth = np.where(share > 0.5, stacked[..., 0] / np.maximum(share, 1e-6), 0.0).astype(np.float32)
    cut_mask = None if mask is None else _warp(mask[rows, cols].astype(np.float32), plan)
    return color, depth, cut_mask


def paste_back(prob_crop: np.ndarray, win: CropWindow) -> np.ndarray:
    """A crop-sized probability map resampled onto the frame: (H, W) float32, 0 outside the window."""
    h, w = win.frame_hw
    out = np.zeros((h, w), np.float32)
    a0, a1 = max(win.u0, 0), min(win.u0 + win.width_px, w)
    b0, b1 = max(win.v0, 0), min(win.v0 + win.height_px, h)
    if a0 >= a1 or b0 >= b1:
        return out
    s = prob_crop.shape[0]
    # frame pixel U -> crop coordinate x = (U - u0 + 0.5) s / width - 0.5 (the inverse of _sample's map)
    gx, gy = s / win.width_px, s / win.height_px
    m = np.array([[gx, 0.0, (a0 - win.u0 + 0.5) * gx - 0.5], [0.0, gy, (b0 - win.v0 + 0.5) * gy - 0.5]])
    out[b0:b1, a0:a1] = cv2.warpAffine(prob_crop.astype(np.float32), m, (a1 - a0, b1 - b0),
                                       flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                       borderMode=cv2.BORDER_REPLICATE)
    return out


def network_input(color: np.ndarray, depth: np.ndarray, win: CropWindow, fx_px: float,
                  params: CropParams) -> np.ndarray:
    """The (INPUT_CHANNELS, S, S) float32 input of one crop (see the module's docstring)."""
    s = params.size_px
    rgb = color.astype(np.float32) / 255.0
    rgb = (rgb - rgb.reshape(-1, 3).mean(axis=0)) / (rgb.std() + 0.05)
    valid = depth > 0
    rel = np.where(valid, np.clip((depth - win.depth_m) / params.depth_scale_m, -params.depth_clip,
                                  params.depth_clip), 0.0)
    # Normals from central differences, each pixel's lateral pitch scaled by its own depth.
    pitch = win.pitch_m(s, fx_px) * np.where(valid, depth, win.depth_m) / win.depth_m
    dzdx = np.zeros_like(depth)
    dzdy = np.zeros_like(depth)
    dzdx[:, 1:-1] = (depth[:, 2:] - depth[:, :-2]) / (2 * pitch[:, 1:-1])
    dzdy[1:-1, :] = (depth[2:, :] - depth[:-2, :]) / (2 * pitch[1:-1, :])
    ok = valid.copy()
    ok[:, 1:-1] &= valid[:, 2:] & valid[:, :-2]
    ok[1:-1, :] &= valid[2:, :] & valid[:-2, :]
    ok[:, [0, -1]] = False
    ok[[0, -1], :] = False
    n = np.stack([dzdx, dzdy, -np.ones_like(depth)])        # facing the camera: n_z < 0 in C
    n /= np.linalg.norm(n, axis=0, keepdims=True)
    n *= ok
    yy, xx = np.mgrid[0:s, 0:s].astype(np.float32)
    c = (s - 1) / 2.0
    click = np.exp(-((xx - c) ** 2 + (yy - c) ** 2) / (2 * params.click_sigma_px ** 2))
    return np.concatenate([rgb.transpose(2, 0, 1), rel[None], valid[None].astype(np.float32), n,
                           click[None]]).astype(np.float32)
