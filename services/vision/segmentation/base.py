"""What every segmentation backend produces, and the interface a backend implements.

A backend takes one :class:`~services.core.frames.RGBD` and returns the object instances it
sees, each with a mask, a class name and a confidence (sec. 4.2: "the name, the recognition
confidence score, and the segmentation mask of all recognized objects"). The user-point filter,
the graspable-object list and the burst voting (``services/vision/selection.py``) work on these
instances whatever the backend: the model-free default here, or a learned segmenter on the GPU box.

Pixel conventions: ``mask`` is (H, W) bool in the frame's image; ``bbox_px`` is
``(u0, v0, u1, v1)`` in absolute pixels, u = column, v = row, with u0, v0 inclusive and u1, v1
exclusive, so ``mask[v0:v1, u0:u1]`` holds the whole object.
"""
from __future__ import annotations

import abc
import importlib
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from services.core.frames import RGBD


@dataclass(frozen=True, eq=False)
class Instance:
    """One object seen in a frame."""

    mask: np.ndarray                  # (H, W) bool
    class_name: str
    confidence: float                 # in [0, 1]: how sure the backend is of class_name
    bbox_px: tuple[int, int, int, int]  # (u0, v0, u1, v1), u1 and v1 exclusive
    class_scores: Mapping[str, float] = field(default_factory=dict)
    """Every class the backend considered, with its score (the winner's is ``confidence``)."""

    def __post_init__(self) -> None:
        if self.mask.ndim != 2 or self.mask.dtype != np.bool_:
            raise ValueError(f"mask must be a (H, W) bool array, got {self.mask.dtype} {self.mask.shape}")
        if not 0.0 <= self.confidence <= 1.0:
            raise ValueError(f"confidence must be in [0, 1], got {self.confidence}")

    @property
    def area_px(self) -> int:
        return int(np.count_nonzero(self.mask))

    @classmethod
    def from_mask(cls, mask: np.ndarray, class_name: str, confidence: float,
                  class_scores: Mapping[str, float] | None = None) -> "Instance":
        """An instance whose bounding box is that of ``mask`` (which must not be empty)."""
        mask = np.asarray(mask, dtype=bool)
        return cls(mask=mask, class_name=class_name, confidence=float(confidence), bbox_px=bbox_of(mask),
                   class_scores=dict(class_scores or {}))


def bbox_of(mask: np.ndarray) -> tuple[int, int, int, int]:
    """(u0, v0, u1, v1) of the True pixels of ``mask``, u1 and v1 exclusive."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        raise ValueError("an empty mask has no bounding box")
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


class WeightsError(RuntimeError):
    """A learned backend's weights file is missing, unreadable, or does not fit its network (here, so
    that callers can catch it without importing the backend's packages)."""


class Segmenter(abc.ABC):
    """A segmentation backend: one frame in, the instances it sees out.

    ``classes`` names every class it can answer, so that a graspable-object list can be checked
    against it before anything runs.
    """

    name: str = ""
    classes: tuple[str, ...] = ()

    @abc.abstractmethod
    def segment(self, frame: RGBD) -> list[Instance]:
        """Every object instance in ``frame``, masks in its image. Masks of one call do not overlap."""

    def segment_at(self, frame: RGBD, pixel_uv: tuple[float, float]) -> list[Instance]:
        """The instances to choose from when the user selected ``pixel_uv`` (u = column, v = row).

        The user-point filter (``selection.py``) still picks among them, so a backend may return
        every instance (the default: ``segment``) or only those near the pixel. A click-prompted
        backend segments just the clicked object; the model-free one fits the support under it.
        """
        return self.segment(frame)


#: Backends by name, as ``module:Class``; imported only when asked for, so a machine without a
#: learned backend's packages (torch weights, CUDA) still runs the model-free default.
BACKENDS: dict[str, str] = {
    "model_free": "services.vision.segmentation.model_free:ModelFreeSegmenter",
    "learned": "services.vision.segmentation.learned:LearnedSegmenter",
    "hybrid": "services.vision.segmentation.hybrid:HybridSegmenter",
}
DEFAULT_BACKEND = "hybrid"


def register_backend(name: str, target: str) -> None:
    """Make ``make_segmenter(name)`` build ``target`` (``"package.module:Class"``)."""
    if ":" not in target:
        raise ValueError(f"backend target must be 'package.module:Class', got {target!r}")
    BACKENDS[name] = target


def make_segmenter(name: str = DEFAULT_BACKEND, **kwargs) -> Segmenter:
    """Build the backend ``name`` with keyword arguments for its constructor."""
    try:
        target = BACKENDS[name]
    except KeyError:
        raise ValueError(f"unknown segmentation backend {name!r}; known: {', '.join(sorted(BACKENDS))}") from None
    module_name, _, class_name = target.partition(":")
    backend = getattr(importlib.import_module(module_name), class_name)(**kwargs)
    if not isinstance(backend, Segmenter):
        raise TypeError(f"{target} is not a Segmenter")
    return backend
