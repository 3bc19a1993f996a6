"""``python -m services.sim export-models DIR`` writes meshes that ``python -m services.vision.known add`` takes:
the way a simulated demo fills the known-object database without the vision service importing the simulator."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from services.sim.meshes import mesh_of_spec
from services.sim.world import scene_specs
from tests.conftest import REPO

SCENE, SEED = ["box_long", "mug", "mug"], 3     # a name twice: both are exported, apart


def run(*argv: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *argv], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)


def test_exported_models_go_into_the_object_database(tmp_path):
    out = run("services.sim", "export-models", str(tmp_path / "meshes"), "--objects", ",".join(SCENE),
              "--seed", str(SEED))
    assert out.returncode == 0, out.stderr
    commands = out.stdout.split("\n")[:-1]
    assert [c.split()[4] for c in commands] == ["box_long", "mug_2", "mug_3"]

    env = {**os.environ, "HITL_OBJECT_DB": str(tmp_path / "db")}
    for command in commands:                          # the printed commands, as a user would paste them
        added = run(*command.split()[2:], env=env)
        assert added.returncode == 0, added.stderr
    listed = run("services.vision.known", "list", "--json", env=env)
    assert listed.returncode == 0, listed.stderr
    objects = {o["name"]: o for o in json.loads(listed.stdout)["objects"]}
    assert sorted(objects) == ["box_long", "mug_2", "mug_3"]

    # Each model is the seeded scene's object, in metres: its bounds' diagonal is the simulator mesh's.
    for name, spec in zip(["box_long", "mug_2", "mug_3"], scene_specs(SEED, SCENE)):
        mesh = mesh_of_spec(spec)
        diagonal_m = np.linalg.norm(mesh.get_max_bound() - mesh.get_min_bound())
        assert abs(objects[name]["diameter_m"] - diagonal_m) < 0.003, name


def test_export_refuses_an_unknown_object(tmp_path):
    out = run("services.sim", "export-models", str(tmp_path), "--objects", "unicorn")
    assert out.returncode == 2 and "unknown object 'unicorn'" in out.stderr
    assert not list(tmp_path.iterdir())
