"""Refined grasps move the object less than the perturbed initial grasps they came from, measured
by the trial protocol of sec. 8.3 in the simulated world (a small slice of bench/refine_trials.py)."""
from __future__ import annotations

import numpy as np

from bench.refine_trials import Perturbation, _trial, ideal_grasp, perceive, perturbed
from services.refine.refinement import refine_grasp
from services.sim.world import SimWorld, T_home

OBJECTS = ("box_cube", "box_small", "cup")
SEEDS = (0, 1)


def test_refined_grasps_move_objects_less_and_hold_at_least_as_often():
    world = SimWorld()
    initial, refined = [], []
    for name in OBJECTS:
        for seed in SEEDS:
            world.reset(seed, [name], placement="center")
            world.move_to(T_home(), 0.5)
            world.run_until_idle()
            obj, scene, _ = perceive(world)
            T_initial = perturbed(ideal_grasp(world, name), np.random.default_rng(1000 + seed), Perturbation())
            result = refine_grasp(T_initial, obj, scene)
            initial.append(_trial(world, name, seed, T_initial))
            refined.append(_trial(world, name, seed, result.T_base_refined))
    world.close()
    moved = lambda trials: np.mean([t.translation_m if t is not None else 0.05 for t in trials])
    held = lambda trials: sum(t is not None and t.success for t in trials)
    assert moved(refined) < moved(initial)
    assert held(refined) >= held(initial)
    assert held(refined) >= len(refined) - 1
