"""Small training-data scenes in the generator's data contract, rendered with the simulator on main.

The learned segmenter's tests train one step on these and score the shipped weights on them; the
real training data comes from ``python -m services.sim generate`` (the same contract, randomised far
more widely). ``python -m tests.vision.learned_scenes OUT N [SEED]`` writes N scenes to OUT.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from services.sim.evaluation import look_at, touching_scene
from services.sim.objects import LIBRARY
from services.sim.world import SimWorld

#: Pixels within this height (m) of the table top count as support.
SUPPORT_HEIGHT_M = 0.004


def render_scene(world: SimWorld, seed: int) -> dict:
    """One random scene (2-6 touching library objects, a random view) as the contract's arrays."""
    rng = np.random.default_rng(seed)
    names = list(rng.choice(sorted(LIBRARY), size=int(rng.integers(2, 7)), replace=False))
    gt = touching_scene(world, seed, names)
    center = np.mean([g.bounds_base.mean(axis=0) for g in gt], axis=0) * [1, 1, 0]
    el, az, dist = np.radians(rng.uniform(45, 85)), rng.uniform(0, 2 * np.pi), rng.uniform(0.33, 0.5)
    eye = center + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    world.move_to(look_at(eye, center, world.T_gripper_cam), 0.5)
    world.run_until_idle()
    frames, ids = world.capture_with_ids(1)
    frame, ids = frames[0], ids[0]
    k = frame.intrinsics
    h, w = ids.shape
    vv, uu = np.mgrid[0:h, 0:w]
    z = frame.depth_m
    p_cam = np.stack([(uu - k.cx_px) * z / k.fx_px, (vv - k.cy_px) * z / k.fy_px, z], axis=-1)
    height = p_cam @ frame.T_base_cam[2, :3] + frame.T_base_cam[2, 3]
    return dict(color_rgb=frame.color_rgb, depth_m=frame.depth_m.astype(np.float32),
                instance_ids=np.clip(ids, 0, None).astype(np.uint16),
                class_names=np.array([g.class_name for g in gt]), object_names=np.array([g.name for g in gt]),
                T_base_obj=np.stack([g.T_base_obj for g in gt]),
                support_mask=(ids == 0) & (z > 0) & (np.abs(height) < SUPPORT_HEIGHT_M),
                K=k.matrix(), T_base_cam=frame.T_base_cam, sensor=np.array("d435"))


def write_scenes(out: str | Path, n: int, seed: int = 0) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    world = SimWorld()
    try:
        for i in range(n):
            np.savez_compressed(out / f"scene_{i:06d}.npz", **render_scene(world, seed * 100_000 + i))
    finally:
        world.close()
    (out / "manifest.json").write_text(json.dumps({"generator": "tests.vision.learned_scenes", "seed": seed,
                                                   "count": n, "size": [640, 480]}))
    return out


if __name__ == "__main__":
    write_scenes(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]) if len(sys.argv) > 3 else 0)
