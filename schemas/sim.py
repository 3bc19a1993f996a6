"""Keys only the simulated world has: reset to a seeded scene, and ground truth for evaluation.

No service may plan with ground truth: it exists so that tests and benchmarks can measure what
the services did (masks, poses, the object's movement of sec. 8.3).
"""
from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from schemas.arrays import Array
from schemas.base import Message, Struct
from schemas.geometry import Pose

#: Most objects one scene may hold (mirrors services/sim/world.py MAX_OBJECTS).
MAX_SCENE_OBJECTS = 12


class SimReset(Message):
    """Lay out a new scene: the same seed gives the same scene."""

    schema_name = "hitl.SimReset"
    schema_version = 1

    seed: int = Field(ge=0, le=2**63 - 1)
    objects: list[str] = Field(min_length=0, max_length=MAX_SCENE_OBJECTS)
    """Library names (``python -m services.sim objects``) or user objects registered in the config."""
    placement: Literal["random", "center"] = "random"
    """random: seeded positions and yaws; center: one object at the table centre, aligned to B."""


class SimObject(Struct):
    instance_id: int = Field(ge=1)
    """The object's value in ground-truth instance masks."""
    name: str
    class_name: str
    category: str


class SimScene(Message):
    schema_name = "hitl.SimScene"
    schema_version = 1

    objects: list[SimObject]
    at_rest: bool
    """Whether every object came to rest before the reply."""


class CardMotion(Struct):
    """How far an object's localization card moved between two moments (the trial measures of sec. 8.3.1)."""

    translation_m: float = Field(ge=0)
    """Of the card's centre, in the table plane."""
    rotation_rad: float = Field(ge=0)
    """About the vertical."""
    tilt_m: float = Field(ge=0)
    """The largest rise of a corner."""


class ObjectTruth(Struct):
    instance_id: int = Field(ge=1)
    name: str
    class_name: str
    T_base_obj: Pose
    card_corners_base: Array(np.float64, (4, 3))
    """Corners of the virtual localization card under the object (sec. 8.3.1)."""
    bounds_base: Array(np.float64, (2, 3))
    """Axis-aligned bounds (lo, hi) in B."""
    motion: CardMotion | None = None
    """The card's movement since the request's ``motion_since``; None without one, or for an object
    that was not in it."""


class GroundTruthRequest(Message):
    schema_name = "hitl.GroundTruthRequest"
    schema_version = 2

    with_mask: bool = False
    """Also render the instance mask of the hand camera now."""
    motion_since: list[ObjectTruth] | None = Field(None, max_length=MAX_SCENE_OBJECTS)
    """The objects of an earlier reply: each object of this reply then says how far its card moved
    since (matched by instance id and name). The simulator computes the measure, so no client needs it."""


class GroundTruth(Message):
    schema_name = "hitl.GroundTruth"
    schema_version = 2

    stamp_s: float = Field(ge=0)
    objects: list[ObjectTruth]
    instance_ids: Array(np.int32, (None, None)) | None = None
    """(H, W) per pixel of the hand camera: 0 table or background, -1 the robot, k object k."""
    T_base_cam: Pose | None = None
    """The camera pose of ``instance_ids``."""
