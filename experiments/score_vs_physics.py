"""Fig. 8.2 re-run: random top-down grasps binned by the quality score, against what physics does.

Dissertation sec. 8.1: top-down grasps generated at random over the object, scored on its
silhouette seen from above, and executed; per score level (0-0.1, ..., 0.9-1) the success rate and
the movement of the held grasps. Here, per object (our library, the scanned objects of
``../shared/objects``, any ``--object``) and scene seed:

1. the object alone at the table centre; the wrist camera at the home pose looks down at it;
2. two silhouettes for grasping (sec. 6.4.1, ``refinement.silhouette.from_cloud``) in the grasp
   plane of the default top-down grasp (``trial.top_down_grasp``): *truth* from the exact depth of
   the object's pixels (the renderer's instance ids: a ray cast of the scene), *perception* from
   the noisy depth inside the vision service's segmentation mask (model-free backend, clicked at
   the object's centroid as a user would);
3. a pool of random poses (centre uniform over the silhouette's box and a margin, roll uniform),
   scored with the refinement's own call of the measure (``refinement.finetune.evaluate``) on the
   truth silhouette, and stratified: up to ``per_bin`` poses drawn from each score bin;
4. each drawn pose executed in the simulated world from an identical reset (``trial.run_trial``:
   the robot's grasp execution, ``services/core/execution.py``), its outcome, movement and
   failure reason (``trial.failure_reason``) recorded.

The same grasps are scored by the measure on the perception silhouette, by a Ferrari-Canny epsilon
on the measure's contacts (``ferrari_canny.py``), and by the grasp detector's own score where it
proposed a grasp close to the pose. Beyond the dissertation, ``calibration.py`` fits the measure's
normalizations and weight to these outcomes, leaving objects out.
"""
from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from experiments.parallel import default_workers, run_jobs
from experiments.report import EvalSettings, Section
from experiments.stats import N_SCORE_BINS, auc, bins, bootstrap_ci, quantile_bin, score_bin, spearman
from services.sim import SCANNED_ASSET_DIR

TITLE = "Score vs physics (Fig. 8.2)"
REPO = Path(__file__).resolve().parents[1]
SHARED_OBJECTS_DIR = REPO.parent / "shared" / "objects"
SCANNED_DIR = SHARED_OBJECTS_DIR if SHARED_OBJECTS_DIR.is_dir() else SCANNED_ASSET_DIR
"""The scanned household objects (one folder each, ``collision_vhacd.obj`` in it), loaded as user meshes:
the workplace's shared folder beside the repository, else the copies shipped for the data generator."""
OBJECT_INSTANCE = 1
"""Instance id of the scene's one object in the renderer's ids (0 is the table)."""

QUICK_OBJECTS = ("box_cube", "cup", "spoon")
"""[choice] the smoke test's set: a box, a thin-walled cup, a thin flat object."""


@dataclass(frozen=True)
class Fig82Config:
    """How many grasps, where, and how outcomes are summarised."""

    scenes_per_object: int = 2
    """[choice] scene seeds per object (the dissertation used one placement and 10 trials per level)."""
    per_bin: int = 1
    """[choice] trials drawn from each score bin per scene: every bin populated where the object allows."""
    pool: int = 4000
    """[choice] random candidate poses per scene; enough for each bin to have candidates."""
    margin_m: float = 0.02
    """[choice] centres uniform over the silhouette's box grown by this (sec. 8.1.1: 'within the
    object's bounding box'; the margin also yields the grasps that miss)."""
    movement_translation_m: float = 0.0425
    """[choice] translation that scores a full movement: half the 2F-85 stroke, the r/2 of D_t
    (eq. 3.14); sec. 8.1.2 used 100 px of its image."""
    movement_rotation_deg: float = 60.0
    """[diss. 8.1.2] rotation that scores a full movement."""
    detector_match_m: float = 0.015
    """[choice] a detector grasp scores a pose when its G origin is this close ..."""
    detector_match_deg: float = 20.0
    """[choice] ... and its closing axis and approach are within this angle of the pose's."""
    bootstrap: int = 1000
    """Resamples of the trials for the 95 % intervals."""

    def __post_init__(self) -> None:
        for name in ("scenes_per_object", "per_bin", "pool", "bootstrap"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("movement_translation_m", "movement_rotation_deg", "detector_match_m", "detector_match_deg"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.margin_m < 0:
            raise ValueError(f"margin_m must be >= 0, got {self.margin_m}")


QUICK_CONFIG = Fig82Config(scenes_per_object=1, pool=1500, bootstrap=200)


# --- the objects -------------------------------------------------------------------------------------


def scanned_objects(folder: Path = SCANNED_DIR) -> dict:
    """Name -> MeshObject for each scanned object folder (its V-HACD collision file as the mesh)."""
    from services.sim.objects import MeshObject

    if not folder.is_dir():
        return {}
    return {d.name: MeshObject(mesh=d / "collision_vhacd.obj", name=d.name)
            for d in sorted(folder.iterdir()) if (d / "collision_vhacd.obj").is_file()}


def object_set(settings: EvalSettings) -> tuple[list[str], dict]:
    """(object names in report order, user meshes by name): library + scanned + ``--object``."""
    from services.sim.objects import LIBRARY, MeshObject

    user = {} if settings.quick else scanned_objects()
    names = list(QUICK_OBJECTS if settings.quick else LIBRARY) + list(user)
    for extra in settings.objects:
        if extra in LIBRARY or extra in user:
            names.append(extra)
            continue
        path = Path(extra)
        if not path.is_file():
            raise ValueError(f"--object {extra!r}: neither a library object nor a mesh file")
        user[path.stem] = MeshObject(mesh=path, name=path.stem)
        names.append(path.stem)
    return list(dict.fromkeys(names)), user


# --- one scene, in a worker process ------------------------------------------------------------------

_WORKER: dict = {}


def _init_worker(user_objects: dict, cfg: Fig82Config) -> None:
    import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco loads)
    from services.detect.antipodal import AntipodalDetector
    from services.sim.world import SimWorld
    from services.vision.segmentation import make_segmenter

    _WORKER.update(world=SimWorld(user_objects=user_objects), segmenter=make_segmenter("model_free"),
                   detector=AntipodalDetector(), cfg=cfg)


def _pose_rng(seed: int, scene: int, name: str) -> np.random.Generator:
    return np.random.default_rng([seed, scene, zlib.crc32(name.encode())])


def scene_trials(job: tuple[str, int, int]) -> dict:
    """Silhouettes, stratified random grasps and their trials for one (object, scene seed, eval seed)."""
    from services.refine.refinement import finetune
    from services.refine.refinement.geometry import planar
    from services.refine.refinement.silhouette import from_cloud
    from services.sim.evaluation import click_centroid
    from services.sim.trial import failure_reason, run_trial, top_down_grasp
    from services.sim.world import CommandError
    from services.vision.selection import select_at_pixel

    from experiments.ferrari_canny import epsilon

    name, scene_seed, eval_seed = job
    world, cfg = _WORKER["world"], _WORKER["cfg"]
    out = {"object": name, "seed": scene_seed, "error": None, "trials": [], "empty_bins": []}
    try:
        (obj,) = world.reset(scene_seed, [name], placement="center")
    except (CommandError, ValueError, KeyError, OSError) as e:   # a user mesh that does not load
        out["error"] = f"{type(e).__name__}: {e}"
        return out
    (frame,), (ids,) = world.capture_with_ids(1)
    clean_depth = world.render_clean()[1]
    obj_px = ids == OBJECT_INSTANCE
    T_plane = top_down_grasp(obj)
    truth = from_cloud(T_plane, replace(frame, depth_m=clean_depth.astype(np.float32)).points_base(obj_px))
    if truth is None or not obj_px.any():
        out["error"] = "the object is not in the top view's grasp region"
        return out
    click = click_centroid(frame, ids, OBJECT_INSTANCE)
    selected = select_at_pixel(_WORKER["segmenter"].segment_at(frame, click), click)
    perceived = None if selected is None else from_cloud(T_plane, frame.points_base(selected.mask))
    out["segmentation_iou"] = None if selected is None else float((selected.mask & obj_px).sum() / (selected.mask | obj_px).sum())
    import open3d as o3d

    o3d.utility.random.seed(scene_seed)                    # the detector's RANSAC, as far as open3d allows
    detections = [(frame.T_base_cam @ c.T_cam_gripper, c.score) for c in _WORKER["detector"].detect(frame, click)]

    # The pool, scored on the truth silhouette; per_bin poses drawn from each score bin.
    rng = _pose_rng(eval_seed, scene_seed, name)
    rows, cols = np.nonzero(truth.mask)
    m = cfg.margin_m / truth.pixel_m
    pool = np.column_stack([rng.uniform(cols.min() - m, cols.max() + m, cfg.pool),
                            rng.uniform(rows.min() - m, rows.max() + m, cfg.pool),
                            rng.uniform(0.0, np.pi, cfg.pool)])
    pool_bin = score_bin(finetune.evaluate(truth, pool).score)
    chosen = []
    for b in range(N_SCORE_BINS):
        members = np.flatnonzero(pool_bin == b)
        if len(members) == 0:
            out["empty_bins"].append(b)
        chosen += list(rng.choice(members, min(cfg.per_bin, len(members)), replace=False))
    poses = pool[np.sort(chosen)]
    q = finetune.evaluate(truth, poses)                        # the same scores, a batch of the chosen
    q_p = None if perceived is None else finetune.evaluate(perceived, poses)
    fc = epsilon(q, truth.mask)

    for k, pose in enumerate(q.poses):
        dx, dy = truth.to_G(pose[:2])
        T = T_plane @ planar(dx, dy, pose[2])
        world.reset(scene_seed, [name], placement="center")     # identical reset for every trial
        try:
            r = run_trial(world, T, seed=scene_seed)
        except CommandError as e:                               # refused before anything moved
            out["trials"].append({"unreachable": str(e)})
            continue
        moved = 0.5 * (min(r.translation_m / cfg.movement_translation_m, 1.0)
                       + min(np.degrees(r.rotation_rad) / cfg.movement_rotation_deg, 1.0))
        out["trials"].append({
            "pose_px": pose.tolist(), "score": float(q.score[k]), "collision_indicator": bool(q.collision[k]),
            "missing_indicator": bool(q.missing[k]), "features": q.features[k].tolist(),
            "score_perception": None if q_p is None else float(q_p.score[k]),
            "ferrari_canny": float(fc[k]), "detector_score": _detector_score(T, detections, cfg),
            "movement": float(moved), "reason": failure_reason(r), **asdict(r),
        })
    out["finger_width_px"] = float(q.finger_width_px)
    return out


def _detector_score(T: np.ndarray, detections: list[tuple[np.ndarray, float]], cfg: Fig82Config) -> float | None:
    """The score of the detector's grasp nearest to T within the match tolerances, else None."""
    best, best_d = None, np.inf
    cos_tol = np.cos(np.radians(cfg.detector_match_deg))
    for T_d, score in detections:
        d = float(np.linalg.norm(T_d[:3, 3] - T[:3, 3]))
        same_axis = abs(float(T_d[:3, 0] @ T[:3, 0])) >= cos_tol   # the 2F-85 is symmetric in x
        same_approach = float(T_d[:3, 2] @ T[:3, 2]) >= cos_tol
        if d <= cfg.detector_match_m and same_axis and same_approach and d < best_d:
            best, best_d = float(score), d
    return best


# --- the analysis ------------------------------------------------------------------------------------


def _column(trials: list[dict], key: str) -> np.ndarray:
    return np.array([np.nan if t[key] is None else t[key] for t in trials], float)


def scorer_metrics(score: np.ndarray, held: np.ndarray, movement: np.ndarray, rng: np.random.Generator,
                   resamples: int, fixed_bins: bool) -> dict:
    """Per-trial and bin Spearman, AUC and movement Spearman (held grasps), with bootstrap 95 % CIs."""
    ok = np.isfinite(score)
    score, held, movement = score[ok], held[ok], movement[ok]
    binner = score_bin if fixed_bins else quantile_bin

    def metrics(idx: np.ndarray) -> dict:
        s, h, m = score[idx], held[idx], movement[idx]
        b = bins(binner(s), s, h, m)
        return {"trial_spearman": spearman(s, h), "bin_spearman": b.spearman(), "auc": auc(s, h),
                "movement_spearman_held": spearman(s[h], m[h])}

    full = metrics(np.arange(len(score)))
    out = {"trials": int(len(score)), **full}
    for key, ci in bootstrap_ci(metrics, len(score), rng, resamples).items():
        out[f"{key}_ci95"] = ci
    return out


def analyse(scenes: list[dict], cfg: Fig82Config, seed: int) -> dict:
    trials = [dict(t, object=s["object"]) for s in scenes for t in s["trials"] if "unreachable" not in t]
    held = np.array([t["observed_success"] for t in trials], bool)
    movement = _column(trials, "movement")
    rng = np.random.default_rng(seed)
    scorers = {"ours (truth silhouette)": (_column(trials, "score"), True),
               "ours (perception silhouette)": (_column(trials, "score_perception"), True),
               "Ferrari-Canny epsilon (truth)": (_column(trials, "ferrari_canny"), False),
               "detector score (matched poses)": (_column(trials, "detector_score"), False)}
    metrics = {k: scorer_metrics(s, held, movement, rng, cfg.bootstrap, fixed) for k, (s, fixed) in scorers.items()}
    # The same grasps for the detector's subset: ours on exactly those trials, for a fair row.
    matched = np.isfinite(scorers["detector score (matched poses)"][0])
    if matched.sum() >= 3:
        s = scorers["ours (truth silhouette)"][0].copy()
        s[~matched] = np.nan
        metrics["ours on the detector's matched poses"] = scorer_metrics(s, held, movement, rng, cfg.bootstrap, False)
    score = scorers["ours (truth silhouette)"][0]
    b_truth = bins(score_bin(score), score, held, movement)
    by_measure = {k: bins(score_bin(score), score, held, _column(trials, k) * scale).movement.tolist()
                  for k, scale in (("translation_m", 1e3), ("rotation_rad", np.degrees(1.0)), ("tilt_m", 1e3))}
    sp = scorers["ours (perception silhouette)"][0]
    okp = np.isfinite(sp)
    b_perc = bins(score_bin(sp[okp]), sp[okp], held[okp], movement[okp])
    objects = list(dict.fromkeys(t["object"] for t in trials))
    per_object = {}
    for name in objects:
        sel = np.array([t["object"] == name for t in trials])
        per_object[name] = {"trials": int(sel.sum()), "held": int(held[sel].sum()),
                            "trial_spearman": spearman(score[sel], held[sel]),
                            "held_rate_per_bin": bins(score_bin(score[sel]), score[sel], held[sel], movement[sel]).held_rate.tolist()}
    reasons: dict[str, int] = {}
    reasons_per_bin: dict[str, list[int]] = {}
    for t, b in zip(trials, score_bin(score)):
        reasons[str(t["reason"])] = reasons.get(str(t["reason"]), 0) + 1
        reasons_per_bin.setdefault(str(t["reason"]), [0] * N_SCORE_BINS)[b] += 1
    moves = {k: _column(trials, k) for k in ("translation_m", "rotation_rad", "tilt_m")}
    return {
        "trials": len(trials), "held": int(held.sum()), "objects": objects,
        "not_loaded": {s["object"]: s["error"] for s in scenes if s["error"]},
        "unreachable": sum(1 for s in scenes for t in s["trials"] if "unreachable" in t),
        "empty_bins": {f"{s['object']}@{s['seed']}": s["empty_bins"] for s in scenes if s["empty_bins"]},
        "segmentation_iou_mean": float(np.mean([s["segmentation_iou"] for s in scenes if s.get("segmentation_iou") is not None] or [np.nan])),
        "scorers": metrics,
        "bins_truth": {"count": b_truth.count.tolist(), "held_rate": b_truth.held_rate.tolist(),
                       "movement_held": b_truth.movement.tolist(), "translation_mm_held": by_measure["translation_m"],
                       "rotation_deg_held": by_measure["rotation_rad"], "tilt_mm_held": by_measure["tilt_m"]},
        "bins_perception": {"count": b_perc.count.tolist(), "held_rate": b_perc.held_rate.tolist(),
                            "movement_held": b_perc.movement.tolist()},
        "movement_spearman_held_by_measure": {k: spearman(score[held], v[held]) for k, v in moves.items()},
        "per_object": per_object, "failure_reasons": reasons, "failure_reasons_per_bin": reasons_per_bin,
    }


# --- the report ----------------------------------------------------------------------------------------


def _fmt(x: float | None, digits: int = 3) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def _ci(pair) -> str:
    lo, hi = pair
    return "n/a" if not (np.isfinite(lo) and np.isfinite(hi)) else f"[{lo:.2f}, {hi:.2f}]"


def plot_fig82(numbers: dict, trials: list[dict], out_dir: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    centres = (np.arange(N_SCORE_BINS) + 0.5) / N_SCORE_BINS
    for ax, key, title in ((axes[0], "bins_truth", "truth silhouette"), (axes[1], "bins_perception", "perception silhouette")):
        b = numbers[key]
        twin = ax.twinx()
        twin.bar(centres, np.nan_to_num(b["movement_held"]), width=0.08, color="tab:orange", alpha=0.4,
                 label="movement score (held)")
        twin.set_ylim(0, 1)
        if key == "bins_truth":
            for name, obj in numbers["per_object"].items():
                ax.plot(centres, obj["held_rate_per_bin"], lw=0.6, alpha=0.5)
        ax.plot(centres, b["held_rate"], "k-o", lw=2.5, label="held rate, all objects")
        ax.set_xlabel("grasp score")
        ax.set_title(title)
        ax.set_ylim(-0.02, 1.02)
        twin.set_ylabel("movement score of held grasps")
    axes[0].set_ylabel("held (observed success) rate")
    axes[0].legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path = out_dir / "fig82_score_vs_physics.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def markdown(numbers: dict, cfg: Fig82Config, figure: Path, calibration: dict | None) -> str:
    ours = numbers["scorers"]["ours (truth silhouette)"]
    lines = [
        f"{numbers['trials']} top-down trials on {len(numbers['objects'])} objects ({numbers['held']} held), "
        f"{cfg.scenes_per_object} scene(s) per object, up to {cfg.per_bin} grasp(s) per score bin and scene. "
        "Held = observed success (still held after the 3 s lift, neither slipped nor turned in the hand); "
        f"movement score = mean of translation / {cfg.movement_translation_m * 1e3:.1f} mm and rotation / "
        f"{cfg.movement_rotation_deg:.0f} deg (each capped at 1), right after closing.",
        "",
        f"![Fig. 8.2]({figure.name})",
        "",
        "| the issue's bar | measured (truth silhouette) | 95 % CI | bar |",
        "|---|---|---|---|",
        f"| Spearman over 10 score bins | {_fmt(ours['bin_spearman'])} | {_ci(ours['bin_spearman_ci95'])} | >= 0.95 |",
        f"| Spearman per trial (score vs held) | {_fmt(ours['trial_spearman'])} | {_ci(ours['trial_spearman_ci95'])} | >= 0.80 |",
        f"| Spearman, score vs movement, held grasps | {_fmt(ours['movement_spearman_held'])} | "
        f"{_ci(ours['movement_spearman_held_ci95'])} | <= -0.80 |",
        f"| AUC (score predicting held) | {_fmt(ours['auc'])} | {_ci(ours['auc_ci95'])} | |",
        "",
        "For scale: with grasps spread evenly over the bins, a score that *is* the probability of holding "
        "(held ~ Bernoulli(score)) has a per-trial Spearman of about 0.58 (the correlation of U and "
        "Bernoulli(U), U uniform: (1/12) / (sqrt(1/12) / 2) = 0.577); 0.80 needs outcomes that switch "
        "almost deterministically with the score. The bin Spearman and the AUC do not have this ceiling.",
        "",
        "Per score bin (truth silhouette):",
        "",
        "| bin | " + " | ".join(f"{b / 10:.1f}" for b in range(N_SCORE_BINS)) + " |",
        "|---|" + "---|" * N_SCORE_BINS,
        "| trials | " + " | ".join(str(c) for c in numbers["bins_truth"]["count"]) + " |",
        "| held rate | " + " | ".join(_fmt(x, 2) for x in numbers["bins_truth"]["held_rate"]) + " |",
        "| movement (held) | " + " | ".join(_fmt(x, 2) for x in numbers["bins_truth"]["movement_held"]) + " |",
        "| translation mm (held) | " + " | ".join(_fmt(x, 1) for x in numbers["bins_truth"]["translation_mm_held"]) + " |",
        "| rotation deg (held) | " + " | ".join(_fmt(x, 1) for x in numbers["bins_truth"]["rotation_deg_held"]) + " |",
        "| tilt mm (held) | " + " | ".join(_fmt(x, 1) for x in numbers["bins_truth"]["tilt_mm_held"]) + " |",
        "| held rate, perception | " + " | ".join(_fmt(x, 2) for x in numbers["bins_perception"]["held_rate"]) + " |",
        "",
        "Score vs each movement over the held grasps (Spearman): "
        + ", ".join(f"{k} {_fmt(v)}" for k, v in numbers["movement_spearman_held_by_measure"].items()) + ".",
        "",
        "### Scorers on the same grasps",
        "",
        "Ours on the truth and on the perception silhouette; a Ferrari-Canny epsilon (friction 0.8, "
        "sec. 8.2) on the contacts of the same closing search; the grasp detector's own score where it "
        f"proposed a grasp within {cfg.detector_match_m * 1e3:.0f} mm and {cfg.detector_match_deg:.0f} deg of the pose. "
        "Bins: the fixed score levels for ours, equal-count deciles for the others (their scales differ).",
        "",
        "| scorer | trials | Spearman per trial | bin Spearman | AUC | movement Spearman (held) |",
        "|---|---|---|---|---|---|",
    ]
    for name, m in numbers["scorers"].items():
        lines.append(f"| {name} | {m['trials']} | {_fmt(m['trial_spearman'])} {_ci(m['trial_spearman_ci95'])} | "
                     f"{_fmt(m['bin_spearman'])} | {_fmt(m['auc'])} {_ci(m['auc_ci95'])} | "
                     f"{_fmt(m['movement_spearman_held'])} {_ci(m['movement_spearman_held_ci95'])} |")
    lines += ["", "### Failure reasons (`services/sim/trial.py: failure_reason`)", "",
              "| cause | trials | per score bin 0.0 ... 0.9 (truth) |", "|---|---|---|"]
    for k, v in sorted(numbers["failure_reasons"].items(), key=lambda kv: -kv[1]):
        per_bin = " ".join(str(c) for c in numbers["failure_reasons_per_bin"][k])
        lines.append(f"| {'held' if k == 'None' else k} | {v} | {per_bin} |")
    lines += ["", "### Per object", "", "| object | trials | held | Spearman per trial |", "|---|---|---|---|"]
    for name, o in numbers["per_object"].items():
        lines.append(f"| {name} | {o['trials']} | {o['held']} | {_fmt(o['trial_spearman'])} |")
    notes = []
    if numbers["not_loaded"]:
        notes.append("Not loaded (no trials): " + "; ".join(f"{k}: {v}" for k, v in numbers["not_loaded"].items()) + ".")
    if numbers["unreachable"]:
        notes.append(f"{numbers['unreachable']} drawn grasps were refused by the arm before moving (not counted).")
    if numbers["empty_bins"]:
        notes.append("Score bins with no candidate in the pool (scene: bins): "
                     + "; ".join(f"{k}: {v}" for k, v in numbers["empty_bins"].items()) + ".")
    notes.append(f"Mean IoU of the perception mask with the true object pixels: {_fmt(numbers['segmentation_iou_mean'])}.")
    lines += [""] + notes
    if calibration is not None:
        from experiments.calibration import calibration_markdown

        lines += ["", calibration_markdown(calibration)]
    return "\n".join(lines)


def run(settings: EvalSettings, out_dir: Path, cfg: Fig82Config | None = None, workers: int | None = None) -> Section:
    cfg = cfg or (QUICK_CONFIG if settings.quick else Fig82Config())
    names, user = object_set(settings)
    jobs = [(name, settings.seed * 1000 + i, settings.seed) for name in names for i in range(cfg.scenes_per_object)]
    scenes = run_jobs(scene_trials, jobs, initializer=_init_worker, initargs=(user, cfg),
                      workers=workers or settings.workers or default_workers(), desc="Fig. 8.2 scenes")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "score_vs_physics_trials.json").write_text(_json(scenes))
    return section(scenes, cfg, settings, out_dir)


def section(scenes: list[dict], cfg: Fig82Config, settings: EvalSettings, out_dir: Path) -> Section:
    """The report's section from the scenes' trials (also from a saved score_vs_physics_trials.json)."""
    from experiments.calibration import calibrate

    numbers = analyse(scenes, cfg, settings.seed)
    trials = [dict(t, object=s["object"]) for s in scenes for t in s["trials"] if "unreachable" not in t]
    calibration = calibrate(trials, seed=settings.seed, finger_width_px=_finger_width(scenes)) if trials else None
    if calibration is not None:
        numbers["calibration"] = calibration
    figure = plot_fig82(numbers, trials, out_dir)
    return Section(TITLE, markdown(numbers, cfg, figure, calibration), numbers, [figure])


def _finger_width(scenes: list[dict]) -> float:
    return next(s["finger_width_px"] for s in scenes if "finger_width_px" in s)


def _json(obj) -> str:
    import json

    return json.dumps(obj, default=float) + "\n"
