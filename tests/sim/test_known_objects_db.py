"""The simulated objects in a known-object database (issue 15, item 4): what the demo's vision
service locates by name. The nominal fill and its cache, and the simulated world writing every
scene's objects, as it renders them, at each reset; the database's locator sees the new entry."""
from __future__ import annotations

import subprocess
import sys

import zenoh

from schemas import keys
from schemas.sim import SimReset, SimScene
from services.common.client import call
from services.common.config import client_of
from services.sim.known_objects import fill_database, mesh_source, stored_source
from services.sim.objects import nominal_object
from services.sim.world import scene_specs
from services.vision.known import ObjectDatabase
from tests.conftest import REPO, wait_for_token


def test_a_fill_skips_what_is_there_and_rewrites_what_a_scene_changed(tmp_path):
    first = fill_database(tmp_path, ["mug", "can"])
    assert [f.added for f in first] == [True, True]
    assert stored_source(ObjectDatabase(tmp_path), "mug") == mesh_source(nominal_object("mug"))[1]
    assert not any(f.added for f in fill_database(tmp_path, ["mug", "can"]))
    mug_of_seed_4 = scene_specs(4, ["mug"])[0]
    again = fill_database(tmp_path, [mug_of_seed_4, "can"])
    assert [(f.name, f.added) for f in again] == [("mug", True), ("can", False)]
    assert stored_source(ObjectDatabase(tmp_path), "mug") == mesh_source(mug_of_seed_4)[1]
    # By name, a scene's own mug stays: the nominal one is only for names the database lacks.
    assert not any(f.added for f in fill_database(tmp_path, ["mug", "can"]))
    assert stored_source(ObjectDatabase(tmp_path), "mug") == mesh_source(mug_of_seed_4)[1]


def test_each_reset_writes_the_scenes_objects_and_the_locator_follows(router, tmp_path):
    db_root = tmp_path / "objects"
    proc = subprocess.Popen([sys.executable, "-m", "services.sim", "serve", "-e", router, "--set", "camera_fps=0",
                             "--set", f"known_objects_db={db_root}"], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        with zenoh.open(client_of(router)) as session:
            wait_for_token(session, keys.alive_key("demo", "sim"), present=True, timeout_s=60)
            db = ObjectDatabase(db_root)
            sizes = []
            for seed in (4, 5):
                call(session, keys.SIM_RESET.key("demo"), SimReset(seed=seed, objects=["mug", "box_cube"]), SimScene, 60)
                specs = scene_specs(seed, ["mug", "box_cube"])
                for spec in specs:   # the very meshes this scene renders
                    assert stored_source(db, spec.name) == mesh_source(spec)[1]
                sizes.append(db.locator("mug").diameter_m)
            assert sizes[0] != sizes[1]      # the locator was trained anew on the rewritten entry
    finally:
        proc.terminate()
        proc.wait(20)
