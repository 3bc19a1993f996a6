"""Bench of the grasp quality measure (dissertation chapter 3) on ONE CPU core.

    python -m bench.quality

Evaluations per second for 10,000 random poses on a 640 x 480 silhouette (r = 120 px, w = 20 px,
n = 10), batch vs the one-pose-at-a-time reference (run on fewer poses, per evaluation), against
the dissertation's 2.04 ms per evaluation (490/s; sec. 8.1.2, Python on an i7-8750H) and the goal
of >= 50,000/s; then the cost over the open width r and the line count n, like Fig. 3.14.
Poses are drawn inside the object's bounding box, as the dissertation drew its candidates (8.1.1).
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
N_POSES = 10_000
N_REFERENCE = 400
REPEATS = 5
R_PX, W_PX, N_LINES = 120, 20, 10
SWEEP_R_PX = (40, 80, 120, 160, 200)
SWEEP_N = (1, 5, 10, 20)
SWEEP_POSES = 5_000
SWEEP_REFERENCE = (40, 120, 200), (1, 10, 20), 100  # r values, n values, poses


def spoon_silhouette() -> np.ndarray:
    """A 640 x 480 mask: a long thin handle and an oval head (the object kind of Fig. 3.7)."""
    mask = np.zeros((480, 640), np.uint8)
    cv2.line(mask, (150, 380), (430, 170), 1, 16)
    cv2.ellipse(mask, (470, 140), (55, 35), -37, 0, 360, 1, -1)
    return mask


def random_poses(mask: np.ndarray, count: int, seed: int) -> np.ndarray:
    rows, cols = np.nonzero(mask)
    rng = np.random.default_rng(seed)
    xs = rng.uniform(cols.min(), cols.max(), count)
    ys = rng.uniform(rows.min(), rows.max(), count)
    return np.column_stack([xs, ys, rng.uniform(0, math.pi, count)])


def best_time_s(fn, repeats: int) -> float:
    """Least wall time of ``repeats`` runs: the machine's other load only ever adds time."""
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    pinning = one_core()
    mask = spoon_silhouette()
    poses = random_poses(mask, N_POSES, seed=0)

    q = evaluate_batch(mask, poses, R_PX, W_PX, N_LINES)
    batch_s = best_time_s(lambda: evaluate_batch(mask, poses, R_PX, W_PX, N_LINES), REPEATS)
    reference_s = best_time_s(lambda: evaluate_reference(mask, poses[:N_REFERENCE], R_PX, W_PX, N_LINES), 2)
    reference = evaluate_reference(mask, poses[:N_REFERENCE], R_PX, W_PX, N_LINES)
    same = np.allclose(q.score[:N_REFERENCE], reference.score, atol=1e-9)
    batch_rate, reference_rate = N_POSES / batch_s, N_REFERENCE / reference_s
    # The worst case: every pose scored (no early exit at a collision or a miss).
    pool = random_poses(mask, 8 * N_POSES, seed=1)
    pool_q = evaluate_batch(mask, pool, R_PX, W_PX, N_LINES)
    scored = pool[~pool_q.collision & ~pool_q.missing][:N_POSES]
    scored_s = best_time_s(lambda: evaluate_batch(mask, scored, R_PX, W_PX, N_LINES), REPEATS)
    mix = dict(
        collision=float(q.collision.mean()),
        missing=float(q.missing.mean()),
        scored=float((~q.collision & ~q.missing).mean()),
    )
    setting, goal = f"r={R_PX} w={W_PX} n={N_LINES}", f"goal >= {GOAL_PER_S}/s"
    rows = [
        row(f"batch evaluations/s ({setting}, {N_POSES} poses)", batch_rate, "1/s", f"{goal}; diss. 490/s", **mix),
        row("batch time per evaluation", batch_s / N_POSES * 1e6, "us", f"diss. {ANCHOR_MS * 1000:.0f} us"),
        row(f"batch evaluations/s, all {len(scored)} poses scored", len(scored) / scored_s, "1/s", goal),
        row(f"reference evaluations/s ({N_REFERENCE} poses)", reference_rate, "1/s", "diss. 490/s"),
        row("reference time per evaluation", reference_s / N_REFERENCE * 1e6, "us", f"diss. {ANCHOR_MS * 1000:.0f} us"),
        row("batch speed-up over the dissertation", batch_rate * ANCHOR_MS / 1000, "x", "2.04 ms/eval"),
        row("batch speed-up over the reference", batch_rate / reference_rate, "x", ""),
    ]

    for r in SWEEP_R_PX:
        sweep_poses = random_poses(mask, SWEEP_POSES, seed=r)
        for n in SWEEP_N:
            seconds = best_time_s(lambda: evaluate_batch(mask, sweep_poses, r, W_PX, n), 3)
            us = seconds / SWEEP_POSES * 1e6
            rows.append(row(f"batch per evaluation r={r} n={n}", us, "us", "Fig. 3.14", r_px=r, n_lines=n))
    r_values, n_values, count = SWEEP_REFERENCE
    for r in r_values:
        sweep_poses = random_poses(mask, count, seed=r)
        for n in n_values:
            seconds = best_time_s(lambda: evaluate_reference(mask, sweep_poses, r, W_PX, n), 1)
            us = seconds / count * 1e6
            rows.append(row(f"reference per evaluation r={r} n={n}", us, "us", "Fig. 3.14", r_px=r, n_lines=n))

    notes = (
        f"One core ({pinning}); best of {REPEATS} runs. Poses uniform in the object's bounding box, theta in [0, pi): "
        f"{mix['collision']:.0%} collide, {mix['missing']:.0%} miss, {mix['scored']:.0%} are scored. "
        f"Batch equals reference on the first {N_REFERENCE} poses: {same}. "
        f"Sweep: w = {W_PX} px, {SWEEP_POSES} poses per batch cell."
    )
    write_results("quality", rows, notes)
    print(notes)


if __name__ == "__main__":
    main()
