"""Perturbed initial grasps vs their refinements, through the trial protocol of dissertation sec. 8.3
in the simulated world.

    python -m bench.refine_trials [--seeds N] [--objects A,B,...] [--xy-mm MM]

For each object and seed: the wrist camera takes two views (top-down from the home pose and an
oblique one), the two depth images are fused into object and scene clouds in the base frame (the
object's pixels by their instance id, as a segmentation would give them), and the ideal grasp
(top-down over the object, or from the side for upright cylinders) is perturbed in position,
roll, tilt and depth: the initial grasp, as a grasp detector would give it. It is refined with
``refine_grasp``, and both grasps go through ``run_trial`` on the same scene: translation,
rotation and tilt of the object's localization card right after closing, and success after a 3 s
lift. Thin objects (a phone, a spoon) have no initial grasp: path b1, the default top-down grasp
refined on the segmentation mask, like group 1 of sec. 8.3.2.
"""
from __future__ import annotations

from bench.common import one_thread_env

one_thread_env()  # before numpy loads its thread pools

import argparse  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

import services.sim  # noqa: E402,F401  (sets MUJOCO_GL before mujoco loads)
from bench.common import row, write_results  # noqa: E402
from services.refine.refinement import CameraMask, RefinementInputError, default_top_down_grasp, refine_grasp  # noqa: E402
from services.sim.trial import TrialResult, side_grasp, top_down_grasp, trial_on_object  # noqa: E402
from services.sim.world import CommandError, SimWorld, T_home  # noqa: E402

TOP_DOWN = ("box_cube", "box_flat", "box_small", "cup", "tennis_ball", "banana")
SIDE = ("bottle", "can")
THIN = ("cell_phone", "spoon")
OBJECT_VOXEL_M = 0.0025  # a fused object cloud of a few thousand points (as the vision service sends)
SCENE_VOXEL_M = 0.005
SCENE_HALF_M = 0.45  # scene points kept around the object: what the forearm box can reach


@dataclass(frozen=True)
class Perturbation:
    xy_m: float = 0.012
    depth_m: float = 0.015
    roll_rad: float = np.radians(25)
    tilt_rad: float = np.radians(10)


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z)
    x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-6 else np.array([0.0, 1.0, 0.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


def _voxel(points: np.ndarray, size_m: float) -> np.ndarray:
    """One point (the mean) per voxel."""
    keys = np.floor(points / size_m).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse.ravel(), points)
    return sums / counts[:, None]


def perceive(world: SimWorld):
    """(object cloud, scene cloud, mask of the top-down view) from two wrist-camera views."""
    (top,), (top_ids,) = world.capture_with_ids(1)
    centre = world.ground_truth()[0].bounds_base.mean(axis=0)  # only to aim the second view
    world.move_to(_look_at(centre + (-0.22, 0.0, 0.22), centre), 0.5)
    world.run_until_idle()
    (side,), (side_ids,) = world.capture_with_ids(1)
    # Points in B of the valid depth pixels, and each one's instance id (both in row-major pixel order).
    points = np.concatenate([f.points_base() for f in (top, side)])
    ids = np.concatenate([i[f.depth_m > 0] for f, i in ((top, top_ids), (side, side_ids))])
    obj = _voxel(points[ids == 1], OBJECT_VOXEL_M)
    near = np.all(np.abs(points[:, :2] - centre[:2]) <= SCENE_HALF_M, axis=1)
    scene = _voxel(points[near & (ids >= 0)], SCENE_VOXEL_M)
    mask = CameraMask(top_ids == 1, top.intrinsics.matrix(), top.T_base_cam)
    return obj, scene, mask


def perturbed(T: np.ndarray, rng: np.random.Generator, p: Perturbation) -> np.ndarray:
    """The grasp moved in the grasp plane and along its approach, rolled and tilted."""
    d = np.eye(4)
    tilt_axis = rng.normal(size=2)
    tilt_axis /= np.linalg.norm(tilt_axis)
    rotation = Rotation.from_rotvec(rng.uniform(-p.roll_rad, p.roll_rad) * np.array([0, 0, 1.0])) * \
        Rotation.from_rotvec(rng.uniform(-p.tilt_rad, p.tilt_rad) * np.r_[tilt_axis, 0.0])
    d[:3, :3] = rotation.as_matrix()
    d[:3, 3] = (*rng.uniform(-p.xy_m, p.xy_m, 2), rng.uniform(-p.depth_m, p.depth_m))
    return T @ d


def ideal_grasp(world: SimWorld, name: str) -> np.ndarray:
    state = world.ground_truth()[0]
    if name in SIDE:  # as the simulated world's own side-grasp test
        return side_grasp(state, min(0.08, state.bounds_base[1, 2] / 2))
    return top_down_grasp(state)


def fmt(t: TrialResult | None) -> str:
    if t is None:
        return "unreachable"
    return (f"t {t.translation_m * 1e3:5.1f} mm r {np.degrees(t.rotation_rad):5.1f} deg "
            f"tilt {t.tilt_m * 1e3:5.1f} mm w {t.width_after_close_m * 1e3:4.1f} mm {'ok ' if t.success else 'FAIL'}")


def _trial(world, name, seed, T) -> TrialResult | None:
    try:
        return trial_on_object(world, name, seed, T)
    except CommandError:
        return None  # out of the arm's reach: counted as a failed trial


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4, help="trials per object")
    parser.add_argument("--objects", default=None, help="comma-separated subset of the objects (default: all)")
    parser.add_argument("--xy-mm", type=float, default=Perturbation.xy_m * 1e3,
                        help="perturbation of the initial grasp in x and y, mm (a cup's wall is 35 mm off its centre)")
    parser.add_argument("--name", default="refine_trials", help="results file name (bench/results/NAME.json)")
    args = parser.parse_args()
    objects = (*TOP_DOWN, *SIDE, *THIN) if args.objects is None else tuple(args.objects.split(","))
    world = SimWorld()
    p = Perturbation(xy_m=args.xy_mm / 1e3)
    records = []
    wall0 = time.perf_counter()
    for name in objects:
        for seed in range(args.seeds):
            world.reset(seed, [name], placement="center")
            world.move_to(T_home(), 0.5)
            world.run_until_idle()
            obj, scene, mask = perceive(world)
            rng = np.random.default_rng(1000 + seed)
            thin = name in THIN
            try:
                if thin:
                    T_initial = None
                    T_start = default_top_down_grasp(obj, silhouette=mask)
                    result = refine_grasp(T_start, obj, scene, silhouette=mask)
                else:
                    T_initial = perturbed(ideal_grasp(world, name), rng, p)
                    result = refine_grasp(T_initial, obj, scene)
            except RefinementInputError as exc:
                print(f"{name} seed {seed}: {exc}")
                continue
            initial = None if T_initial is None else _trial(world, name, seed, T_initial)
            refined = _trial(world, name, seed, result.T_base_refined)
            records.append((name, seed, initial, refined, result))
            print(f"{name:12s} seed {seed}: initial {fmt(initial) if not thin else '(none: thin)':52s} "
                  f"refined {fmt(refined)}  [{', '.join(result.warnings)}]", flush=True)

    rows = []
    groups = (("top-down", TOP_DOWN), ("side", SIDE), ("thin, path b1", THIN), ("all with initial", TOP_DOWN + SIDE))
    for group, names in groups:
        for which in ("initial", "refined"):
            trials = [(r[2] if which == "initial" else r[3]) for r in records if r[0] in names]
            if which == "initial" and names is THIN:
                continue
            done = [t for t in trials if t is not None]
            n = len(trials)
            if n == 0:
                continue
            extra = dict(trials=n, objects=sorted(set(r[0] for r in records if r[0] in names)))

            def mean(values):
                return float(np.mean(values)) if done else float("nan")

            rows += [
                row(f"{group} {which}: translation mean", mean([t.translation_m * 1e3 for t in done]),
                    "mm", "diss. group 2: 6.47 initial, 2.73 refined", **extra),
                row(f"{group} {which}: rotation mean", mean([np.degrees(t.rotation_rad) for t in done]),
                    "deg", "diss. group 2: 3.75 initial, 1.34 refined", **extra),
                row(f"{group} {which}: tilt mean", mean([t.tilt_m * 1e3 for t in done]),
                    "mm", "diss. group 2: 4.3 initial, 1.72 refined", **extra),
                row(f"{group} {which}: success rate", sum(t.success for t in done) / n, "1",
                    "diss.: 76 % initial, 100 % refined (measured)", **extra),
                row(f"{group} {which}: observed success rate", sum(t.observed_success for t in done) / n, "1",
                    "diss.: 66 % initial, 99 % refined", **extra),
            ]
    for name in objects:
        mine = [r for r in records if r[0] == name]
        if not mine:
            continue
        for which, k in (("initial", 2), ("refined", 3)):
            done = [r[k] for r in mine if r[k] is not None]
            if not done:
                continue
            rows.append(row(f"{name} {which}: translation / rotation / tilt / success",
                            np.mean([t.translation_m for t in done]) * 1e3, "mm",
                            rotation_deg=float(np.degrees(np.mean([t.rotation_rad for t in done]))),
                            tilt_mm=float(np.mean([t.tilt_m for t in done]) * 1e3),
                            success_rate=float(np.mean([t.success for t in done])), trials=len(mine),
                            closed_width_mm=float(np.mean([t.width_after_close_m for t in done]) * 1e3),
                            # a wall pinch (one finger inside a cup) closes on the wall: under 15 mm
                            closed_under_15mm=int(sum(0 < t.width_after_close_m < 0.015 for t in done))))
    notes = (f"{len(records)} scenes ({args.seeds} seeds x {len(objects)} objects) in "
             f"{time.perf_counter() - wall0:.0f} s. Perturbation of the ideal grasp: +-{p.xy_m * 1e3:.0f} mm in x, y, "
             f"+-{p.depth_m * 1e3:.0f} mm depth, +-{np.degrees(p.roll_rad):.0f} deg roll, up to "
             f"{np.degrees(p.tilt_rad):.0f} deg tilt. Clouds: two wrist-camera views fused, object voxel "
             f"{OBJECT_VOXEL_M * 1e3:.1f} mm, scene voxel {SCENE_VOXEL_M * 1e3:.0f} mm. An unreachable grasp counts "
             "as a failed trial and is left out of the movement means.")
    write_results(args.name, rows, notes)
    print(notes)


if __name__ == "__main__":
    main()
