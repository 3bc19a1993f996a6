"""Sec. 8.3 of the dissertation: detector-only vs HitL (refined) grasps on identical resets.

Each scene is a seeded reset of the simulated world (one object, or a small clutter with the
target first). The robot's own code runs in process, called the way the workflow of Fig. 7.1
(``services/orchestrator/workflow.py``) calls it over Zenoh, each service with its deployed
settings (``deploy/system.toml``):

* scan: the motion service's view poses 0 (a burst of 5 frames) and 1 (one frame);
* the user's click: the interior point of the target in view 0 (from ground truth, as ``hitl demo``
  simulates the user);
* detect: the detect service's handler on view 0 at the click; no grasp (the dissertation's group 1,
  objects under 2 cm): the vision service's segmentation voted over the burst, and path b1 refines
  the default top-down grasp on the mask's silhouette (sec. 8.3.1 step 7);
* fuse: ``vision/scene`` on both views (with the mask on path b1); refine: ``refine/grasp``'s handler;
* trials: the scene is reset again for each grasp and ``run_trial`` executes it with the motion
  service's grasp execution (sec. 8.3.1 steps 8-10). Detector-only executes the detector's best
  grasp, HitL the refined one.

Reported as sec. 8.3.2: held (measured) and observed unstable per group and object; paired
Wilcoxon signed-rank tests of translation, rotation and tilt over the scenes where both grasps ran;
the case-wise counts (both held, only HitL, only detector, neither; fewer movements on 3, 2, 1, 0
measures); and the cause of every failed pick.
"""
from __future__ import annotations

import json
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from experiments.report import EvalSettings, Section
from experiments.score_vs_physics import scanned_objects

#: [diss. 8.3.2] group 1: objects under 2 cm tall that the baseline detector finds no grasp for.
THIN = ("spoon", "toothbrush", "cell_phone")
#: The quick run's scenes: one of group 1 (path b1), one box (path a), one scanned mesh.
QUICK_OBJECTS = ("spoon", "box_cube", "YcbPear")


@dataclass(frozen=True)
class HitlParams:
    """How many scenes the experiment runs and how it compares two movements."""

    seeds_per_object: int = 2           # [choice] single-object scenes per object (the diss.: 10 per object;
                                        # 2 x 28 objects keep the run within minutes on 2 cores)
    thin_seeds: int = 4                 # [choice] group 1 gets more: its bar is a rate (>= 90 %)
    clutter_scenes: int = 12            # [choice] scenes of 2-3 objects, the target first
    clutter_objects: tuple[int, int] = (2, 3)
    equal_translation_m: float = 0.0002  # [choice] movements closer than this count as equal in the case-wise
    equal_rotation_rad: float = float(np.radians(0.2))  # counts: below what the card resolves after
    equal_tilt_m: float = 0.0002        # settling noise (the diss. drew points with a pen)

    def __post_init__(self) -> None:
        for name in ("seeds_per_object", "thin_seeds", "clutter_scenes"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        lo, hi = self.clutter_objects
        if not 2 <= lo <= hi <= 6:
            raise ValueError(f"clutter_objects must be 2 <= lo <= hi <= 6, got {self.clutter_objects}")
        for name in ("equal_translation_m", "equal_rotation_rad", "equal_tilt_m"):
            if not 0 <= getattr(self, name) < 0.01:
                raise ValueError(f"{name} must be in [0, 0.01), got {getattr(self, name)}")


QUICK = HitlParams(seeds_per_object=1, thin_seeds=1, clutter_scenes=0)


@dataclass(frozen=True)
class Scene:
    index: int
    objects: tuple[str, ...]            # the target first
    seed: int
    group: str


@dataclass
class Attempt:
    """One system's grasp in one scene: the trial, or why there was none; and the cause of a failure."""

    trial: dict | None = None           # services.sim.trial.TrialResult as a dict
    cause: str | None = None            # None: held steadily (an observed success)

    @property
    def held(self) -> bool:
        return self.trial is not None and bool(self.trial["success"])


@dataclass
class Outcome:
    scene: Scene
    path: str                           # a, b1, b2 (Fig. 7.1), or "failed" (the target not in view 0)
    detector: Attempt
    hitl: Attempt
    warnings: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    error: str | None = None            # the pipeline stopped here


# ------------------------------------------------------------------------------------------------
# The scenes


def group_of(name: str, category: str) -> str:
    if name in THIN:
        return "1: thin"
    return {"mesh": "scanned", "thin_flat": "marker"}.get(category, category)


def make_scenes(settings: EvalSettings, params: HitlParams, user: dict) -> list[Scene]:
    """The scenes of a run: the list depends only on the seed and the objects, and each scene's seed
    on (settings.seed, its index)."""
    from services.sim.objects import LIBRARY, make_object

    names = list(QUICK_OBJECTS) if settings.quick else [*LIBRARY, *user]
    names += [o for o in settings.objects if o not in names]
    category = {n: make_object(n, np.random.default_rng(0), user).category for n in names}
    scenes: list[Scene] = []
    for n in names:
        for k in range(params.thin_seeds if n in THIN else params.seeds_per_object):
            scenes.append(Scene(len(scenes), (n,), _seed(settings.seed, len(scenes)), group_of(n, category[n])))
    rng = np.random.default_rng([settings.seed, 813])
    pool = [n for n in LIBRARY if n not in THIN] + list(user)
    for _ in range(params.clutter_scenes):
        k = int(rng.integers(params.clutter_objects[0], params.clutter_objects[1] + 1))
        objects = tuple(str(n) for n in rng.choice(pool, size=k, replace=False))
        scenes.append(Scene(len(scenes), objects, _seed(settings.seed, len(scenes)), "clutter"))
    return scenes


def _seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0] % 2**31)


# ------------------------------------------------------------------------------------------------
# The pipeline: one per worker process


class Pipeline:
    """The robot's services with their deployed settings, in process, on one simulated world."""

    def __init__(self, user: dict) -> None:
        from services.common.config import load_settings
        from services.detect.wiring import Detect, DetectConfig
        from services.motion.wiring import MotionConfig
        from services.orchestrator.system import load_system
        from services.refine.wiring import RefineConfig
        from services.sim.serve import SimConfig
        from services.sim.world import SimWorld
        from services.vision.wiring import VisionConfig

        system = load_system()
        settings = {name: entry.settings_paths for name, entry in system.services.items()}
        self.vision = load_settings(VisionConfig, settings["vision"])
        self.detect_config = load_settings(DetectConfig, settings["detect"])
        self.refine = load_settings(RefineConfig, settings["refine"])
        self.motion = load_settings(MotionConfig, settings["motion"])
        sim = load_settings(SimConfig, settings["sim"])
        self.detector = Detect.from_config(self.detect_config)
        self.segmenter = self.vision.make_segmenter()
        self.graspable = list(self.vision.graspable or self.segmenter.classes)
        self.world = SimWorld(arm=sim.arm, user_objects=user)

    def run(self, scene: Scene) -> Outcome:
        """The scene through Fig. 7.1's paths a / b1 / b2, then both grasps on identical resets. A stage
        that answers a typed error ends HitL's pick with that stage's cause, as it ends the workflow's task;
        the detector's grasp, when there is one, still runs."""
        from schemas.errors import HitlError
        from schemas.quality import CameraMask, RefineRequest
        from schemas.vision import VOTING_FRAMES, DetectRequest, SceneRequest
        from services.orchestrator.workflow import points_of, refine_options
        from services.refine import wiring as refine_wiring
        from services.vision import wiring as vision_wiring

        t: dict[str, float] = {}
        views, burst, pixel = self._scan(scene, t)
        if pixel is None:
            why = f"target_not_visible: {scene.objects[0]} has no pixels in view 0"
            return Outcome(scene, "failed", Attempt(cause=why), Attempt(cause=why), seconds=t, error=why)
        messages = [f.to_message() for f in burst[:VOTING_FRAMES]]
        path, initial, stage = "a", None, "detection_failed"
        try:
            with _timed(t, "detect"):
                detected = self.detector.grasps(DetectRequest(frame=messages[0], pixel_uv=pixel))
            initial = detected.grasps[0] if detected.grasps else None
            seg, silhouette = None, None
            if initial is None:
                path, stage = "b1", "perception_failed"
                with _timed(t, "segment"):
                    seg = vision_wiring.segment(pixel, messages, self.segmenter, self.graspable,
                                                self.vision.user_point_radius_px)
                if not seg.found:             # path b2: the user drives the arm; no grasp to compare
                    return Outcome(scene, "b2", Attempt(cause="no_detection"),
                                   Attempt(cause="nothing_segmented (path b2)"), seconds=t)
                seen_in = next(f for f in burst if f.frame_id == seg.frame_id)
                silhouette = CameraMask(mask=seg.mask.astype(np.uint8), intrinsics=seen_in.intrinsics,
                                        T_base_cam=seen_in.to_message().T_base_cam)
            stage = "perception_failed"
            with _timed(t, "fuse"):
                fused = vision_wiring.scene(
                    SceneRequest(views=[f.to_message() for f in views], pixel_uv=pixel,
                                 mask=None if seg is None else seg.mask),
                    views, params=self.vision.fusion)
            stage = "refinement_refused"
            with _timed(t, "refine"):
                # As the workflow does: the detector's options refined in order until one has no warning.
                chosen, tried = refine_options(
                    detected.grasps or [None],
                    lambda grasp: refine_wiring.grasp(
                        RefineRequest(grasp=grasp, object=fused.object, scene=points_of(fused.scene),
                                      silhouette=silhouette, support=fused.support),
                        self.refine.refinement, self.refine.arm.pregrasp_distance_m))
                refined = tried[chosen]
        except HitlError as exc:
            why = f"{stage}: {exc}"
            if initial is not None:
                detector = self._attempt(scene, initial.pose.matrix())
            else:
                detector = Attempt(cause=why if stage == "detection_failed" else "no_detection")
            return Outcome(scene, path, detector, Attempt(cause=why), seconds=t, error=str(exc))
        with _timed(t, "trials"):
            detector = (Attempt(cause="no_detection") if initial is None
                        else self._attempt(scene, initial.pose.matrix()))   # the detector's best, whichever was refined
            hitl = self._attempt(scene, refined.refined.pose.matrix())
        # REFINE's reply names why it kept the initial grasp (issue 13, defect 5); older replies lack it.
        kept = refined.kept_initial
        warnings = list(refined.warnings) + ([f"kept_initial: {kept}"] if kept else []) + \
            ([f"refined option {chosen + 1} of {len(tried)}"] if chosen else [])
        return Outcome(scene, path, detector, hitl, warnings=warnings, seconds=t)

    def _scan(self, scene: Scene, t: dict[str, float]):
        """Both view poses as the motion service moves to them; a burst at the first, one frame at the
        second; the user's click on the target in view 0 (None when it is not in view)."""
        import threading

        from schemas.vision import VOTING_FRAMES
        from services.sim.driver import SimArmDriver
        from services.vision.segmentation.scoring import click_points

        with _timed(t, "scan"):
            self.world.reset(scene.seed, list(scene.objects))
            driver, stop = SimArmDriver(self.world), threading.Event()
            frames, ids = [], []
            for index, n in ((0, VOTING_FRAMES), (1, 1)):
                driver.move_to(_view_pose(self.motion.view_poses[index]), self.motion.view_speed_mps,
                               self.motion.arm.move_timeout_s, stop)
                f, i = self.world.capture_with_ids(n)
                frames += f
                ids += i
        click = click_points(ids[0]).get(1)      # instance 1 is the scene's first object: the target
        burst = frames[:VOTING_FRAMES]
        return [burst[0], frames[VOTING_FRAMES]], burst, None if click is None else (float(click[0]), float(click[1]))

    def _attempt(self, scene: Scene, T_base_gripper: np.ndarray) -> Attempt:
        """The grasp on the scene reset as before (sec. 8.3.1 step 9), executed as the motion service does."""
        from services.sim.trial import failure_reason, run_trial
        from services.sim.world import CommandError

        self.world.reset(scene.seed, list(scene.objects))
        try:
            result = run_trial(self.world, T_base_gripper, seed=scene.seed)
        except CommandError as exc:
            return Attempt(cause=f"unreachable: {exc}")
        return Attempt(trial=asdict(result), cause=failure_reason(result))


class _timed:
    def __init__(self, into: dict[str, float], name: str) -> None:
        self.into, self.name = into, name

    def __enter__(self):
        self.t0 = time.perf_counter()

    def __exit__(self, *exc):
        self.into[self.name] = self.into.get(self.name, 0.0) + time.perf_counter() - self.t0


def _view_pose(view) -> np.ndarray:
    """T_base_gripper of a motion-service view pose, as the motion service builds it."""
    from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Pose

    return Pose(parent=FRAME_BASE, child=FRAME_GRIPPER, position_m=view.position_m,
                orientation_xyzw=view.orientation_xyzw).matrix()


_PIPELINE: Pipeline | None = None


def _init_worker(user: dict) -> None:
    import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco loads)

    global _PIPELINE
    _PIPELINE = Pipeline(user)


def _run_scene(scene: Scene) -> Outcome:
    return _PIPELINE.run(scene)


# ------------------------------------------------------------------------------------------------
# The experiment


def run(settings: EvalSettings, out_dir: Path, params: HitlParams | None = None, progress: bool = True) -> Section:
    """Run every scene (in ``settings.workers`` processes, 0: up to 2) and write the section with its plots."""
    params = params or (QUICK if settings.quick else HitlParams())
    user = scanned_objects()
    scenes = make_scenes(settings, params, user)
    t0 = time.perf_counter()
    from experiments.parallel import default_workers, run_jobs

    outcomes = run_jobs(_run_scene, scenes, initializer=_init_worker, initargs=(user,),
                        workers=settings.workers or default_workers(), desc="sec. 8.3 scenes", progress=progress)
    wall_s = time.perf_counter() - t0
    out_dir.mkdir(parents=True, exist_ok=True)
    # Every scene's outcome (trials, causes, warnings, stage times), for whoever chases a failure.
    (out_dir / "hitl_scenes.json").write_text(json.dumps([asdict(o) for o in outcomes], indent=1, default=float))
    return section(outcomes, params, out_dir, wall_s, settings, workers=settings.workers or default_workers())


MEASURES = (("translation", "translation_m", 1e3, "mm"), ("rotation", "rotation_rad", float(np.degrees(1.0)), "deg"),
            ("tilt", "tilt_m", 1e3, "mm"))


def paired(outcomes: list[Outcome]) -> list[Outcome]:
    """The scenes where both systems' grasps ran a trial."""
    return [o for o in outcomes if o.detector.trial is not None and o.hitl.trial is not None]


def movement(attempt: Attempt, key: str, scale: float) -> float:
    return float(attempt.trial[key]) * scale


def wilcoxon(outcomes: list[Outcome]) -> dict[str, dict]:
    """Per measure over the paired scenes: means, SDs and the two-sided Wilcoxon signed-rank p."""
    from scipy.stats import wilcoxon as signed_rank

    pairs = paired(outcomes)
    out = {}
    for name, key, scale, unit in MEASURES:
        d = np.array([movement(o.detector, key, scale) for o in pairs])
        h = np.array([movement(o.hitl, key, scale) for o in pairs])
        p = float("nan")
        if len(pairs) and np.any(d != h):
            p = float(signed_rank(d, h).pvalue)
        out[name] = dict(unit=unit, n=len(pairs), detector_mean=_mean(d), detector_sd=_sd(d), hitl_mean=_mean(h),
                         hitl_sd=_sd(h), detector_median=_median(d), hitl_median=_median(h), p=p,
                         hitl_less=int(np.sum(h < d)), hitl_more=int(np.sum(h > d)),
                         # sec. 8.3.2 also names the largest difference each way
                         largest_hitl_excess=float(np.max(h - d, initial=0.0)),
                         largest_detector_excess=float(np.max(d - h, initial=0.0)))
    return out


def case_counts(outcomes: list[Outcome], params: HitlParams) -> dict[str, int]:
    """Sec. 8.3.2's case-wise view: held by both / only HitL / only detector / neither (every scene), and in
    the paired scenes on how many of the three measures HitL moved the object less (by more than the
    ``equal_*`` tolerances), and in how many it moved it more on all three."""
    names = {(True, True): "both held", (False, True): "only HitL held", (True, False): "only detector held",
             (False, False): "neither held"}
    held = dict.fromkeys(names.values(), 0)
    for o in outcomes:
        held[names[(o.detector.held, o.hitl.held)]] += 1
    equal = {"translation": params.equal_translation_m, "rotation": params.equal_rotation_rad,
             "tilt": params.equal_tilt_m}
    fewer, counts = Counter(), dict(held)
    more_all = not_more = 0
    for o in paired(outcomes):
        diff = [movement(o.hitl, key, 1.0) - movement(o.detector, key, 1.0) for name, key, _, _ in MEASURES]
        tol = [equal[name] for name, *_ in MEASURES]
        fewer[sum(d < -t for d, t in zip(diff, tol))] += 1
        more_all += all(d > t for d, t in zip(diff, tol))
        not_more += all(d <= t for d, t in zip(diff, tol))
    for k in (3, 2, 1, 0):
        counts[f"HitL moved less on {k} of 3 measures"] = fewer[k]
    counts["HitL moved more on all 3 measures"] = more_all
    counts["HitL moved no more on any measure (ties within tolerance)"] = not_more
    counts["paired scenes"] = len(paired(outcomes))
    return counts


def group_table(outcomes: list[Outcome]) -> list[dict]:
    rows = []
    groups = sorted({o.scene.group for o in outcomes})
    rest = [o for o in outcomes if o.scene.group != "1: thin"]
    for g, mine in [*((g, [o for o in outcomes if o.scene.group == g]) for g in groups),
                    ("2: all others", rest), ("all", outcomes)]:
        rows.append(dict(group=g, scenes=len(mine), **_held(mine)))
    return rows


def object_table(outcomes: list[Outcome]) -> list[dict]:
    rows = []
    singles = [o for o in outcomes if len(o.scene.objects) == 1]
    for name in dict.fromkeys(o.scene.objects[0] for o in singles):
        mine = [o for o in singles if o.scene.objects[0] == name]
        row = dict(object=name, group=mine[0].scene.group, scenes=len(mine),
                   paths="/".join(sorted({o.path for o in mine})), **_held(mine))
        for who in ("detector", "hitl"):
            ran = [getattr(o, who) for o in mine if getattr(o, who).trial is not None]
            for m, key, scale, _ in MEASURES:
                row[f"{who}_{m}"] = _mean([movement(a, key, scale) for a in ran])
        rows.append(row)
    return rows


def _held(outcomes: list[Outcome]) -> dict:
    def count(who, flag):
        return sum(bool(getattr(o, who).trial and getattr(o, who).trial[flag]) for o in outcomes)

    return dict(detector_held=count("detector", "success"), hitl_held=count("hitl", "success"),
                detector_unstable=count("detector", "observed_unstable"),
                hitl_unstable=count("hitl", "observed_unstable"))


def failures(outcomes: list[Outcome]) -> list[dict]:
    """Every failed pick (no observed success) of either system, with its cause."""
    rows = []
    for o in outcomes:
        for who, a in (("detector", o.detector), ("HitL", o.hitl)):
            if a.cause is not None:
                rows.append(dict(scene=o.scene.index, objects=", ".join(o.scene.objects), seed=o.scene.seed,
                                 path=o.path, system=who, cause=a.cause, warnings=", ".join(o.warnings)))
    return rows


def cause_kind(cause: str) -> str:
    return cause.split(":", 1)[0].split(" (", 1)[0]


def _mean(values) -> float:
    return float(np.mean(values)) if len(values) else float("nan")


def _median(values) -> float:
    return float(np.median(values)) if len(values) else float("nan")


def _sd(values) -> float:
    return float(np.std(values, ddof=1)) if len(values) > 1 else float("nan")


# ------------------------------------------------------------------------------------------------
# The report


def section(outcomes: list[Outcome], params: HitlParams, out_dir: Path, wall_s: float,
            settings: EvalSettings, workers: int) -> Section:
    tests = wilcoxon(outcomes)
    cases = case_counts(outcomes, params)
    groups = group_table(outcomes)
    objects = object_table(outcomes)
    failed = failures(outcomes)
    figures = [plot_held(groups, out_dir / "hitl_held.png"), plot_movements(outcomes, out_dir / "hitl_movement.png")]
    thin = next((g for g in groups if g["group"] == "1: thin"), None)
    numbers = dict(
        scenes=len(outcomes), paired_scenes=cases["paired scenes"], wall_s=wall_s,
        paths=dict(Counter(o.path for o in outcomes)),
        held={g["group"]: {"scenes": g["scenes"], "detector": g["detector_held"], "hitl": g["hitl_held"],
                           "detector_unstable": g["detector_unstable"], "hitl_unstable": g["hitl_unstable"]}
              for g in groups},
        thin_hitl_held_rate=(thin["hitl_held"] / thin["scenes"]) if thin and thin["scenes"] else float("nan"),
        hitl_at_least_detector_every_group=all(g["hitl_held"] >= g["detector_held"] for g in groups),
        wilcoxon=tests, cases=cases,
        causes={who: dict(Counter(cause_kind(f["cause"]) for f in failed if f["system"] == who))
                for who in ("detector", "HitL")},
        seconds_per_scene={k: _mean([o.seconds[k] for o in outcomes if k in o.seconds])
                           for k in ("scan", "detect", "segment", "fuse", "refine", "trials")},
    )
    md = [
        f"`python -m experiments --only hitl{' --quick' if settings.quick else ''} --seed {settings.seed}`: "
        f"{len(outcomes)} scenes ({sum(len(o.scene.objects) == 1 for o in outcomes)} single objects, "
        f"{sum(len(o.scene.objects) > 1 for o in outcomes)} clutter) in {wall_s:.0f} s with {workers} "
        f"process(es). Each scene: the two-view scan, the user's click on the target, the detector (path a) or, "
        f"when it finds no grasp, the segmentation and the default top-down grasp (path b1), the two-view fusion "
        f"and the refinement, all with their deployed settings; then the detector's grasp and the refined grasp "
        f"each on the same reset of the scene (sec. 8.3.1 steps 8-10). Paths: "
        + ", ".join(f"{k} {v}" for k, v in sorted(numbers["paths"].items())) + ".",
        "",
        "**Issue 13's bars.** HitL holds at least as often as detector-only on every group: "
        + ("yes" if numbers["hitl_at_least_detector_every_group"] else "no (" + ", ".join(
            f"{g['group']} {g['hitl_held']} vs {g['detector_held']}" for g in groups
            if g["hitl_held"] < g["detector_held"]) + ")")
        + f"; group 1 held by HitL: {_pct(thin['hitl_held'], thin['scenes']) if thin else '-'} (bar: >= 90 %); HitL "
        f"moved the object less on all three measures in {cases['HitL moved less on 3 of 3 measures']} of "
        f"{cases['paired scenes']} paired scenes (bar: most), paired tests p = "
        + ", ".join(f"{m} {_p(r['p'])} ({'HitL less' if r['hitl_median'] < r['detector_median'] else 'HitL not less'}"
                    " by median)" for m, r in tests.items()) + " (bar: p < 0.05, HitL less).",
        "",
        "**Held (measured success after the 3 s lift) and observed unstable, per group.** Group 1 is the "
        "dissertation's (spoon, toothbrush, phone: the detector finds no grasp, so detector-only fails there).",
        "",
        "| group | scenes | detector held | HitL held | detector unstable | HitL unstable |",
        "|---|---|---|---|---|---|",
        *(f"| {g['group']} | {g['scenes']} | {g['detector_held']} ({_pct(g['detector_held'], g['scenes'])}) | "
          f"{g['hitl_held']} ({_pct(g['hitl_held'], g['scenes'])}) | {g['detector_unstable']} | {g['hitl_unstable']} |"
          for g in groups),
        "",
        f"![held per group]({figures[0].name})",
        "",
        f"**Object movement while the gripper closed, paired scenes** (both grasps ran a trial; n = "
        f"{cases['paired scenes']}; mean +- SD; Wilcoxon signed-rank, two-sided):",
        "",
        "| measure | detector mean +- SD (median) | HitL mean +- SD (median) | scenes HitL less / more | p |",
        "|---|---|---|---|---|",
        *(f"| {m} ({r['unit']}) | {r['detector_mean']:.2f} +- {r['detector_sd']:.2f} ({r['detector_median']:.2f}) | "
          f"{r['hitl_mean']:.2f} +- {r['hitl_sd']:.2f} ({r['hitl_median']:.2f}) | "
          f"{r['hitl_less']} / {r['hitl_more']} | {_p(r['p'])} |" for m, r in tests.items()),
        "",
        "Largest differences (sec. 8.3.2): where HitL moved the object more, by up to "
        + ", ".join(f"{r['largest_hitl_excess']:.1f} {r['unit']}" for r in tests.values())
        + "; where the detector's grasp moved it more, by up to "
        + ", ".join(f"{r['largest_detector_excess']:.1f} {r['unit']}" for r in tests.values())
        + " (translation, rotation, tilt).",
        "",
        f"![movement, detector vs HitL]({figures[1].name})",
        "",
        "**Case-wise (sec. 8.3.2).** " + "; ".join(f"{k}: {v}" for k, v in cases.items()) + ". Movements closer "
        f"than {params.equal_translation_m * 1e3:.1f} mm / {np.degrees(params.equal_rotation_rad):.1f} deg / "
        f"{params.equal_tilt_m * 1e3:.1f} mm count as equal.",
        "",
        "**Time per scene** (mean wall seconds, one process, the cores shared): "
        + ", ".join(f"{k} {v:.2f}" for k, v in numbers["seconds_per_scene"].items() if np.isfinite(v))
        + " (scan: reset, both view poses, 6 rendered frames; trials: both grasps, each on a fresh reset).",
        "",
        "**Per object** (single-object scenes; movements are means over the trials that ran, mm / deg / mm):",
        "",
        "| object | group | scenes | path | detector held | HitL held | detector t / r / tilt | HitL t / r / tilt |",
        "|---|---|---|---|---|---|---|---|",
        *(f"| {r['object']} | {r['group']} | {r['scenes']} | {r['paths']} | {r['detector_held']} | {r['hitl_held']} | "
          f"{_trio(r, 'detector')} | {_trio(r, 'hitl')} |" for r in objects),
        "",
        "**Causes of failed picks** (no observed success): detector "
        + (", ".join(f"{k} {v}" for k, v in numbers["causes"]["detector"].items()) or "none") + "; HitL "
        + (", ".join(f"{k} {v}" for k, v in numbers["causes"]["HitL"].items()) or "none") + ".",
        "",
        "| scene | objects (target first) | seed | path | system | cause | refinement warnings |",
        "|---|---|---|---|---|---|---|",
        *(f"| {f['scene']} | {f['objects']} | {f['seed']} | {f['path']} | {f['system']} | {_short(f['cause'])} | "
          f"{f['warnings']} |" for f in failed),
    ]
    return Section(title="Detector-only vs HitL grasps (sec. 8.3)", markdown="\n".join(md), numbers=numbers,
                   figures=figures)


def _pct(k: int, n: int) -> str:
    return f"{100 * k / n:.0f} %" if n else "-"


def _p(p: float) -> str:
    return "-" if not np.isfinite(p) else f"{p:.2g}"


def _trio(row: dict, who: str) -> str:
    values = [row[f"{who}_{m}"] for m, *_ in MEASURES]
    return "-" if not np.all(np.isfinite(values)) else " / ".join(f"{v:.1f}" for v in values)


def _short(text: str, n: int = 120) -> str:
    text = text.replace("|", "/").replace("\n", " ")
    return text if len(text) <= n else text[:n - 3] + "..."


def plot_held(groups: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11, 3.8))
    x = np.arange(len(groups))
    for k, (who, label) in enumerate((("detector", "detector only"), ("hitl", "HitL (refined)"))):
        rate = [100 * g[f"{who}_held"] / g["scenes"] if g["scenes"] else 0 for g in groups]
        ax.bar(x + (k - 0.5) * 0.38, rate, 0.38, label=label)
    ax.set_xticks(x, [f"{g['group']}\n(n={g['scenes']})" for g in groups], fontsize=8)
    ax.set_ylabel("held after the 3 s lift (%)")
    ax.set_ylim(0, 115)
    ax.legend(loc="upper center", ncol=2, fontsize=8)
    ax.set_title("Sec. 8.3: grasps held per object group")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_movements(outcomes: list[Outcome], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = paired(outcomes)
    fig, axes = plt.subplots(1, 3, figsize=(10, 3.4))
    for ax, (name, key, scale, unit) in zip(axes, MEASURES):
        d = np.array([movement(o.detector, key, scale) for o in pairs])
        h = np.array([movement(o.hitl, key, scale) for o in pairs])
        top = max(1e-3, float(np.max(np.r_[d, h], initial=0)) * 1.05)
        ax.plot([0, top], [0, top], color="0.6", lw=0.8)
        ax.scatter(d, h, s=12)
        ax.set_xlim(0, top)
        ax.set_ylim(0, top)
        ax.set_xlabel(f"detector only ({unit})")
        ax.set_ylabel(f"HitL ({unit})")
        ax.set_title(f"{name} (below the line: HitL moved less)", fontsize=8)
    fig.suptitle(f"Object movement while closing, {len(pairs)} paired scenes", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
