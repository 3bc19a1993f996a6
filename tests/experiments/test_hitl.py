"""The sec. 8.3 experiment of `make eval` (experiments/hitl.py): its quick run end to end, and its
case-wise counts and paired tests on outcomes written by hand."""
from __future__ import annotations

import json

import numpy as np
import pytest

from experiments.hitl import (MEASURES, Attempt, HitlParams, Outcome, Scene, case_counts, failures, run,
                              scanned_objects, wilcoxon)
from experiments.report import EvalSettings, write_report


def test_quick_run_compares_both_systems_and_names_every_failure(tmp_path):
    section = run(EvalSettings(quick=True, seed=0), tmp_path, progress=False)
    n = section.numbers
    assert n["scenes"] == 3 and n["paths"].get("b1", 0) >= 1             # the spoon goes path b1
    assert {"1: thin", "box", "all"} <= set(n["held"])
    if scanned_objects():
        assert "scanned" in n["held"]
    thin = n["held"]["1: thin"]
    assert thin["detector"] == 0 and 0 <= thin["hitl"] <= thin["scenes"]   # group 1: no detector grasp
    assert n["paired_scenes"] >= 1
    for name, *_ in MEASURES:
        r = n["wilcoxon"][name]
        assert r["n"] == n["paired_scenes"] and np.isfinite(r["detector_mean"]) and np.isfinite(r["hitl_mean"])
    cases = n["cases"]
    assert sum(cases[k] for k in ("both held", "only HitL held", "only detector held", "neither held")) == n["scenes"]
    assert sum(cases[f"HitL moved less on {k} of 3 measures"] for k in range(4)) == n["paired_scenes"]
    assert n["causes"]["detector"].get("no_detection", 0) >= 1
    for fig in section.figures:                                          # the plots, linked from the text
        assert fig.read_bytes()[:4] == b"\x89PNG" and fig.name in section.markdown and fig.name.startswith("hitl_")
    report = write_report([section], tmp_path, "# test")
    assert "sec. 8.3" in report.read_text() and "no_detection" in report.read_text()
    json.loads((tmp_path / "results.json").read_text())


def _trial(success: bool, t_mm: float, r_deg: float, tilt_mm: float) -> dict:
    return dict(success=success, observed_unstable=False, observed_success=success, translation_m=t_mm / 1e3,
                rotation_rad=float(np.radians(r_deg)), tilt_m=tilt_mm / 1e3)


def _outcome(i: int, detector: dict | None, hitl: dict | None) -> Outcome:
    cause = lambda t: None if t and t["success"] else "closed_on_nothing"  # noqa: E731
    return Outcome(Scene(i, ("box_cube",), i, "box"), "a" if detector else "b1",
                   Attempt(detector, cause(detector) if detector else "no_detection"), Attempt(hitl, cause(hitl)))


def test_case_counts_and_paired_tests_follow_sec_8_3_2():
    outcomes = [
        _outcome(0, _trial(True, 5, 4, 3), _trial(True, 1, 1, 0)),        # less on all three
        _outcome(1, _trial(True, 5, 4, 0), _trial(True, 1, 1, 0.1)),      # less on two, the tilt a tie
        _outcome(2, _trial(False, 1, 1, 1), _trial(True, 2, 2, 2)),       # more on all three, only HitL held
        _outcome(3, _trial(True, 3, 3, 3), _trial(False, 2, 3.1, 4)),     # less on one, only the detector held
        _outcome(4, None, _trial(True, 1, 1, 0)),                         # no detection: not paired
    ]
    cases = case_counts(outcomes, HitlParams())
    held = (cases["both held"], cases["only HitL held"], cases["only detector held"], cases["neither held"])
    assert held == (2, 2, 1, 0)
    assert [cases[f"HitL moved less on {k} of 3 measures"] for k in (3, 2, 1, 0)] == [1, 1, 1, 1]
    assert cases["HitL moved more on all 3 measures"] == 1
    assert cases["HitL moved no more on any measure (ties within tolerance)"] == 2   # scenes 0 and 1
    assert cases["paired scenes"] == 4
    tests = wilcoxon(outcomes)
    assert tests["translation"]["n"] == 4
    assert tests["translation"]["detector_mean"] == pytest.approx(3.5)
    assert tests["translation"]["hitl_mean"] == pytest.approx(1.5)
    assert tests["translation"]["hitl_less"] == 3 and 0 < tests["translation"]["p"] <= 1
    rows = failures(outcomes)
    assert {(r["scene"], r["system"], r["cause"]) for r in rows} == {
        (2, "detector", "closed_on_nothing"), (3, "HitL", "closed_on_nothing"), (4, "detector", "no_detection")}
