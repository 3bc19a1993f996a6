"""Beyond the dissertation (its future work, ch. 9): the measure's normalizations and weight fitted
to simulated outcomes, judged on objects left out of the fit.

Sec. 3.3 set the zero-score thresholds (tau of D_t, R_r, S_a) and the weight k of eq. (3.21) "through
experiments" on a real robot. Here they are fitted to the Fig. 8.2 trials: the features of each
trial's pose are kept (they do not depend on these values), so a candidate setting rescores every
trial without touching a silhouette. The fit maximizes the per-trial Spearman of score vs held over
the training objects (random search, then a local one around the best); leave-objects-out folds
report the Spearman on the objects the fit did not see, before (shipped defaults) and after.
The S_f knots (module constants of params.py) and the secondary-contact tolerance (it changes the
features themselves) stay as shipped. Nothing here changes the shipped defaults.
"""
from __future__ import annotations

from dataclasses import asdict, fields

import numpy as np

from experiments.stats import spearman
from services.refine.quality import DEFAULT_QUALITY, QualityParams
from services.refine.quality.scoring import combined_score, feature_scores

#: What is fitted and the range searched, each within QualityParams' own checks.
SEARCH_RANGES = {
    "translation_zero_score": (0.1, 3.0),
    "rotation_zero_score_deg": (5.0, 180.0),
    "slippage_angle_zero_score_deg": (5.0, 90.0),
    "min_score_weight": (0.0, 1.0),
}
RANDOM_CANDIDATES = 600   # [choice] a few ms each: the fit takes seconds
LOCAL_CANDIDATES = 300
LOCAL_STEP = 0.1          # [choice] local search: +-10 % of each range around the best so far
FOLDS = 4                 # [choice] leave-objects-out folds (fewer objects: one object per fold)


def rescore(features: np.ndarray, valid: np.ndarray, finger_width_px: float, params: QualityParams) -> np.ndarray:
    """Eq. (3.21) on stored features; 0 where the measure found a collision or a miss."""
    out = np.zeros(len(features))
    if valid.any():
        out[valid] = combined_score(feature_scores(features[valid], finger_width_px, params), params)
    return out


def _candidate(values: dict) -> QualityParams:
    return QualityParams(**{**asdict(DEFAULT_QUALITY), **values})


def fit(features: np.ndarray, valid: np.ndarray, held: np.ndarray, finger_width_px: float,
        rng: np.random.Generator) -> tuple[QualityParams, float]:
    """The setting with the highest per-trial Spearman on these trials, and that Spearman."""
    def objective(p: QualityParams) -> float:
        rho = spearman(rescore(features, valid, finger_width_px, p), held)
        return -1.0 if not np.isfinite(rho) else rho

    best = DEFAULT_QUALITY
    best_rho = objective(best)
    for _ in range(RANDOM_CANDIDATES):
        p = _candidate({k: rng.uniform(lo, hi) for k, (lo, hi) in SEARCH_RANGES.items()})
        rho = objective(p)
        if rho > best_rho:
            best, best_rho = p, rho
    for _ in range(LOCAL_CANDIDATES):
        values = {}
        for k, (lo, hi) in SEARCH_RANGES.items():
            step = LOCAL_STEP * (hi - lo)
            values[k] = float(np.clip(getattr(best, k) + rng.uniform(-step, step), lo + 1e-6 if lo == 0 else lo, hi))
        p = _candidate(values)
        rho = objective(p)
        if rho > best_rho:
            best, best_rho = p, rho
    return best, best_rho


def calibrate(trials: list[dict], seed: int, finger_width_px: float) -> dict:
    """Leave-objects-out Spearman before and after, and the setting fitted on all objects."""
    features = np.array([[np.nan] * 4 if t["features"] is None else t["features"] for t in trials], float)
    valid = ~np.array([t["collision_indicator"] or t["missing_indicator"] for t in trials]) & np.isfinite(features).all(1)
    held = np.array([t["observed_success"] for t in trials], bool)
    objects = np.array([t["object"] for t in trials])
    rng = np.random.default_rng(seed)
    names = sorted(set(objects))
    rng.shuffle(names)
    n_folds = min(FOLDS, len(names))
    folds = [names[i::n_folds] for i in range(n_folds)]
    before = np.zeros(len(trials))
    after = np.zeros(len(trials))
    per_fold = []
    for left_out in folds:
        test = np.isin(objects, left_out)
        p, _ = fit(features[~test], valid[~test], held[~test], finger_width_px, rng) if (~test).any() else (DEFAULT_QUALITY, 0.0)
        before[test] = rescore(features[test], valid[test], finger_width_px, DEFAULT_QUALITY)
        after[test] = rescore(features[test], valid[test], finger_width_px, p)
        per_fold.append({"left_out": sorted(left_out), "before": spearman(before[test], held[test]),
                         "after": spearman(after[test], held[test]),
                         "fitted": {k: getattr(p, k) for k in SEARCH_RANGES}})
    fitted, rho_all = fit(features, valid, held, finger_width_px, rng)
    return {
        "held_out_trial_spearman_before": spearman(before, held),
        "held_out_trial_spearman_after": spearman(after, held),
        "folds": per_fold,
        "fitted_on_all": {k: getattr(fitted, k) for k in SEARCH_RANGES},
        "fitted_on_all_trial_spearman": rho_all,
        "defaults": {k: getattr(DEFAULT_QUALITY, k) for k in SEARCH_RANGES},
        "fixed": [f.name for f in fields(QualityParams) if f.name not in SEARCH_RANGES] + ["S_f knots (params.py)"],
    }


def calibration_markdown(c: dict) -> str:
    def f(x) -> str:
        return "n/a" if x is None or not np.isfinite(x) else f"{x:.3f}"

    lines = [
        "### Calibration beyond the dissertation (leave objects out)",
        "",
        "The zero-score thresholds of D_t, R_r, S_a and the weight k of eq. (3.21) fitted to these trials "
        f"(per-trial Spearman, score vs held), in {len(c['folds'])} folds that each leave a group of objects out. "
        "Spearman on the left-out objects (pooled over the folds):",
        "",
        "| | shipped defaults | calibrated |",
        "|---|---|---|",
        f"| per-trial Spearman, left-out objects | {f(c['held_out_trial_spearman_before'])} | {f(c['held_out_trial_spearman_after'])} |",
    ]
    for fold in c["folds"]:
        lines.append(f"| fold left out: {', '.join(fold['left_out'])} | {f(fold['before'])} | {f(fold['after'])} |")
    lines += ["", "| parameter | shipped | fitted on all objects |", "|---|---|---|"]
    for k, v in c["fitted_on_all"].items():
        lines.append(f"| {k} | {c['defaults'][k]:.3g} | {v:.3g} |")
    lines += ["", f"Not fitted: {', '.join(c['fixed'])}. The shipped defaults are unchanged (the lead decides)."]
    return "\n".join(lines)
