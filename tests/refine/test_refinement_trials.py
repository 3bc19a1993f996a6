"""Refined grasps move the object less than the perturbed initial grasps they came from, measured
by the trial protocol of sec. 8.3 in the simulated world (a small slice of bench/refine_trials.py)."""
from __future__ import annotations

import numpy as np

from bench.refine_trials import Perturbation, _trial, ideal_grasp, perceive, perturbed
from services.core.gripper import GRIPPER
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


def _scene(world, name, seed):
    world.reset(seed, [name], placement="center")
    world.move_to(T_home(), 0.5)
    world.run_until_idle()
    return perceive(world)


def test_side_grasps_of_cans_and_bottles_reach_past_the_axis_and_hold():
    # Issue 13, defect 6: at d_gd alone the refined fingertips stopped 3-6 mm short of the axis
    # (d36a15a) and the closing squeezed the can towards the palm's opening.
    world = SimWorld()
    for name, seed in (("can", 0), ("bottle", 0)):
        obj, scene, _ = _scene(world, name, seed)
        T_initial = perturbed(ideal_grasp(world, name), np.random.default_rng(1000 + seed), Perturbation())
        T = refine_grasp(T_initial, obj, scene).T_base_refined
        axis = world.ground_truth()[0].card_corners_base.mean(axis=0)
        tip = T[:3, 3] + T[:3, 2] * GRIPPER.fingertip_z_m
        approach = T[:2, 2] / np.linalg.norm(T[:2, 2])
        assert (tip - axis)[:2] @ approach > 0.005, (name, seed)
        trial = _trial(world, name, seed, T)
        assert trial is not None and trial.success, (name, seed)
    world.close()


def test_a_cup_grasped_off_its_centre_is_refined_across_it_not_onto_its_wall():
    # Issue 13, defect 6: from 25 mm off the centre d36a15a moved every cup grasp onto the 3 mm wall
    # (closed 4-6 mm between the pads, one finger inside the cup).
    world = SimWorld()
    for seed in (0,):
        obj, scene, _ = _scene(world, "cup", seed)
        T_initial = perturbed(ideal_grasp(world, "cup"), np.random.default_rng(1000 + seed), Perturbation(xy_m=0.025))
        T = refine_grasp(T_initial, obj, scene).T_base_refined
        trial = _trial(world, "cup", seed, T)
        assert trial is not None and trial.success and trial.width_after_close_m > 0.05, seed
    world.close()
