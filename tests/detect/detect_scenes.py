"""Simulated frames for the detection tests: a world, a scene, a frame and its ground-truth ids."""
from __future__ import annotations

import numpy as np

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from services.core.frames import RGBD
from services.sim.evaluation import click_centroid as click_center, click_nearest  # noqa: F401  (the tests' clicks)
from services.sim.world import SimWorld


def capture(world: SimWorld, seed: int, objects: list[str], placement: str = "center", **reset_options
            ) -> tuple[list, RGBD, np.ndarray]:
    """Reset the world to a scene and take one frame from the home view: (object states, frame, instance ids)."""
    states = world.reset(seed, objects, placement=placement, **reset_options)
    (frame,), (ids,) = world.capture_with_ids(1)
    return states, frame, ids
