"""Known-object pose and two-view fusion benchmark (dissertation sec. 4.3), on one CPU core.

Run as ``python -m bench.vision_known``. Simulated cluttered scenes (services.sim) of six objects
seen from one view over the table; each object's model comes from its generating primitives.
Rows: PPF training per object; PPF matching per frame (the dissertation's rule: under 0.1 s);
one frame's match plus the scoring of its hypotheses; the voted locate over a 5-frame burst
(matching, voting, look-alike turns and ICP); the pose error against the ground truth; two-view
fusion of hand-camera frames (with and without a camera pose off by 9 mm / 1.4 deg); locating an
object by name without a pixel, as the ``vision/locate`` query does (segmentation of the first frame,
the instance search of ``services/vision/known/search.py``, the burst locate).
"""
from __future__ import annotations

import os

# open3d's OpenMP is built in, out of threadpoolctl's sight: one thread must be asked for before it starts.
os.environ.setdefault("OMP_NUM_THREADS", "1")

import time
from dataclasses import replace

import cv2
import numpy as np
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from bench.common import row, write_results
from services.sim.evaluation import look_at, pose_error
from services.sim.meshes import mesh_of_spec
from services.sim.world import SimWorld
from services.vision.fusion import fuse_views
from services.vision.known.model import model_from_mesh
from services.vision.known.pose import KnownObjectLocator
from services.vision.known.search import find_known_object
from services.vision.segmentation import make_segmenter

SCENE = ["box_long", "mug", "bottle", "banana", "cup", "remote"]
ROUND = {"bottle", "cup"}        # bodies of revolution: their rotation error counts the axis only
SEEDS = (0, 1, 2)
EYE_M, TARGET_M = (0.3, 0.0, 0.5), (0.5, 0.0, 0.0)
FUSION_EYES_M = [(0.25, -0.12, 0.45), (0.3, 0.2, 0.4)]
FUSION_REPEATS = 5
REPEATS = 3
"""Each timed call runs this often and its least time counts: other load on the machine only adds time."""


def best_time_s(fn, repeats: int = REPEATS) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _stats(name: str, values: list[float], scale: float, unit: str, anchor: str = "") -> list[dict]:
    v = np.asarray(values) * scale
    return [row(f"{name} median", np.median(v), unit, anchor, n=len(v)),
            row(f"{name} p95", np.percentile(v, 95), unit, anchor, n=len(v))]


def main() -> None:
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    cv2.setNumThreads(1)
    threadpool_limits(1)
    train, setup, match, frame_total, locate, err_mm, err_deg, accepted = ([] for _ in range(8))
    by_name_s, by_name_right = [], []
    segmenter = make_segmenter()
    with SimWorld() as world:
        for seed in SEEDS:
            truth = world.reset(seed, SCENE)
            world.move_to(look_at(EYE_M, TARGET_M, world.T_gripper_cam), speed_mps=0.5)
            world.run_until_idle()
            frames, ids = world.capture_with_ids(5)
            t0 = time.perf_counter()
            instances = segmenter.segment(frames[0])
            segment_s = time.perf_counter() - t0
            for k, spec in enumerate(world.objects):
                mask = ids[0] == k + 1
                model = model_from_mesh(mesh_of_spec(spec))
                locator = KnownObjectLocator(model, name=spec.name)
                train.append(locator.train_s)
                setup.append(locator.setup_s)
                for frame in frames:
                    crop = locator.crop(frame, mask)
                    match.append(best_time_s(lambda: locator.match(crop)))
                    frame_total.append(best_time_s(lambda: locator.frame_result(0, frame, crop)))
                locate.append(best_time_s(lambda: locator.locate(frames, mask=mask), repeats=2))
                result = locator.locate(frames, mask=mask)
                dt, dr = pose_error(result.T_base_obj, truth[k].T_base_obj, spec, round_about_z=spec.name in ROUND)
                err_mm.append(dt * 1e3)
                err_deg.append(dr)
                accepted.append(result.accepted)
                # By name, no pixel (the vision/locate query): segmentation, instance search, locate.
                t0 = time.perf_counter()
                search = find_known_object(locator, frames, instances)
                by_name_s.append(segment_s + time.perf_counter() - t0)
                found = search.result
                by_name_right.append(found is not None and found.accepted and all(
                    np.array(pose_error(found.T_base_obj, truth[k].T_base_obj, spec, round_about_z=spec.name in ROUND))
                    < (0.005, 5.0)))

        truth = world.reset(1, ["box_long", "mug", "bottle"])
        center = truth[1].T_base_obj[:3, 3] + (0.0, 0.0, 0.05)
        views = []
        for eye in FUSION_EYES_M:
            world.move_to(look_at(eye, center, world.T_gripper_cam), speed_mps=0.5)
            world.run_until_idle()
            views.append(world.capture(1)[0])
    D = np.eye(4)
    D[:3, :3] = Rotation.from_euler("xyz", [0.8, -1.0, 0.6], degrees=True).as_matrix()
    D[:3, 3] = (0.006, -0.004, 0.005)
    off = [views[0], replace(views[1], T_base_cam=D @ views[1].T_base_cam)]
    fuse_exact = [best_time_s(lambda: fuse_views(views, center), FUSION_REPEATS)]
    fuse_off = [best_time_s(lambda: fuse_views(off, center), FUSION_REPEATS)]
    fused = fuse_views(off, center)
    residuals = [(fused.alignments[1].residual_before_m, fused.alignments[1].residual_after_m)]

    rows = []
    rows += _stats("PPF training per object (300 points)", train, 1e3, "ms")
    rows += _stats("locator set-up per object (training + look-alike turns)", setup, 1e3, "ms")
    rows += _stats("PPF matching per frame", match, 1e3, "ms", "< 100 ms per frame (diss. 4.3)")
    rows += _stats("match + 5 hypotheses refined and scored, per frame", frame_total, 1e3, "ms")
    rows += _stats("voted locate over a 5-frame burst", locate, 1e3, "ms")
    rows += _stats("locate by name, no pixel (segment frame 0 + instance search + locate)", by_name_s, 1e3, "ms")
    rows.append(row("locate by name found the object within 5 mm and 5 deg, accepted", np.mean(by_name_right),
                    "fraction", "", n=len(by_name_right)))
    rows.append(row("pose error median", np.median(err_mm), "mm", "issue 6: within 5 mm", n=len(err_mm)))
    rows.append(row("pose error max", np.max(err_mm), "mm", "issue 6: within 5 mm", n=len(err_mm)))
    rows.append(row("pose rotation error median", np.median(err_deg), "deg", "issue 6: within 5 deg", n=len(err_deg)))
    rows.append(row("pose rotation error max", np.max(err_deg), "deg", "issue 6: within 5 deg", n=len(err_deg)))
    rows.append(row("poses accepted", np.mean(accepted), "fraction", "", n=len(accepted)))
    rows.append(row("two-view fusion, exact camera poses", fuse_exact[0] * 1e3, "ms", "", repeats=FUSION_REPEATS))
    rows.append(row("two-view fusion, second pose off by 9 mm / 1.4 deg (ICP aligns)", fuse_off[0] * 1e3, "ms", "",
                    repeats=FUSION_REPEATS))
    rows.append(row("fusion residual before alignment", residuals[0][0] * 1e3, "mm", "median point-to-plane"))
    rows.append(row("fusion residual after alignment", residuals[0][1] * 1e3, "mm", "issue 6: within a few mm"))
    write_results("vision_known", rows,
                  notes=f"one core (cpu {cpu} by sched_setaffinity, threadpoolctl, cv2.setNumThreads(1), OMP_NUM_THREADS=1 "
                        f"for open3d); scenes {SCENE} x seeds {list(SEEDS)}, "
                        f"one view from {EYE_M} m, masks from the simulator's instance ids; fusion: 2 views of a mug "
                        f"scene; times are the least of {REPEATS} runs (locate 2, fusion {FUSION_REPEATS})")


if __name__ == "__main__":
    main()
