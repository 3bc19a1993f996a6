"""`python -m experiments --quick`: the smoke test of make eval (the structure, not the values)."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_quick_eval_writes_the_report_plots_and_computed_numbers(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-m", "experiments", "--quick", "--only", "score_vs_physics",
                           "--out", str(tmp_path)], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = (tmp_path / "report.md").read_text()
    assert report.startswith("# Evaluation report")
    assert "## Score vs physics (Fig. 8.2)" in report
    for heading in ("### Scorers on the same grasps", "### Failure reasons", "### Per object", "### Calibration"):
        assert heading in report
    assert "](fig82_score_vs_physics.png)" in report and (tmp_path / "fig82_score_vs_physics.png").stat().st_size > 10_000
    numbers = json.loads((tmp_path / "results.json").read_text())["Score vs physics (Fig. 8.2)"]
    assert numbers["trials"] >= 20 and set(numbers["objects"]) == {"box_cube", "cup", "spoon"}
    ours = numbers["scorers"]["ours (truth silhouette)"]
    for key in ("trial_spearman", "bin_spearman", "auc", "movement_spearman_held"):
        assert math.isfinite(ours[key]) and -1 <= ours[key] <= 1
        lo, hi = ours[f"{key}_ci95"]
        assert lo <= hi
    assert sum(numbers["bins_truth"]["count"]) == numbers["trials"]
    assert sum(numbers["failure_reasons"].values()) == numbers["trials"]
    assert sum(map(sum, numbers["failure_reasons_per_bin"].values())) == numbers["trials"]
    assert numbers["failure_reasons"].get("None", 0) == sum(t["observed_success"] for t in _trials(tmp_path))
    assert math.isfinite(numbers["scorers"]["Ferrari-Canny epsilon (truth)"]["trial_spearman"])
    assert math.isfinite(numbers["calibration"]["held_out_trial_spearman_after"])


def _trials(out_dir: Path) -> list[dict]:
    scenes = json.loads((out_dir / "score_vs_physics_trials.json").read_text())
    return [t for s in scenes for t in s["trials"] if "unreachable" not in t]
