"""Scoring a segmentation against labelled instances: where a user clicks, and how well the mask fits.

* Labels: an image of instance ids, 0 = background (:func:`read_labels`, :func:`write_labels`):
  an 8- or 16-bit single-channel PNG, or a colour PNG whose distinct colours are the instances
  (black = background), the same size as the frame. A recording (``replay.py``) keeps frame
  NNNNNN's as ``labels/NNNNNN.png`` (:func:`labels_path`), as ``python -m services.sim capture``
  writes them.
* :func:`interior_point`: the pixel of a mask farthest from its boundary (a distance transform),
  so a click never falls on an edge, even on a ring or a banana whose centroid lies outside;
  :func:`click_points` clicks every instance of a label image that way.
* :func:`iou` and :func:`clicked_ious`: run the user-point selection (sec. 4.2) at those pixels
  on one frame's instances and score the selected masks.

Any backend's instances, any recording's labels (the simulator's ground truth, or a user's); used
by ``python -m services.vision evaluate``, the sim's evaluation and the benchmarks.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import cv2
import numpy as np

from services.vision.replay import FRAME_NAME
from services.vision.segmentation.base import Instance
from services.vision.selection import USER_POINT_RADIUS_PX, select_at_pixel

#: An instance is clicked when at least this many of its pixels are visible (0.5 % of a 640x480
#: image) [choice]: a user does not point at a sliver peeking out from behind another object.
MIN_CLICKABLE_PX = 1500
#: The largest instance id a label PNG can hold (16 bits).
MAX_LABEL_ID = int(np.iinfo(np.uint16).max)
#: The folder of a recording that holds the label images, one per labelled frame.
LABELS_DIR = "labels"


class LabelsError(ValueError):
    """A label image that is missing, unreadable, of the wrong kind or size; the message names the file."""


@dataclass(frozen=True)
class Labels:
    """Instance ids of one frame, and for a colour label image the colour (R, G, B) of each id."""

    ids: np.ndarray                                   # (H, W) int32, 0 = background
    colors_rgb: dict[int, tuple[int, int, int]]       # empty for an id image

    def areas_px(self) -> dict[int, int]:
        """Instance id -> its number of pixels, for every id > 0 present."""
        counts = np.bincount(self.ids.ravel())
        return {int(k): int(counts[k]) for k in np.flatnonzero(counts) if k > 0}


def labels_path(recording: str | Path, number: int) -> Path:
    """Where recording folder ``recording`` keeps the labels of frame ``number``."""
    return Path(recording) / LABELS_DIR / f"{number:06d}.png"


def clear_labels(recording: str | Path) -> None:
    """Remove the label images of a recording folder (before its frames are replaced)."""
    for old in (Path(recording) / LABELS_DIR).glob("*.png"):
        if FRAME_NAME.match(old.name):
            old.unlink()


def read_labels(path: str | Path, shape_hw: tuple[int, int] | None = None) -> Labels:
    """The instance labels in the PNG at ``path``, checked against the frame size ``shape_hw``."""
    path = Path(path)
    if not path.is_file():
        raise LabelsError(f"{path}: missing (a label image is a PNG of instance ids, 0 = background)")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise LabelsError(f"{path}: not a readable PNG")
    channels = 1 if img.ndim == 2 else img.shape[2]
    if img.dtype not in (np.uint8, np.uint16) or channels not in (1, 3, 4):
        raise LabelsError(f"{path}: expected an 8- or 16-bit PNG with 1 channel (instance ids) or 3-4 "
                          f"(colours), got {img.dtype.itemsize * 8}-bit with {channels} channel(s)")
    if shape_hw is not None and img.shape[:2] != tuple(shape_hw):
        raise LabelsError(f"{path}: {img.shape[1]}x{img.shape[0]} pixels, but the frame is "
                          f"{shape_hw[1]}x{shape_hw[0]}")
    if channels == 1:
        return Labels(ids=img.astype(np.int32), colors_rgb={})
    # Colour labels (alpha, if any, ignored): each distinct non-black colour is an instance, numbered
    # 1.. in the order of its packed 0xRRGGBB value, so the same image always gives the same ids.
    rgb = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB).astype(np.int64)
    packed = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
    colours, inverse = np.unique(packed, return_inverse=True)
    inverse = inverse.reshape(packed.shape)
    offset = 1 if colours[0] != 0 else 0              # black, if present, is colours[0] -> id 0
    ids = (inverse + offset).astype(np.int32)
    colors = {i + offset: (int(c >> 16), int((c >> 8) & 255), int(c & 255))
              for i, c in enumerate(colours) if c != 0}
    return Labels(ids=ids, colors_rgb=colors)


def write_labels(path: str | Path, instance_ids: np.ndarray) -> Path:
    """Write instance ids as a 16-bit PNG (ids below 0, such as the sim's robot, become background)."""
    path = Path(path)
    ids = np.asarray(instance_ids)
    if ids.ndim != 2:
        raise ValueError(f"instance_ids must be (H, W), got shape {ids.shape}")
    if ids.size and ids.max() > MAX_LABEL_ID:
        raise ValueError(f"instance id {ids.max()} exceeds what a 16-bit PNG holds ({MAX_LABEL_ID})")
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.clip(ids, 0, None).astype(np.uint16)):
        raise OSError(f"{path}: could not be written")
    return path


def interior_point(mask: np.ndarray) -> tuple[int, int]:
    """(u, v): the pixel of ``mask`` farthest from its boundary (the first such pixel on ties)."""
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        raise ValueError("an empty mask has no interior point")
    # Padded so that the image border counts as boundary too: an object cut by the frame edge is
    # clicked inside what is visible, not on the edge. (Elsewhere the padding changes nothing.)
    inside = cv2.distanceTransform(np.pad(mask, 1).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_5)[1:-1, 1:-1]
    v, u = np.unravel_index(int(np.argmax(inside)), inside.shape)
    return int(u), int(v)


def click_points(instance_ids: np.ndarray, min_px: int = MIN_CLICKABLE_PX) -> dict[int, tuple[int, int]]:
    """Instance id -> (u, v): the interior point of every instance (ids > 0) of at least ``min_px`` pixels."""
    instance_ids = np.asarray(instance_ids)
    out = {}
    for k in np.unique(instance_ids):
        if k <= 0:
            continue
        mask = instance_ids == k
        if np.count_nonzero(mask) >= min_px:
            out[int(k)] = interior_point(mask)
    return out


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (0 when both are empty)."""
    union = np.count_nonzero(a | b)
    return np.count_nonzero(a & b) / union if union else 0.0


@dataclass(frozen=True)
class ClickResult:
    object_id: int
    pixel_uv: tuple[int, int]
    iou: float
    class_name: str          # of the selected instance ("" when none was selected)
    confidence: float


def clicked_ious(instances: Sequence[Instance] | Callable[[tuple[int, int]], Sequence[Instance]],
                 instance_ids: np.ndarray, radius_px: float | None = None,
                 min_px: int = MIN_CLICKABLE_PX) -> list[ClickResult]:
    """Click every labelled instance; IoU of the instance the user-point filter selects (0 if none).

    ``instances`` is one frame's instances, or a function of the clicked pixel (u, v) giving the
    instances to choose from there (``Segmenter.segment_at``: a click-prompted backend segments
    only what was clicked)."""
    radius = USER_POINT_RADIUS_PX if radius_px is None else radius_px
    instances_at = instances if callable(instances) else (lambda _uv: instances)
    out = []
    for k, (u, v) in click_points(instance_ids, min_px).items():
        chosen = select_at_pixel(instances_at((u, v)), (u, v), radius)
        score = iou(chosen.mask, instance_ids == k) if chosen is not None else 0.0
        out.append(ClickResult(k, (u, v), score, chosen.class_name if chosen else "",
                               chosen.confidence if chosen else 0.0))
    return out
