"""The ``hybrid`` backend: the model-free masks, checked at the click against the learned network's.

The two backends fail in different ways. Geometry and colour (``model_free``) merge objects that
touch without a depth jump or a colour edge between them (a jar behind a box, a marker against a
container); the network (``learned``) draws looser boundaries and spills onto neighbours, but it
sees one object where geometry sees a merged blob, and it finds objects that geometry finds
nothing at. At a click (``segment_at``):

1. both backends segment; ``model_free``'s instance under the click is the candidate;
2. merged: when the candidate is more than ``merged_area_ratio`` times the network's mask (widened
   by ``widen_fraction`` of the image width: its boundary is coarser) and holds at least
   ``inside_fraction`` of it, the candidate is cut to the widened network mask, keeping the piece
   under the click (its shape class stays: naming it anew needs the geometry's internals);
3. missed: when geometry has no instance within the user-point radius and the network found one,
   that one is returned (its pixels not already in another instance), named ``object``.

Otherwise the model-free instances stand as they are. Class names are the model-free shape
classes, so the graspable-object list and the voting see the same names whichever backend runs.
``segment`` (no click: the known-object search) is the model-free one's.

The thresholds were chosen on 40 held-back generated scenes and 24 of our renders at 640x480
(`bench/vision.py`'s sets) and judged on the rest of `make bench-vision` (README, issue 12).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from services.core.frames import RGBD
from services.vision.segmentation.base import Instance, Segmenter
from services.vision.segmentation.model_free import ModelFreeConfig, ModelFreeSegmenter
from services.vision.segmentation.shape_classes import OBJECT
from services.vision.selection import USER_POINT_RADIUS_PX, select_at_pixel

if TYPE_CHECKING:                       # torch is imported when a hybrid is built, not with its settings
    from services.vision.segmentation.learned import LearnedConfig


@dataclass(frozen=True)
class HybridConfig:
    """When the network's mask overrides the model-free one (see the module docstring)."""

    merged_area_ratio: float = 1.5
    """[choice] The candidate covers more than this many times the widened network mask: a merge.
    Chosen among 1.2, 1.5, 2 and 3 (1.2-1.5 did best, 2-3 missed merges of two similar objects)."""
    inside_fraction: float = 0.9
    """[choice] ... and at least this share of the network's mask lies inside it: the network saw a
    part of the candidate, not another object. Chosen among 0.8, 0.9 and 0.95."""
    widen_fraction: float = 0.01
    """[choice] The network's mask is widened by this share of the image width (6 px at 640x480)
    before the cut: its boundary comes from an 80 px crop, a network pixel is 3-4 image pixels at
    0.5 m, and a cut right on it would shave the object's rim. Among 0, 3, 6 and 10 px, 6 to 10 did best."""

    def __post_init__(self) -> None:
        if not self.merged_area_ratio > 1.0:
            raise ValueError(f"merged_area_ratio must be > 1, got {self.merged_area_ratio!r}")
        for name in ("inside_fraction", "widen_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")


class HybridSegmenter(Segmenter):
    """Model-free instances, a merge cut or a miss filled by the learned network at the click."""

    name = "hybrid"
    classes = ModelFreeSegmenter.classes

    def __init__(self, *, config: HybridConfig = HybridConfig(), model_free: ModelFreeConfig = ModelFreeConfig(),
                 learned: "LearnedConfig | None" = None, radius_px: float = USER_POINT_RADIUS_PX,
                 geometry: Segmenter | None = None, network: Segmenter | None = None) -> None:
        """``geometry`` and ``network``: other backends in the two roles (default: the model-free one
        with ``model_free``, the learned one with ``learned``)."""
        from services.vision.segmentation.learned import LearnedSegmenter

        self.config = config
        self.geometry = geometry or ModelFreeSegmenter(config=model_free)
        self.network = network or LearnedSegmenter(learned)
        self.radius_px = radius_px

    def segment(self, frame: RGBD) -> list[Instance]:
        return self.geometry.segment(frame)

    def segment_at(self, frame: RGBD, pixel_uv: tuple[float, float]) -> list[Instance]:
        found = self.geometry.segment_at(frame, pixel_uv)
        u, v = (int(np.clip(round(c), 0, n - 1)) for c, n in zip(pixel_uv, frame.shape[::-1]))
        under = next((i for i, inst in enumerate(found) if inst.mask[v, u]), None)
        if under is None and select_at_pixel(found, pixel_uv, self.radius_px) is not None:
            return found                              # geometry has an instance near the click: no miss to fill
        seen = select_at_pixel(self.network.segment_at(frame, pixel_uv), pixel_uv, self.radius_px)
        if seen is None:
            return found
        net = seen.mask
        if under is None:
            free = net & ~np.any([inst.mask for inst in found], axis=0) if found else net
            if not free[v, u]:
                return found
            return found + [Instance.from_mask(_piece_at(free, u, v), OBJECT, seen.confidence,
                                               {OBJECT: seen.confidence})]
        candidate = found[under]
        r = round(self.config.widen_fraction * frame.shape[1])
        widened = cv2.dilate(net.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2)) > 0 \
            if r else net
        merged = (candidate.area_px > self.config.merged_area_ratio * np.count_nonzero(widened)
                  and np.count_nonzero(net & candidate.mask) >= self.config.inside_fraction * np.count_nonzero(net))
        inside = candidate.mask & widened
        if not (merged and inside[v, u]):   # no merge, or the network's object lies beside the click
            return found
        cut = _piece_at(inside, u, v)
        return found[:under] + [Instance.from_mask(cut, candidate.class_name, candidate.confidence,
                                                   candidate.class_scores)] + found[under + 1:]


def _piece_at(mask: np.ndarray, u: int, v: int) -> np.ndarray:
    """The 8-connected piece of ``mask`` that holds pixel (u, v) (which must be in it)."""
    _, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    return labels == labels[v, u]
