"""Bench of the grasp pose refinement (dissertation chapter 6) on ONE CPU core.

    python -m bench.refine

Median and p95 wall time of every stage and of the whole ``refine_grasp`` call over perturbed
initial grasps on synthetic fused clouds of realistic size (a few thousand object points from a
2.5 mm-spaced two-view cloud, plus a 0.5 x 0.5 m table scene of about 15,000 points): boxes
(top-down and with a tall neighbour), a tilted face, a bar grasped at its end (the skeleton
search), cylinders from the side, and thin objects (phone, spoon) with a segmentation mask and the
default top-down grasp (path b1). Anchor: 0.2-0.4 s of refinement plus 0.1-1.4 s of silhouette
extraction in the dissertation (sec. 8.3.2, Python on an i7-8750H); goal: under 50 ms in total.
"""
from __future__ import annotations

from bench.common import one_core, one_thread_env

one_thread_env()  # before numpy loads its thread pools

import os  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from bench.common import row, write_results  # noqa: E402
from services.core.gripper import GRIPPER  # noqa: E402
from services.refine.refinement import CameraMask, default_top_down_grasp, refine_grasp  # noqa: E402
from services.refine.refinement import synthetic as S  # noqa: E402

TRIALS_PER_SCENE = 25
WARMUP = 3
GOAL_MS = 50.0
ANCHOR = "diss. 0.2-0.4 s refinement + 0.1-1.4 s silhouette"
STAGES = ("validate", "support", "obstacles", "quality_before", "direction", "coarse", "depth", "silhouette", "finetune",
          "final_tuning", "total")


def _table_scene(rng, obj, *others):
    return np.concatenate([S.table(rng, hidden_by=[obj, *others]), obj, *others])


def scenes(seed: int):
    """(name, object cloud, scene cloud, initial grasp or None, mask or None) per trial."""
    rng = np.random.default_rng(seed)
    g_fz = GRIPPER.fingertip_z_m

    def jitter(xy=0.01, roll_deg=20.0):
        return rng.uniform(-xy, xy, 2), np.radians(rng.uniform(-roll_deg, roll_deg))

    # a box from the top, yawed, the grasp off-centre and at a random depth
    yaw = np.radians(rng.uniform(-30, 30))
    obj = S.box((0.06, 0.05, 0.05), S.pose((0.5, 0.0, 0.025), Rotation.from_euler("z", yaw).as_matrix()), rng)
    (dx, dy), roll = jitter()
    yield "box top-down", obj, _table_scene(rng, obj), S.top_down(
        (0.5 + dx, dy, 0.05 - rng.uniform(-0.02, 0.04) + g_fz), (np.cos(roll), np.sin(roll))), None

    # the same beside a tall neighbour
    obj = S.box((0.05, 0.04, 0.05), S.pose((0.5, 0.0, 0.025)), rng)
    other = S.box((0.05, 0.05, 0.14), S.pose((0.5, 0.05, 0.07)), rng)
    (dx, _), roll = jitter(0.005, 10.0)
    yield "box beside a neighbour", obj, _table_scene(rng, obj, other), S.top_down(
        (0.5 + dx, 0.0, 0.02 + g_fz), (np.cos(roll), np.sin(roll))), None

    # a tilted face
    tilt = rng.uniform(10, 30) * rng.choice([-1, 1])
    obj = S.box((0.06, 0.06, 0.05), S.pose((0.5, 0.0, 0.06), Rotation.from_euler("x", tilt, degrees=True).as_matrix()), rng)
    yield "tilted face", obj, _table_scene(rng, obj), S.top_down((0.5, 0.0, 0.1)), None

    # a bar grasped near its end: Algorithm 6.2 walks the skeleton
    obj = S.box((0.03, 0.12, 0.04), S.pose((0.5, 0.0, 0.02)), rng)
    yield "bar end", obj, _table_scene(rng, obj), S.top_down((0.5, rng.uniform(0.05, 0.065), 0.01 + g_fz)), None

    # a lying can from the side, the approach yawed
    a = np.radians(rng.uniform(-15, 15))
    obj = S.cylinder(0.03, 0.06, S.pose((0.5, 0.0, 0.03), Rotation.from_euler("x", 90, degrees=True).as_matrix()), rng)
    approach = np.array([np.cos(a), np.sin(a), 0.0])
    yield "lying can side", obj, _table_scene(rng, obj), S.side(
        np.array([0.5, 0.0, 0.03]) - approach * GRIPPER.contact_center_z_m, approach[:2]), None

    # a bottle from the side, off-centre
    obj = S.cylinder(0.033, 0.12, S.pose((0.5, 0.0, 0.06)), rng)
    yield "bottle side", obj, _table_scene(rng, obj), S.side((0.44, rng.uniform(-0.01, 0.01), 0.06)), None

    # thin objects, path b1: segmentation mask and the default top-down grasp
    camera = S.top_down_camera((0.5, 0.0, 0.45))
    for name, inside, height in (
        ("phone (mask, default grasp)", S.rectangle_footprint((0.5, 0.01), (0.075, 0.035), rng.uniform(0, np.pi)), 0.008),
        ("spoon (mask, default grasp)", S.spoon_footprint((0.49, 0.0), rng.uniform(0, np.pi)), 0.005),
    ):
        obj, scene = S.flat_on_table(inside, height, seed=int(rng.integers(1 << 30)))
        yield name, obj, scene, None, CameraMask(S.camera_mask(inside, height, camera), S.D435_K, camera)


def main() -> None:
    pinning = one_core()
    for trial in range(WARMUP):  # imports, first calls
        for _, obj, scene, T, mask in scenes(10_000 + trial):
            refine_grasp(T if T is not None else default_top_down_grasp(obj, silhouette=mask), obj, scene, mask)

    timings: dict[str, dict[str, list[float]]] = {}
    sizes: dict[str, list[tuple[int, int]]] = {}
    scores: dict[str, list[tuple[float, float]]] = {}
    cpu_ms: list[float] = []
    load_before = os.getloadavg()[0]
    wall0 = time.perf_counter()
    for trial in range(TRIALS_PER_SCENE):
        for name, obj, scene, T, mask in scenes(trial):
            if T is None:
                T = default_top_down_grasp(obj, silhouette=mask)
            cpu0 = time.process_time()
            result = refine_grasp(T, obj, scene, mask)
            cpu_ms.append((time.process_time() - cpu0) * 1e3)
            per_stage = timings.setdefault(name, {s: [] for s in STAGES})
            for stage in STAGES:
                per_stage[stage].append(result.timings_s.get(stage, 0.0) * 1e3)
            sizes.setdefault(name, []).append((len(obj), len(scene)))
            before = result.quality_before.score if result.quality_before else 0.0
            after = result.quality_after.score if result.quality_after else 0.0
            scores.setdefault(name, []).append((before, after))
    wall_s = time.perf_counter() - wall0
    load_after = os.getloadavg()[0]

    rows = []
    every = {s: np.concatenate([timings[n][s] for n in timings]) for s in STAGES}
    for stage in STAGES:
        anchor = {"total": f"goal < {GOAL_MS:.0f} ms; {ANCHOR}", "silhouette": "diss. 0.1-1.4 s (silhouette)"}.get(stage, "")
        rows.append(row(f"{stage} median (all scenes)", np.median(every[stage]), "ms", anchor))
        rows.append(row(f"{stage} p95 (all scenes)", np.percentile(every[stage], 95), "ms", anchor))
    total_anchor = f"goal < {GOAL_MS:.0f} ms; {ANCHOR}"
    rows.append(row("total CPU time median (all scenes)", np.median(cpu_ms), "ms", total_anchor))
    rows.append(row("total CPU time p95 (all scenes)", np.percentile(cpu_ms, 95), "ms", total_anchor))
    for name, per_stage in timings.items():
        n_obj, n_scene = np.median(np.array(sizes[name]), axis=0)
        before, after = np.mean(np.array(scores[name]), axis=0)
        extra = dict(object_points=int(n_obj), scene_points=int(n_scene), mean_score_before=float(before),
                     mean_score_after=float(after))
        goal = f"goal < {GOAL_MS:.0f} ms"
        rows.append(row(f"total median: {name}", np.median(per_stage["total"]), "ms", goal, **extra))
        rows.append(row(f"total p95: {name}", np.percentile(per_stage["total"], 95), "ms", goal, **extra))
    n_runs = len(every["total"])
    n_obj = [s[0] for v in sizes.values() for s in v]
    n_scene = int(np.median([s[1] for v in sizes.values() for s in v]))
    notes = (
        f"One core ({pinning}); {n_runs} refinements ({TRIALS_PER_SCENE} perturbed trials x {len(timings)} scenes) "
        f"in {wall_s:.1f} s after {WARMUP} warm-up rounds. Object clouds {min(n_obj)}-{max(n_obj)} points, "
        f"scenes about {n_scene}. "
        f"Load average {load_before:.2f} before, {load_after:.2f} after (the machine is shared: other load only adds time). "
        "'quality_before' includes the initial pose's own silhouette (a second Algorithm 6.1). "
        "Stage times are the wall times refine_grasp records; total includes them all. 'total CPU time' is this "
        "process's CPU time per call (time.process_time): what the wall time is on an otherwise idle core."
    )
    write_results("refine", rows, notes)
    print(notes)


if __name__ == "__main__":
    main()
