"""Vision benchmark (dissertation ch. 4): every segmentation backend side by side, at the user's click.

Run as ``python -m bench.vision``; both CPU cores (the issue's targets are for 2 cores), every
backend on the same frames in the same run, so their ratios compare. Each visible object is
clicked at its most interior pixel and segmented there (``Segmenter.segment_at``, then the
user-point filter of sec. 4.2); the IoU of the selected mask with the ground truth (0 when nothing
was selected) and the time per click (wall, and CPU seconds of all threads: what the click costs
an otherwise idle machine) are reported for

* **our renders**: the simulated world's D435 frames of touching clutter (random views over the
  table, ``_views``) at 320x240, 640x480 and 1280x720; at 640x480 also with depth 3x noisier and
  shifted 2 px against the colour image (a worse sensor and calibration), and with touching objects
  all of one colour (only geometry separates them);
* **held-back generated scenes** (and scenes 40-99 at 640x480 apart, which judge the hybrid
  backend: its thresholds were chosen on the first 40 and our renders at 640x480):
  ``python -m services.sim generate``'s domain-randomized scenes
  of seed 1 (training uses seed 0), at 640x480 and 1280x720: other tables, rooms, robot-like
  structures, camera heights and tilts, D435- and Kinect-like depth;

and for the model-free backend how often its shape class fits the object. Rows end with the
ratio of each backend's time per click to the model-free one's.
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import replace

import numpy as np

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from bench.common import row, write_results
from schemas.sensing import Intrinsics
from services.core.frames import RGBD
from services.sim.camera import DepthNoise
from services.sim.evaluation import EXPECTED_CLASSES, clicked_ious, look_at, touching_scene
from services.sim.objects import LIBRARY, make_object
from services.sim.randomized import SceneGenerator
from services.sim.world import CommandError, SimWorld
from services.vision.segmentation import BACKENDS, make_segmenter
from services.vision.segmentation.scoring import MIN_CLICKABLE_PX
from services.vision.segmentation.train import scene_frame

SEEDS = range(200, 212)          # scenes of our renders
OBJECTS_PER_SCENE = (4, 7)       # drawn uniformly in [4, 7)
VIEWS_PER_SCENE = 2
VIEW_ELEVATION_DEG = (45.0, 88.0)
VIEW_DISTANCE_M = (0.3, 0.5)
#: (width, height, focal length px): 640x480 is the simulated D435's, 320x240 the same field of view,
#: 1280x720 a D435 colour camera's wide mode (fx about 920 px: 69 deg across).
SIZES = ((640, 480, 615.0), (320, 240, 307.5), (1280, 720, 920.0))
#: Scenes where every object has one colour (drawn per scene): only geometry separates them.
ONE_COLOUR_SEEDS = range(300, 306)
SOLIDS = ("box_cube", "box_tall", "box_small", "box_flat", "can", "bottle", "bottle_small", "cup", "mug", "glass",
          "bowl", "tennis_ball", "orange", "tape_roll")
NOISE_SCALE, MISREGISTRATION_PX = 3.0, 2
#: Held-back generated scenes: seed 1 (the training set is seed 0), the first N at each size.
HELDBACK_SEED = 1
HELDBACK_SCENES = {(640, 480): 40, (1280, 720): 12}
#: More held-back scenes at 640x480, reported apart: the hybrid backend's thresholds were chosen on
#: the first 40 and our renders at 640x480, so these (and the other sizes and sensors) judge it.
HELDBACK_JUDGE = range(40, 100)
JUDGE_SUBSET = f"held-back generated 640x480, scenes {HELDBACK_JUDGE.start}-{HELDBACK_JUDGE.stop - 1}"
IOU_ANCHOR = "before issue 12: 0.94 (whole-frame model-free, our renders)"
TARGETS = {(640, 480): "issue 12: <= 0.3 s (learned)", (1280, 720): "issue 12: <= 0.6 s (learned)"}


def _views(world: SimWorld, rng: np.random.Generator, seeds=SEEDS, one_colour: bool = False):
    """(object names, frame, its instance ids) of one view, for every scene and view."""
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
            yield [g.name for g in gt], frame, ids


def _worse_sensor(frame: RGBD, rng: np.random.Generator) -> RGBD:
    """The frame with depth noise NOISE_SCALE times the simulated D435's and the depth image shifted."""
    z = frame.depth_m
    sigma = DepthNoise().sigma_m(z) * (NOISE_SCALE ** 2 - 1) ** 0.5     # adds to the noise already there
    noisy = np.where(z > 0, np.round((z + rng.standard_normal(z.shape) * sigma) / 1e-3) * 1e-3, 0)
    return replace(frame, depth_m=np.roll(noisy, MISREGISTRATION_PX, axis=1).astype(np.float32))


class Clicks:
    """Every backend clicked on the same frames: IoUs, class names and times per click, per backend and set."""

    def __init__(self, backends: dict):
        self.backends = backends
        self.ious: dict[tuple[str, str], list[float]] = {}
        self.times: dict[tuple[str, str], list[tuple[float, float]]] = {}
        self.classes: dict[str, list[tuple[str, str]]] = {name: [] for name in backends}

    def run(self, subset: str, frame: RGBD, ids: np.ndarray, names: list[str] | None = None) -> None:
        min_px = int(MIN_CLICKABLE_PX * ids.size / (640 * 480))     # the same share of any image
        for name, segmenter in self.backends.items():
            times = self.times.setdefault((name, subset), [])

            def at(pixel_uv, segmenter=segmenter, times=times):
                w0, c0 = time.perf_counter(), time.process_time()
                out = segmenter.segment_at(frame, pixel_uv)
                times.append((time.perf_counter() - w0, time.process_time() - c0))
                return out

            for c in clicked_ious(at, ids, min_px=min_px):
                self.ious.setdefault((name, subset), []).append(c.iou)
                if names is not None:
                    self.classes[name].append((names[c.object_id - 1], c.class_name))

    def rows(self, subset: str, target: str = "") -> list[dict]:
        out = []
        for name in self.backends:
            ious, times = self.ious.get((name, subset), []), self.times.get((name, subset), [])
            if not ious:
                continue
            wall, cpu = np.asarray(times).T
            out += [row(f"{name}: mean IoU of clicked objects, {subset}", np.mean(ious), "", IOU_ANCHOR, n=len(ious)),
                    row(f"{name}: share of clicks with IoU >= 0.75, {subset}", np.mean(np.asarray(ious) >= 0.75), "",
                        "", n=len(ious)),
                    row(f"{name}: time per click, {subset}, median wall / CPU", np.median(wall), "s", target,
                        n=len(wall), cpu_s=float(np.median(cpu)))]
        base = self.times.get(("model_free", subset))
        for name in self.backends:
            if name != "model_free" and base and self.times.get((name, subset)):
                out.append(row(f"{name} / model_free time per click, {subset}",
                               np.median(np.asarray(self.times[(name, subset)])[:, 0]) / np.median(np.asarray(base)[:, 0]),
                               "", "same run, same frames", n=len(self.times[(name, subset)])))
        return out


def _generated(width: int, height: int, scenes: range):
    """(frame with its camera pose, instance ids) of the held-back generated scenes of that range."""
    with SceneGenerator(width, height) as gen:
        for i in scenes:
            s = gen.scene(HELDBACK_SEED, i)
            arrays = {"K": s.K, "color_rgb": s.color_rgb, "depth_m": s.depth_m, "T_base_cam": s.T_base_cam}
            yield scene_frame(arrays, with_pose=True), s.instance_ids.astype(np.int32)


def _class_rows(pairs: list[tuple[str, str]]) -> list[dict]:
    """How often the model-free shape class fits the object, and each class's precision."""
    fits = [predicted in EXPECTED_CLASSES.get(obj, ()) for obj, predicted in pairs]
    predicted, right = Counter(), Counter()
    for (obj, name), ok in zip(pairs, fits):
        predicted[name] += 1
        right[name] += ok
    missed = predicted.pop("", 0)
    rows = [row("model_free: shape class fits the object (clicked objects, our renders)", np.mean(fits), "", "",
                n=len(fits)),
            row("model_free: clicks that selected no instance (our renders)", missed / max(len(fits), 1), "", "",
                n=len(fits))]
    return rows + [row(f"  precision of class '{name}'", right[name] / predicted[name], "", "", n=predicted[name])
                   for name in sorted(predicted)]


def main() -> None:
    backends = {name: make_segmenter(name) for name in sorted(BACKENDS)}
    clicks = Clicks(backends)
    rng = np.random.default_rng(0)
    for width, height, f_px in SIZES:
        k = Intrinsics(width_px=width, height_px=height, fx_px=f_px, fy_px=f_px, cx_px=width / 2, cy_px=height / 2)
        subset = f"our renders {width}x{height}"
        with SimWorld(intrinsics=k) as world:
            warm = world.capture(1)[0]
            for segmenter in backends.values():
                segmenter.segment_at(warm, (width / 2, height / 2))
            for names, frame, ids in _views(world, np.random.default_rng(0)):
                clicks.run(subset, frame, ids, names if width == 640 else None)
                if width == 640:
                    clicks.run("our renders 640x480, worse sensor", _worse_sensor(frame, rng), ids)
            if width == 640:
                for _, frame, ids in _views(world, np.random.default_rng(1), ONE_COLOUR_SEEDS, one_colour=True):
                    clicks.run("our renders 640x480, one colour", frame, ids)
    for (width, height), n in HELDBACK_SCENES.items():
        for frame, ids in _generated(width, height, range(n)):
            clicks.run(f"held-back generated {width}x{height}", frame, ids)
    for frame, ids in _generated(640, 480, HELDBACK_JUDGE):
        clicks.run(JUDGE_SUBSET, frame, ids)

    rows = []
    for width, height, _ in SIZES:
        rows += clicks.rows(f"our renders {width}x{height}", TARGETS.get((width, height), ""))
        if width == 640:
            rows += clicks.rows("our renders 640x480, worse sensor") + clicks.rows("our renders 640x480, one colour")
    for width, height in HELDBACK_SCENES:
        rows += clicks.rows(f"held-back generated {width}x{height}", TARGETS.get((width, height), ""))
    rows += clicks.rows(JUDGE_SUBSET)
    if "model_free" in backends:
        rows += _class_rows(clicks.classes["model_free"])
    write_results("vision", rows, notes=f"both cores, backends {', '.join(backends)} on the same frames; our renders: "
                  f"{len(SEEDS)} scenes x {VIEWS_PER_SCENE} views of {OBJECTS_PER_SCENE[0]}-{OBJECTS_PER_SCENE[1] - 1} "
                  f"touching objects per size; held-back generated scenes: seed {HELDBACK_SEED}, "
                  f"{', '.join(f'{n} at {w}x{h}' for (w, h), n in HELDBACK_SCENES.items())}, and scenes "
                  f"{HELDBACK_JUDGE.start}-{HELDBACK_JUDGE.stop - 1} at 640x480 apart (the hybrid's thresholds were "
                  f"chosen on the first 40 at 640x480 and our renders at 640x480); clicks at each visible "
                  f"object's most interior pixel")


if __name__ == "__main__":
    main()
