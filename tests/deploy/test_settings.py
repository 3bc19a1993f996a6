"""Each service's settings file in deploy/ parses and validates in the service's own start-up, and
a bad value stops the service with a message naming the field."""
from __future__ import annotations

import json
import subprocess
import sys
import tomllib

from services.orchestrator.system import load_system
from tests.conftest import REPO

SYSTEM = load_system()

#: A value each service refuses, deep in one of its parameter groups, and the field the message names.
BAD_VALUES = {
    "vision": ("locate.min_fitness=1.5", "locate: min_fitness"),
    "detect": ("detector.seeds=0", "detector.seeds"),
    "refine": ("refinement.quality.min_score_weight=2", "refinement.quality: min_score_weight"),
    "motion": ("assist.velocity_deadman_s=0.001", "assist: velocity_deadman_s"),
    "orchestrator": ("timeouts.execute_s=0", "timeouts: execute_s"),
    "sim": ("camera_fps=-1", "camera_fps"),
}


def start(name: str, *extra: str) -> subprocess.Popen:
    """The service's own ``python -m`` entry, as its supervisor runs it, but only as far as its settings."""
    entry = SYSTEM.services[name]
    return subprocess.Popen([sys.executable, "-m", *entry.module_args(), "--check-settings", *extra], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=120)
    return proc.returncode, out, err


def test_every_settings_file_loads_in_its_service():
    procs = {name: start(name) for name in SYSTEM.services}  # in parallel: each pays its imports
    for name, proc in procs.items():
        rc, out, err = finish(proc)
        assert rc == 0, f"{name}: {err}"
        effective = json.loads(out)
        assert effective["robot"] == "demo"
        for path in SYSTEM.services[name].settings_paths:
            written = tomllib.loads(path.read_text())
            assert written and _subset(written, effective), f"{name}, {path.name}: {written} not in {effective}"


def _subset(written, effective) -> bool:
    """Every value the file writes is the service's effective value (tables compared key by key)."""
    if isinstance(written, dict):
        return isinstance(effective, dict) and all(k in effective and _subset(v, effective[k]) for k, v in written.items())
    return written == effective


def test_the_files_values_reach_the_settings():
    rc, out, err = finish(start("detect", "--set", "detector.seeds=32"))
    assert rc == 0, err
    assert json.loads(out)["detector"]["seeds"] == 32          # --set wins over the file ...
    rc, out, _ = finish(start("refine"))
    assert json.loads(out)["refinement"]["score_threshold"] == 0.95   # ... which is read


def test_every_service_that_checks_arm_poses_reads_the_one_arm_file():
    """Motion, detect, refine and the simulated world agree on the arm: all read deploy/arm.toml,
    and a value there reaches each of them."""
    users = [name for name, entry in SYSTEM.services.items() if "arm.toml" in entry.settings]
    assert set(users) == {"motion", "detect", "refine", "sim"}
    arms = {}
    for name in users:
        rc, out, err = finish(start(name, "--set", "arm.reach_m=0.85"))
        assert rc == 0, f"{name}: {err}"
        arms[name] = json.loads(out)["arm"]
    assert arms["motion"] == arms["detect"] == arms["refine"] == arms["sim"] and arms["motion"]["reach_m"] == 0.85
    assert arms["motion"]["workspace"] == tomllib.loads((SYSTEM.services["motion"].settings_paths[0]).read_text())["arm"]["workspace"]


def test_a_bad_value_stops_each_service_naming_the_field():
    procs = {name: start(name, "--set", BAD_VALUES[name][0]) for name in SYSTEM.services}
    for name, proc in procs.items():
        rc, out, err = finish(proc)
        assert rc == 2 and out == "", f"{name}: rc {rc}, {out}{err}"
        assert BAD_VALUES[name][1] in err, f"{name}: {err}"


def test_a_bad_value_in_a_file_names_the_file_and_the_field(tmp_path):
    entry = SYSTEM.services["refine"]
    bad = tmp_path / "refine.toml"
    bad.write_text(entry.settings_paths[-1].read_text().replace("score_threshold = 0.95", "score_threshold = 1.5"))
    proc = subprocess.run([sys.executable, "-m", "services.refine", "--settings", str(bad), "--check-settings"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert str(bad) in proc.stderr and "refinement: score_threshold must be in (0, 1], got 1.5" in proc.stderr
    unknown = tmp_path / "typo.toml"
    unknown.write_text("[refinement]\nscore_treshold = 0.9\n")
    proc = subprocess.run([sys.executable, "-m", "services.refine", "--settings", str(unknown), "--check-settings"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "refinement.score_treshold: unknown setting" in proc.stderr
