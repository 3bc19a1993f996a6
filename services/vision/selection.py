"""The output filters and the burst voting of sec. 4.2, for any segmentation backend.

1. *Graspable-object list*: instances whose class is not on the list are removed ("ungraspable
   objects, such as the dining table and chair, are removed from the raw recognition output").
2. *User point*: "the pixel location selected by the user ... is used to find the closest graspable
   object within a preset radius": the instance whose mask comes nearest to the pixel (0 when the
   pixel is on it), if within :data:`USER_POINT_RADIUS_PX`; ties go to the higher confidence.
3. *Batch input and result voting*: over a burst of :data:`VOTING_FRAMES` frames, each frame's
   selected instance gives its class ``BASE_VOTES x confidence`` votes; a frame with no selected
   instance gives :data:`BASE_VOTES` to :data:`UNKNOWN`; votes of one class add up and the class
   with the most votes wins ("sports ball with 220/500 votes").

The voted mask is the mask of the winning class's most confident frame (ties: the earliest): a
real mask from one frame, so its pixels line up with that frame's depth for the point cloud and
the PPF crop downstream, and the frame index travels with it. A per-pixel majority over frames
would blend frames the camera may have moved between.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import cv2
import numpy as np

from schemas.vision import VOTING_FRAMES
from services.vision.segmentation.base import Instance

#: Votes of one frame's recognition result before its confidence scales them (sec. 4.2: 100).
BASE_VOTES = 100.0
#: What a frame without a selected object votes for (sec. 4.2: "100 votes to unknown object").
UNKNOWN = "unknown"
#: The "preset radius" of sec. 4.2 (the dissertation gives no number): 25 px is about 1.6 cm on a
#: table 0.4 m from the D435 (615 px focal length), or a fingertip's miss on a 10-inch touch screen
#: showing the 640x480 image full width; a click farther from every object selects nothing.
USER_POINT_RADIUS_PX = 25.0
#: The graspable-object list these functions default to: every class of the model-free backend (it
#: reports the support as background, never as an instance, so it has no "dining table" to remove).
#: The CLI and the vision service default to the chosen backend's own classes (``Segmenter.classes``)
#: instead; the list is configurable wherever it is used.
DEFAULT_GRASPABLE = ("flat", "box", "cylinder", "cup", "bowl", "ring", "ball", "elongated", "curved", "object")

__all__ = ["BASE_VOTES", "DEFAULT_GRASPABLE", "UNKNOWN", "USER_POINT_RADIUS_PX", "VOTING_FRAMES", "Vote",
           "filter_graspable", "select_at_pixel", "vote", "select_and_vote"]


def filter_graspable(instances: Iterable[Instance], graspable: Iterable[str] = DEFAULT_GRASPABLE) -> list[Instance]:
    """The instances whose class is on the graspable-object list."""
    allowed = set(graspable)
    return [i for i in instances if i.class_name in allowed]


def distance_to_mask_px(mask: np.ndarray, pixel_uv: tuple[float, float]) -> float:
    """Distance in pixels from (u, v) to the nearest pixel of ``mask`` (0 on it, inf if empty)."""
    h, w = mask.shape
    u, v = int(round(pixel_uv[0])), int(round(pixel_uv[1]))
    if 0 <= u < w and 0 <= v < h and mask[v, u]:
        return 0.0
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return float("inf")
    return float(np.sqrt(np.min((xs - pixel_uv[0]) ** 2 + (ys - pixel_uv[1]) ** 2)))


def select_at_pixel(instances: Sequence[Instance], pixel_uv: tuple[float, float],
                    radius_px: float = USER_POINT_RADIUS_PX) -> Instance | None:
    """The instance closest to the user's pixel within ``radius_px`` (sec. 4.2), or None."""
    if radius_px < 0 or not np.isfinite(radius_px):
        raise ValueError(f"radius_px must be a finite number >= 0, got {radius_px}")
    best, best_key = None, None
    for inst in instances:
        d = _distance_within(inst.mask, pixel_uv, radius_px)
        if d is None:
            continue
        key = (d, -inst.confidence)
        if best_key is None or key < best_key:
            best, best_key = inst, key
    return best


def _distance_within(mask: np.ndarray, pixel_uv: tuple[float, float], radius_px: float) -> float | None:
    """Distance from the pixel to the mask if at most ``radius_px``, looked up in a window around it."""
    h, w = mask.shape
    u, v = float(pixel_uv[0]), float(pixel_uv[1])
    r = int(np.ceil(radius_px)) + 1
    u0, u1 = max(int(np.floor(u)) - r, 0), min(int(np.ceil(u)) + r + 1, w)
    v0, v1 = max(int(np.floor(v)) - r, 0), min(int(np.ceil(v)) + r + 1, h)
    if u0 >= u1 or v0 >= v1:
        return None
    window = mask[v0:v1, u0:u1]
    if not window.any():
        return None
    # Distance of every window pixel to the nearest mask pixel, read at the clicked pixel.
    dist = cv2.distanceTransform((~window).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    ui, vi = int(round(u)) - u0, int(round(v)) - v0
    if 0 <= ui < window.shape[1] and 0 <= vi < window.shape[0]:
        d = float(dist[vi, ui])
    else:                                      # the click lies off the image: measure to the mask directly
        d = distance_to_mask_px(window, (u - u0, v - v0))
    return d if d <= radius_px else None


@dataclass(frozen=True)
class Vote:
    """The result of voting over a burst (sec. 4.2)."""

    class_name: str                      # the winner, or UNKNOWN
    votes: dict[str, float]              # class -> votes, every class any frame voted for
    total_votes: float                   # BASE_VOTES x number of frames
    mask: np.ndarray | None              # the voted mask (None when UNKNOWN won)
    frame_index: int | None              # which frame of the burst the mask comes from
    instance: Instance | None            # that frame's selected instance

    @property
    def found(self) -> bool:
        return self.class_name != UNKNOWN

    @property
    def share(self) -> float:
        """The winner's votes over all votes cast (220/500 = 0.44 in the dissertation's example)."""
        return self.votes.get(self.class_name, 0.0) / self.total_votes if self.total_votes else 0.0


def vote(selected: Sequence[Instance | None], base_votes: float = BASE_VOTES) -> Vote:
    """Vote over the per-frame results (each frame's selected instance, or None for no result)."""
    if len(selected) == 0:
        raise ValueError("voting needs at least one frame")
    votes: dict[str, float] = {}
    for inst in selected:
        name, weight = (UNKNOWN, base_votes) if inst is None else (inst.class_name, base_votes * inst.confidence)
        votes[name] = votes.get(name, 0.0) + weight
    # Most votes wins; a tie goes to the class voted first in the burst (dict order), never by chance.
    winner = max(votes, key=votes.get)
    best_index, best = None, None
    for i, inst in enumerate(selected):
        if inst is not None and inst.class_name == winner and (best is None or inst.confidence > best.confidence):
            best_index, best = i, inst
    return Vote(class_name=winner, votes=votes, total_votes=base_votes * len(selected),
                mask=None if best is None else best.mask, frame_index=best_index, instance=best)


def select_and_vote(per_frame: Sequence[Sequence[Instance]], pixel_uv: tuple[float, float],
                    graspable: Iterable[str] = DEFAULT_GRASPABLE, radius_px: float = USER_POINT_RADIUS_PX,
                    base_votes: float = BASE_VOTES) -> Vote:
    """Sec. 4.2 end to end on a burst: per frame, the graspable filter and the user point; then the vote."""
    allowed = tuple(graspable)
    chosen = [select_at_pixel(filter_graspable(instances, allowed), pixel_uv, radius_px) for instances in per_frame]
    return vote(chosen, base_votes)
