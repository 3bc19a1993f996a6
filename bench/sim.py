"""Simulated world benchmark: wall time per grasp trial, per rendered RGB-D + ids frame, physics real-time factor.

Run as ``python -m bench.sim``. The process is pinned to one CPU core (the goals are per core), so
the software renderer (Mesa llvmpipe) gets one core too.
"""
from __future__ import annotations

import os
import time

import numpy as np

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from bench.common import row, write_results
from services.sim.trial import trial_on_object
from services.sim.world import SimWorld

TRIAL_OBJECTS = ["box_cube", "box_long", "mug", "bottle", "cell_phone", "spoon", "banana", "tennis_ball", "bowl",
                 "tape_roll"]
TRIAL_SEEDS = range(3)
SCENE = ["mug", "banana", "cell_phone", "bottle", "box_flat"]
FRAMES = 20


def _stats(name: str, values_s: list[float], unit_scale: float, unit: str, anchor: str) -> list[dict]:
    v = np.asarray(values_s) * unit_scale
    return [row(f"{name} median", np.median(v), unit, anchor, n=len(v)),
            row(f"{name} p95", np.percentile(v, 95), unit, anchor, n=len(v))]


def main() -> None:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    rows = []
    with SimWorld() as world:
        trial_on_object(world, "box_cube", 0)                   # warm up
        trials = [trial_on_object(world, name, seed) for name in TRIAL_OBJECTS for seed in TRIAL_SEEDS]
        rows += _stats("grasp trial wall time", [t.wall_s for t in trials], 1.0, "s",
                       "goal < 1 s on one core (issue 4)")
        rows.append(row("grasp trial simulated time median", np.median([t.sim_s for t in trials]), "s",
                        "pre-grasp, approach, close, 3 s lift (sec. 8.3.1)"))
        rows.append(row("physics real-time factor during trials", sum(t.sim_s for t in trials) / sum(t.wall_s for t in trials),
                        "x", "DESIGN.md: 1 s of grasp costs 10 to 90 ms (11x to 100x)"))

        resets = []
        for seed in range(5):
            t0 = time.perf_counter()
            world.reset(seed, SCENE)
            resets.append(time.perf_counter() - t0)
        rows += _stats(f"scene reset ({len(SCENE)} objects, build + settle)", resets, 1e3, "ms", "")

        t0 = time.perf_counter()
        world.step(2.0)                                         # objects at rest, arm idle
        rows.append(row(f"physics real-time factor, idle scene of {len(SCENE)} objects", 2.0 / (time.perf_counter() - t0),
                        "x", ""))

        world.capture(1)                                        # creates the GL context
        frames, renders, noise, rng = [], [], [], np.random.default_rng(0)
        for _ in range(FRAMES):
            t0 = time.perf_counter()
            world.capture(1)
            frames.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            _, depth, ids, luma = world.render_clean()
            renders.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            world.noise.apply(rng, depth, ids, luma)
            noise.append(time.perf_counter() - t0)
        rows += _stats("frame 640x480 RGB + depth + ids + noise", frames, 1e3, "ms",
                       "goal < 100 ms (issue 4); DESIGN.md measured 200-400 ms")
        rows += _stats("  of which rendering (3 passes)", renders, 1e3, "ms", "")
        rows += _stats("  of which depth noise model", noise, 1e3, "ms", "")
    write_results("sim", rows, notes="one CPU core (sched_setaffinity); software OpenGL (EGL + Mesa llvmpipe); "
                                     f"trials: {len(TRIAL_OBJECTS)} objects x {len(TRIAL_SEEDS)} seeds, default grasp")


if __name__ == "__main__":
    main()
