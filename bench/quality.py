"""Bench of the grasp quality measure (dissertation chapter 3) on ONE CPU core.

    python -m bench.quality        (make bench-quality)

Realistic masks: object silhouettes in an 800 x 1280 image (a spoon, a thin-walled mug seen from
the top, a box) at the refinement's silhouette scale (0.81 mm per px: r = 105 px for the 2F-85's
85 mm, w = 27 px, n = 10, the finger's 10 mm = 12.4 px swept). Poses are drawn inside the
object's bounding box, as the dissertation drew its candidates (8.1.1). Measured:
- one pose per call (what a caller scoring one grasp pays): goal <= 0.3 ms (issue 13);
- evaluations/s at a batch of 1,000 (refinement and EVAL call it in such batches): goal >= 50,000/s;
- evaluations/s at a batch of 10,000 and with every pose scored (no early exit at a collision or miss);
- the one-pose-at-a-time reference, and the cost over r and n like Fig. 3.14 (on the spoon).
Times are this thread's CPU time (the cost on its core), least of several runs; the least wall
time is kept beside it (on a shared machine it also holds other processes' turns on the core).
Anchors: the dissertation's 2.04 ms per evaluation (490/s; sec. 8.1.2, Python on an i7-8750H).
"""
from __future__ import annotations

from bench.common import one_core, one_thread_env

one_thread_env()  # before numpy loads its thread pools

import math  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from bench.common import row, write_results  # noqa: E402
from services.refine.quality import evaluate_batch, evaluate_reference  # noqa: E402

ANCHOR_MS = 2.04
GOAL_PER_S = 50_000
GOAL_ONE_POSE_US = 300.0
HEIGHT, WIDTH = 800, 1280
R_PX, W_PX, N_LINES = 105, 27, 10  # the refinement's scale (SILHOUETTE_PIXEL_M = 0.81 mm)
BATCH = 1_000
BIG_BATCH = 10_000
ONE_POSE_SAMPLES = 200
N_REFERENCE = 200
REPEATS = 7
ONE_POSE_REPEATS = 15
SWEEP_R_PX = (40, 80, 120, 160, 200)
SWEEP_N = (1, 5, 10, 20)
SWEEP_POSES = 2_000


def spoon() -> np.ndarray:
    """A 180 mm spoon: a 12 mm handle and an oval head, off the image centre."""
    mask = np.zeros((HEIGHT, WIDTH), np.uint8)
    cv2.line(mask, (520, 470), (680, 350), 1, 15)
    cv2.ellipse(mask, (720, 320), (50, 32), -37, 0, 360, 1, -1)
    return mask


def mug() -> np.ndarray:
    """A mug from the top, the silhouette for grasping of Fig. 3.5: an 80 mm ring with a 4 px
    (3 mm) wall, and a handle."""
    mask = np.zeros((HEIGHT, WIDTH), np.uint8)
    cv2.circle(mask, (700, 420), 48, 1, 4)
    cv2.ellipse(mask, (760, 420), (26, 18), 0, -90, 90, 1, 5)
    return mask


def box() -> np.ndarray:
    """A 60 x 90 mm box turned by 25 degrees."""
    mask = np.zeros((HEIGHT, WIDTH), np.uint8)
    corners = cv2.boxPoints(((600.0, 380.0), (74.0, 111.0), 25.0))
    cv2.fillPoly(mask, [np.rint(corners).astype(np.int32)], 1)
    return mask


MASKS = {"spoon": spoon, "mug": mug, "box": box}


def random_poses(mask: np.ndarray, count: int, seed: int) -> np.ndarray:
    rows, cols = np.nonzero(mask)
    rng = np.random.default_rng(seed)
    xs = rng.uniform(cols.min(), cols.max(), count)
    ys = rng.uniform(rows.min(), rows.max(), count)
    return np.column_stack([xs, ys, rng.uniform(0, math.pi, count)])


class Timing:
    """Least CPU time (this thread's: what the work costs on its core) and least wall time of
    ``repeats`` runs. On a shared machine the wall time also holds the time other processes had
    the core; the other load only ever adds time, so the least of several runs is the measure."""

    def __init__(self, fn, repeats: int) -> None:
        self.cpu_s = self.wall_s = math.inf
        for _ in range(repeats):
            wall, cpu = time.perf_counter(), time.thread_time()
            fn()
            self.cpu_s = min(self.cpu_s, time.thread_time() - cpu)
            self.wall_s = min(self.wall_s, time.perf_counter() - wall)


def best_time_s(fn, repeats: int) -> float:
    """Least CPU time of ``repeats`` runs."""
    return Timing(fn, repeats).cpu_s


def one_pose_us(mask: np.ndarray, poses: np.ndarray) -> dict[str, float]:
    """Median and max over the poses of the least CPU time of a one-pose call, and the median
    least wall time, in microseconds."""
    timings = [Timing(lambda p=p: evaluate_batch(mask, p[None], R_PX, W_PX, N_LINES), ONE_POSE_REPEATS) for p in poses]
    cpu = np.array([t.cpu_s for t in timings]) * 1e6
    return dict(median=float(np.median(cpu)), worst=float(cpu.max()),
                wall=float(np.median([t.wall_s for t in timings])) * 1e6)


def rate(count: int, timing: Timing) -> dict[str, float]:
    return dict(value=count / timing.cpu_s, wall_per_s=count / timing.wall_s)


def main() -> None:
    pinning = one_core()
    setting = f"{HEIGHT}x{WIDTH} mask, r={R_PX} w={W_PX} n={N_LINES}"
    rows, notes = [], []
    for name, make in MASKS.items():
        mask = make()
        poses = random_poses(mask, BIG_BATCH, seed=0)
        q = evaluate_batch(mask, poses, R_PX, W_PX, N_LINES)
        mix = dict(collision=float(q.collision.mean()), missing=float(q.missing.mean()),
                   scored=float((~q.collision & ~q.missing).mean()))
        scored_poses = poses[~q.collision & ~q.missing]
        one = one_pose_us(mask, poses[:ONE_POSE_SAMPLES])
        one_scored = one_pose_us(mask, scored_poses[: ONE_POSE_SAMPLES // 4])
        batch = rate(BATCH, Timing(lambda: evaluate_batch(mask, poses[:BATCH], R_PX, W_PX, N_LINES), REPEATS))
        big = rate(BIG_BATCH, Timing(lambda: evaluate_batch(mask, poses, R_PX, W_PX, N_LINES), 3))
        pool = random_poses(mask, 10 * BATCH, seed=1)
        pool_q = evaluate_batch(mask, pool, R_PX, W_PX, N_LINES)
        all_scored = pool[~pool_q.collision & ~pool_q.missing][:BATCH]
        scored = rate(len(all_scored), Timing(lambda: evaluate_batch(mask, all_scored, R_PX, W_PX, N_LINES), REPEATS))
        one_goal = f"goal <= {GOAL_ONE_POSE_US:.0f} us"
        rows += [
            row(f"{name}: one pose per call, median CPU ({setting})", one["median"], "us",
                f"{one_goal}; diss. {ANCHOR_MS * 1000:.0f} us", worst_us=one["worst"], wall_us=one["wall"], **mix),
            row(f"{name}: one scored pose per call, median CPU", one_scored["median"], "us", one_goal,
                wall_us=one_scored["wall"]),
            row(f"{name}: batch of {BATCH}, evaluations per CPU s", batch.pop("value"), "1/s",
                f"goal >= {GOAL_PER_S}/s; diss. 490/s", **batch),
            row(f"{name}: batch of {BATCH}, all scored, evaluations per CPU s", scored.pop("value"), "1/s",
                f"goal >= {GOAL_PER_S}/s", **scored),
            row(f"{name}: batch of {BIG_BATCH}, evaluations per CPU s", big.pop("value"), "1/s", "diss. 490/s", **big),
        ]
        notes.append(f"{name}: {mix['collision']:.0%} collide, {mix['missing']:.0%} miss, {mix['scored']:.0%} scored")

    mask = spoon()
    poses = random_poses(mask, N_REFERENCE, seed=2)
    reference_s = best_time_s(lambda: evaluate_reference(mask, poses, R_PX, W_PX, N_LINES), 2)
    same = bool(np.allclose(evaluate_batch(mask, poses, R_PX, W_PX, N_LINES).score,
                            evaluate_reference(mask, poses, R_PX, W_PX, N_LINES).score, atol=1e-9))
    rows.append(row(f"spoon: reference per evaluation ({N_REFERENCE} poses)", reference_s / N_REFERENCE * 1e6, "us",
                    f"diss. {ANCHOR_MS * 1000:.0f} us", batch_equals_reference=same))
    for r in SWEEP_R_PX:
        sweep_poses = random_poses(mask, SWEEP_POSES, seed=r)
        for n in SWEEP_N:
            seconds = best_time_s(lambda: evaluate_batch(mask, sweep_poses, r, W_PX, n), 3)
            rows.append(row(f"spoon: batch per evaluation r={r} n={n}", seconds / SWEEP_POSES * 1e6, "us", "Fig. 3.14",
                            r_px=r, n_lines=n))

    text = (f"One core ({pinning}); least CPU time of {REPEATS} runs (this thread's CPU time: the cost on its core; "
            f"the least wall time, which also holds other processes' turns on a shared core, is in wall_*; one-pose "
            f"rows: the median over {ONE_POSE_SAMPLES} poses of each pose's least time of {ONE_POSE_REPEATS}). Poses uniform in the object's bounding box, theta in [0, pi). "
            + "; ".join(notes) + f". Batch equals reference on {N_REFERENCE} spoon poses: {same}. "
            f"Sweep: w = {W_PX} px, {SWEEP_POSES} poses per cell.")
    write_results("quality", rows, text)
    print(text)


if __name__ == "__main__":
    main()
