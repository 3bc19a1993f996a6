"""Vision benchmark (dissertation ch. 4) on one CPU core: segmentation so far.

Run as ``python -m bench.vision``. Simulated 640x480 frames (services.sim) of cluttered scenes where
the objects touch (each slid against the others), seen from random views over the table; none of
these scenes is a test scene.

Rows of :func:`segmentation_rows`: time to segment one frame and a 5-frame burst with the user-point
filter and the voting (sec. 4.2); the mean IoU of the mask selected at each visible object's
centre, against the issue's reference on a real cluttered frame (plane fit + clustering 0.3;
cuts + colour watershed + GrabCut 0.75-0.8); the same with depth 3x noisier and shifted 2 px
against the colour image (a worse sensor and calibration), and for scenes whose objects all have
one colour (only geometry separates them); how often the shape class fits the
object, and each class's precision (``shape_classes.CLASS_RELIABILITY`` comes from this table).
"""
from __future__ import annotations

import os
import time
from collections import Counter
from dataclasses import replace

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from bench.common import row, write_results
from services.sim.camera import DepthNoise
from services.sim.objects import LIBRARY, make_object
from services.sim.world import CommandError, SimWorld
from services.sim.evaluation import EXPECTED_CLASSES, click_points, clicked_ious, look_at, touching_scene
from services.vision.segmentation import make_segmenter
from services.vision.selection import VOTING_FRAMES, select_and_vote

SEEDS = range(200, 215)          # scenes
OBJECTS_PER_SCENE = (4, 7)       # drawn uniformly in [4, 7)
VIEWS_PER_SCENE = 2
VIEW_ELEVATION_DEG = (45.0, 88.0)
VIEW_DISTANCE_M = (0.3, 0.5)
BURST_SCENES = 3                 # scenes whose 5-frame burst is timed
#: Scenes where every object has one colour (drawn per scene): only geometry separates them.
ONE_COLOUR_SEEDS = range(300, 306)
SOLIDS = ("box_cube", "box_tall", "box_small", "box_flat", "can", "bottle", "bottle_small", "cup", "mug", "glass",
          "bowl", "tennis_ball", "orange", "tape_roll")
NOISE_SCALE, MISREGISTRATION_PX = 3.0, 2
IOU_ANCHOR = "issue 6, real frame: plane + clustering 0.3; cuts + watershed + GrabCut 0.75-0.8"


def one_core() -> str:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cv2.setNumThreads(1)
    threadpool_limits(1)
    return "one CPU core (sched_setaffinity, threadpoolctl, cv2.setNumThreads(1))"


def _views(world: SimWorld, rng: np.random.Generator, seeds=SEEDS, one_colour: bool = False):
    """(seed, object names, frame, its instance ids) of one view, for every scene and view."""
    names = SOLIDS if one_colour else sorted(LIBRARY)
    for seed in seeds:
        objects = list(rng.choice(names, int(rng.integers(*OBJECTS_PER_SCENE)), replace=False))
        if one_colour:
            rgba = (*rng.uniform(0.2, 0.95, 3), 1.0)
            objects = [replace(make_object(name, rng), rgba=rgba) for name in objects]
        try:
            gt = touching_scene(world, seed, objects)
        except CommandError:                      # too many large objects for the region: skip the draw
            continue
        center = np.mean([g.bounds_base.mean(axis=0) for g in gt], axis=0) * [1, 1, 0]
        for _ in range(VIEWS_PER_SCENE):
            el, az = np.radians(rng.uniform(*VIEW_ELEVATION_DEG)), rng.uniform(-np.pi, np.pi)
            eye = center + rng.uniform(*VIEW_DISTANCE_M) * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                                                     np.sin(el)])
            try:
                world.move_to(look_at(eye, center, world.T_gripper_cam), 0.5)
            except CommandError:                  # out of the arm's workspace: another view
                continue
            world.run_until_idle()
            (frame,), (ids,) = world.capture_with_ids(1)
            yield seed, [g.name for g in gt], frame, ids


def _one_colour_ious(world: SimWorld, segmenter, rng: np.random.Generator) -> list[float]:
    out = []
    for _, _, frame, ids in _views(world, rng, ONE_COLOUR_SEEDS, one_colour=True):
        out += [c.iou for c in clicked_ious(segmenter.segment(frame), ids)]
    return out


def _worse_sensor(frame, rng: np.random.Generator):
    """The frame with depth noise NOISE_SCALE times the simulated D435's and the depth image shifted."""
    z = frame.depth_m
    sigma = DepthNoise().sigma_m(z) * (NOISE_SCALE ** 2 - 1) ** 0.5     # adds to the noise already there
    noisy = np.where(z > 0, np.round((z + rng.standard_normal(z.shape) * sigma) / 1e-3) * 1e-3, 0)
    return replace(frame, depth_m=np.roll(noisy, MISREGISTRATION_PX, axis=1).astype(np.float32))


def segmentation_rows() -> list[dict]:
    segmenter = make_segmenter()
    rng = np.random.default_rng(0)
    times_s, ious, ious_worse, bursts_s = [], [], [], []
    predicted, right, fits = Counter(), Counter(), []
    with SimWorld() as world:
        segmenter.segment(world.capture(1)[0])                            # warm up
        for seed, names, frame, ids in _views(world, rng):
            t0 = time.perf_counter()
            instances = segmenter.segment(frame)
            times_s.append(time.perf_counter() - t0)
            for c in clicked_ious(instances, ids):
                name = names[c.object_id - 1]
                ious.append(c.iou)
                ok = c.class_name in EXPECTED_CLASSES.get(name, ())
                fits.append(ok)
                predicted[c.class_name] += 1
                right[c.class_name] += ok
            worse = segmenter.segment(_worse_sensor(frame, rng))
            ious_worse += [c.iou for c in clicked_ious(worse, ids)]
        ious_one_colour = _one_colour_ious(world, segmenter, rng)
        for seed in list(SEEDS)[:BURST_SCENES]:
            touching_scene(world, seed, ["mug", "cell_phone", "box_cube", "banana", "tennis_ball"])
            frames, ids = world.capture_with_ids(VOTING_FRAMES)
            pixel = next(iter(click_points(ids[0]).values()))
            t0 = time.perf_counter()
            select_and_vote([segmenter.segment(f) for f in frames], pixel)
            bursts_s.append(time.perf_counter() - t0)
    t_ms, b_ms = np.asarray(times_s) * 1e3, np.asarray(bursts_s) * 1e3
    rows = [
        row("segment one 640x480 frame, median", np.median(t_ms), "ms", "", n=len(t_ms)),
        row("segment one 640x480 frame, p95", np.percentile(t_ms, 95), "ms", "", n=len(t_ms)),
        row(f"{VOTING_FRAMES}-frame burst: segment + user point + vote, median", np.median(b_ms), "ms",
            "sec. 4.2 batch input of 5 frames", n=len(b_ms)),
        row("mean IoU of clicked objects, touching clutter", np.mean(ious), "", IOU_ANCHOR, n=len(ious)),
        row("median IoU of clicked objects, touching clutter", np.median(ious), "", "", n=len(ious)),
        row("share of clicked objects with IoU >= 0.75", np.mean(np.asarray(ious) >= 0.75), "", "", n=len(ious)),
        row(f"mean IoU, depth noise x{NOISE_SCALE:g} and {MISREGISTRATION_PX} px misregistration", np.mean(ious_worse),
            "", IOU_ANCHOR, n=len(ious_worse)),
        row("mean IoU, touching objects all of one colour", np.mean(ious_one_colour), "", IOU_ANCHOR,
            n=len(ious_one_colour)),
        row("shape class fits the object (clicked objects)", np.mean(fits), "", "", n=len(fits)),
    ]
    missed = predicted.pop("", 0)             # the click selected no instance
    rows.append(row("clicks that selected no instance", missed / max(len(fits), 1), "", "", n=len(fits)))
    rows += [row(f"  precision of class '{name}'", right[name] / predicted[name], "", "", n=predicted[name])
             for name in sorted(predicted)]
    return rows


def main() -> None:
    notes = one_core()
    rows = segmentation_rows()
    write_results("vision", rows, notes=f"{notes}; simulated D435 640x480 frames, {len(SEEDS)} scenes x "
                                        f"{VIEWS_PER_SCENE} views of {OBJECTS_PER_SCENE[0]}-{OBJECTS_PER_SCENE[1] - 1} "
                                        f"touching objects; clicks at each visible object's most interior pixel")


if __name__ == "__main__":
    main()
