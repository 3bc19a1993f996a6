"""The model-free backend at a user's click (``Segmenter.segment_at``), at three frame sizes.

Run as ``python -m bench vision_click``. Simulated cluttered scenes of touching objects (the scenes
and views of ``bench/vision.py``, fewer of them) rendered at 320x240, 640x480 and 1280x720 (see
SIZES); every visible object is clicked at its most interior
pixel. Rows: the time per click (wall and CPU seconds: the CPU time is what the click costs on an
otherwise idle machine, the wall time what it took on this one, shared with other work) and the
mean IoU of the selected mask. The issue's targets: <= 0.3 s per click at 640x480 and <= 0.6 s at
1280x720 on 2 cores; before issue 12 a 1280x720 frame took about 5 s. The real frames in
``../shared/realframes`` (unlabelled, 640x480), when present, add a row of time per click on a grid
of clicks over each frame.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from bench.common import row, write_results
from bench.vision import _views
from schemas.sensing import Intrinsics
from services.sim.evaluation import clicked_ious
from services.sim.world import SimWorld
from services.vision.replay import Replay
from services.vision.segmentation import make_segmenter

SEEDS = range(200, 206)
#: (width, height, focal length px): 640x480 is the simulated D435's, 320x240 the same field of view,
#: 1280x720 a D435 colour camera's wide mode (fx about 920 px: 69 deg across).
SIZES = ((320, 240, 307.5), (640, 480, 615.0), (1280, 720, 920.0))
REAL_FRAMES = Path(__file__).resolve().parents[1] / ".." / "shared" / "realframes"
REAL_GRID_PX = 160               # clicks every 160 px each way on a real frame (12 per 640x480 frame)


def _timed(segmenter, frame, times: list[tuple[float, float]]):
    def at(pixel_uv):
        w0, c0 = time.perf_counter(), time.process_time()
        out = segmenter.segment_at(frame, pixel_uv)
        times.append((time.perf_counter() - w0, time.process_time() - c0))
        return out
    return at


def _size_rows(segmenter, width: int, height: int, f_px: float) -> list[dict]:
    k = Intrinsics(width_px=width, height_px=height, fx_px=f_px, fy_px=f_px, cx_px=width / 2, cy_px=height / 2)
    times: list[tuple[float, float]] = []
    ious: list[float] = []
    with SimWorld(intrinsics=k) as world:
        segmenter.segment_at(world.capture(1)[0], (width / 2, height / 2))          # warm up
        for _, _, frame, ids in _views(world, np.random.default_rng(0), SEEDS):
            ious += [c.iou for c in clicked_ious(_timed(segmenter, frame, times), ids)]
    wall, cpu = np.asarray(times).T
    size = f"{width}x{height}"
    target = {"640x480": "issue 12: <= 0.3 s", "1280x720": "issue 12: <= 0.6 s (5 s before)"}.get(size, "")
    return [row(f"segment_at one click, {size}, median wall", np.median(wall), "s", target, n=len(wall)),
            row(f"segment_at one click, {size}, median CPU", np.median(cpu), "s", target, n=len(cpu)),
            row(f"segment_at one click, {size}, p95 wall", np.percentile(wall, 95), "s", "", n=len(wall)),
            row(f"mean IoU of clicked objects, {size}", np.mean(ious), "", "640x480 whole-frame: 0.94", n=len(ious))]


def _real_rows(segmenter) -> list[dict]:
    folders = sorted(REAL_FRAMES.glob("*/camera.json"))
    times: list[tuple[float, float]] = []
    for camera in folders:
        replay = Replay(camera.parent)
        frame = replay.frame(replay.numbers[0])
        h, w = frame.shape
        at = _timed(segmenter, frame, times)
        for v in range(REAL_GRID_PX // 2, h, REAL_GRID_PX):
            for u in range(REAL_GRID_PX // 2, w, REAL_GRID_PX):
                at((u, v))
    if not times:
        return []
    wall, cpu = np.asarray(times).T
    return [row("segment_at one click, real 640x480 frames, median wall", np.median(wall), "s", "", n=len(wall)),
            row("segment_at one click, real 640x480 frames, median CPU", np.median(cpu), "s", "", n=len(cpu))]


def main() -> None:
    segmenter = make_segmenter("model_free")
    rows = []
    for width, height, f_px in SIZES:
        rows += _size_rows(segmenter, width, height, f_px)
    rows += _real_rows(segmenter)
    write_results("vision_click", rows, notes=f"2 cores shared with other work (wall) and CPU time per click; "
                                              f"simulated touching clutter, {len(SEEDS)} scenes x 2 views per size")


if __name__ == "__main__":
    main()
