"""The calibration rescoring is the measure's own scoring, and the fit finds a better setting."""
from __future__ import annotations

import numpy as np
import pytest

from experiments.calibration import calibrate, fit, rescore
from experiments.stats import spearman
from services.refine.quality import DEFAULT_QUALITY, evaluate_batch


def test_rescoring_stored_features_with_the_defaults_gives_the_measures_scores():
    mask = np.zeros((200, 300), bool)
    mask[80:120, 60:240] = True
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(40, 260, 300), rng.uniform(50, 150, 300), rng.uniform(0, np.pi, 300)])
    q = evaluate_batch(mask, poses, open_width_px=120, finger_width_px=20, n_lines=5)
    valid = ~q.collision & ~q.missing
    assert valid.sum() > 50
    assert rescore(q.features, valid, 20.0, DEFAULT_QUALITY) == pytest.approx(q.score)


def _synthetic(n: int, rng: np.random.Generator, objects: int = 4) -> list[dict]:
    # Held depends on the translation predictor only, with a threshold the defaults do not know:
    # D_t < 0.3 holds. Rotation is noise that the default (weight 0.9 on the minimum) lets dominate.
    d_t = rng.uniform(0, 1, n)
    r_r = rng.uniform(0, 55, n)
    held = d_t < 0.3
    return [{"features": [d_t[i], r_r[i], 5.0, 1.0], "collision_indicator": False, "missing_indicator": False,
             "observed_success": bool(held[i]), "object": f"o{i % objects}"} for i in range(n)]


def test_the_fit_improves_the_held_out_spearman_on_outcomes_the_defaults_misjudge():
    rng = np.random.default_rng(1)
    trials = _synthetic(400, rng)
    features = np.array([t["features"] for t in trials])
    held = np.array([t["observed_success"] for t in trials])
    valid = np.ones(len(trials), bool)
    p, rho = fit(features, valid, held, 20.0, np.random.default_rng(2))
    assert rho > spearman(rescore(features, valid, 20.0, DEFAULT_QUALITY), held) + 0.05
    c = calibrate(trials, seed=0, finger_width_px=20.0)
    assert len(c["folds"]) == 4 and all(f["left_out"] for f in c["folds"])
    assert c["held_out_trial_spearman_after"] > c["held_out_trial_spearman_before"] + 0.05
    assert set(c["fitted_on_all"]) == set(c["defaults"])
