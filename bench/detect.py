"""Benchmark of initial grasp detection (sec. 5.1) and filtering (sec. 5.2, Algorithm 5.1) on ONE CPU core.

    python -m bench.detect

Frames are rendered by the simulated world from the home view; each is detected at a click on
one object (its pixel centroid, or its nearest pixel for cups and mugs, i.e. the rim), REPEATS
times, and the median is kept per frame. Anchor: Contact-GraspNet, the dissertation's detector,
takes 0.2-0.3 s per frame on a GPU (issue 6). Rendering is not timed.
"""
from __future__ import annotations

from bench.common import one_core, one_thread_env

one_thread_env()  # before numpy loads its thread pools

import time  # noqa: E402

import numpy as np  # noqa: E402

import services.sim  # noqa: E402,F401  (sets MUJOCO_GL before mujoco is imported)
from bench.common import row, write_results  # noqa: E402
from services.detect.antipodal import AntipodalDetector  # noqa: E402
from services.detect.filtering import filter_grasps  # noqa: E402
from services.sim.evaluation import click_centroid, click_nearest  # noqa: E402
from services.sim.world import SimWorld  # noqa: E402

ANCHOR = "Contact-GraspNet 0.2-0.3 s per frame on a GPU"
SINGLE = ["box_long", "box_cube", "bottle", "can", "cup", "mug", "tennis_ball", "banana", "cell_phone"]
CLUTTER = ["box_cube", "bottle", "mug", "can", "box_long", "banana"]
SEEDS = range(3)
REPEATS = 3
RIM_CLICK = {"cup", "mug", "glass", "bowl"}


def _median_time(fn) -> tuple[float, object]:
    times, out = [], None
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def main() -> None:
    pinned = one_core()
    detector = AntipodalDetector()
    cases = []            # (label, detect s, filter s, grasps, categories, no-grasp reason)
    with SimWorld() as world:
        jobs = [(f"{n} (alone, s{s})", s, [n], "center", [n]) for n in SINGLE for s in SEEDS]
        jobs += [(f"clutter s{s}", s, CLUTTER, "random", CLUTTER) for s in SEEDS]
        for label, seed, objects, placement, names in jobs:
            world.reset(seed, objects, placement=placement)
            (frame,), (ids,) = world.capture_with_ids(1)
            for k, name in enumerate(names, start=1):
                if (ids == k).sum() < 2000:
                    continue                                    # hardly in view
                # Where a user clicks: near the object's pixel centroid, or its nearest pixel (a rim).
                px = (click_nearest if name in RIM_CLICK else click_centroid)(frame, ids, k)
                detector.detect(frame, px)                      # warm caches
                t_det, report = _median_time(lambda: detector.detect_report(frame, px))
                t_fil, result = _median_time(lambda: filter_grasps(report.grasps, frame.T_base_cam))
                cases.append((f"{label}: {name}", t_det, t_fil, len(report.grasps), len(result.best),
                              str(report.reason)))

    det = np.array([c[1] for c in cases]) * 1e3
    fil = np.array([c[2] for c in cases]) * 1e3
    found = np.array([c[3] > 0 for c in cases])
    rows = [
        row("detect per frame, median", np.median(det), "ms", ANCHOR, n=len(cases)),
        row("detect per frame, p90", np.percentile(det, 90), "ms", ANCHOR, n=len(cases)),
        row("detect per frame, max", det.max(), "ms", ANCHOR, n=len(cases)),
        row("filter (Alg. 5.1) per frame, median", np.median(fil), "ms", "", n=len(cases)),
        row("detect + filter per frame, median", np.median(det + fil), "ms", ANCHOR, n=len(cases)),
        row("frames with grasps", found.mean() * 100, "%", "thin objects give none (sec. 8.3.2)", n=len(cases)),
        row("grasps per frame (with grasps), mean", np.mean([c[3] for c in cases if c[3]]), "count", ""),
        row("categories per frame (with grasps), mean", np.mean([c[4] for c in cases if c[3]]), "count", ""),
    ]
    for name in SINGLE:
        sel = [c for c in cases if c[0].startswith(f"{name} (alone")]
        rows.append(row(f"detect {name} alone, median", np.median([c[1] for c in sel]) * 1e3, "ms", ANCHOR,
                        n=len(sel), reasons=sorted({c[5] for c in sel})))
    sel = [c for c in cases if c[0].startswith("clutter")]
    rows.append(row(f"detect in clutter ({len(CLUTTER)} objects), median", np.median([c[1] for c in sel]) * 1e3,
                    "ms", ANCHOR, n=len(sel)))
    write_results("detect", rows, notes=f"one core ({pinned}); {REPEATS} repeats per frame, median kept; "
                                         f"home view of the simulated world, 640 x 480 D435-like frames")


if __name__ == "__main__":
    main()
