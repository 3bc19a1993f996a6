"""Known objects (sec. 4.3) on frames of the simulated world: the database and its CLI, the pose by
PPF matching + burst voting + ICP within 5 mm and 5 deg, the accept/reject suggestion for a false
match, and the typed error for bad input."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import open3d as o3d
import pytest

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from services.sim.world import SimWorld
from services.vision.known import KnownObjectError, ObjectDatabase, model_from_cloud
from services.vision.known.__main__ import main as known_cli
from services.vision.known.pose import DEFAULT_ACCEPT, KnownObjectLocator
from services.sim.evaluation import look_at, pose_error
from services.sim.meshes import export_models, mesh_of_spec

SCENE = ["box_long", "mug", "bottle", "banana", "cup", "remote"]
ROUND = {"bottle", "cup"}                 # bodies of revolution: only their axis has a direction
EYE_M, TARGET_M = (0.3, 0.0, 0.5), (0.5, 0.0, 0.0)   # one view over the whole table region, 0.55 m away
POSITION_TOL_M, ROTATION_TOL_DEG = 0.005, 5.0          # the bar


def burst(seed: int):
    """(RGBD burst of 5, instance ids of its first frame, ground truth, object specs)."""
    with SimWorld() as world:
        truth = world.reset(seed, SCENE)
        world.move_to(look_at(EYE_M, TARGET_M, world.T_gripper_cam), speed_mps=0.5)
        assert world.run_until_idle()
        frames, ids = world.capture_with_ids(5)
        return frames, ids[0], truth, list(world.objects)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """Two cluttered scenes and a database holding their objects, exported from the simulator as
    ``python -m services.sim export-models`` does and added through the CLI."""
    out = {}
    for seed in (0, 1):
        frames, ids, truth, specs = burst(seed)
        root = tmp_path_factory.mktemp(f"db{seed}")
        for name, mesh_file in export_models(specs, tmp_path_factory.mktemp(f"meshes{seed}")).items():
            assert known_cli(["add", name, "--mesh", str(mesh_file), "--db", str(root)]) == 0
        out[seed] = frames, ids, truth, specs, ObjectDatabase(root)
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_known_objects_are_located_within_5_mm_and_5_deg(scenes, seed):
    frames, ids, truth, specs, db = scenes[seed]
    for k, spec in enumerate(specs):
        result = db.locator(spec.name).locate(frames, mask=ids == k + 1)
        dt, dr = pose_error(result.T_base_obj, truth[k].T_base_obj, spec, round_about_z=spec.name in ROUND)
        assert dt < POSITION_TOL_M and dr < ROTATION_TOL_DEG, f"{spec.name}: {dt * 1e3:.1f} mm, {dr:.1f} deg"
        assert result.accepted, f"{spec.name}: {result.reason}"
        assert result.frames_agreeing == result.frames == 5 and result.vote_share == 1.0
        # The pose in the first camera frame is the same pose.
        np.testing.assert_allclose(frames[0].T_base_cam @ result.T_cam_obj, result.T_base_obj, atol=1e-9)


def test_a_wrong_model_is_flagged_for_rejection(scenes):
    frames, ids, _, specs, db = scenes[0]
    names = [s.name for s in specs]
    for model_name, crop_name in [("box_long", "mug"), ("mug", "box_long"), ("banana", "remote"), ("bottle", "banana")]:
        result = db.locator(model_name).locate(frames, mask=ids == names.index(crop_name) + 1)
        assert not result.accepted, f"{model_name} on {crop_name} was accepted"
        assert result.reason


def test_a_glitched_frame_is_outvoted(scenes):
    frames, ids, truth, specs, db = scenes[0]
    k = [s.name for s in specs].index("box_long")
    mask = ids == k + 1
    glitched = list(frames)
    depth = frames[2].depth_m.copy()
    depth[mask] = np.roll(depth, 40, axis=1)[mask] + 0.04   # the object's pixels read another place
    glitched[2] = replace(frames[2], depth_m=depth)
    result = db.locator("box_long").locate(glitched, mask=mask)
    dt, dr = pose_error(result.T_base_obj, truth[k].T_base_obj, specs[k])
    assert dt < POSITION_TOL_M and dr < ROTATION_TOL_DEG, f"{dt * 1e3:.1f} mm, {dr:.1f} deg"
    assert result.frames_agreeing == 4 and result.vote_share < 1.0


def test_without_camera_poses_the_result_is_in_the_camera_frame(scenes):
    frames, ids, truth, specs, db = scenes[0]
    k = [s.name for s in specs].index("remote")
    T_base_cam = frames[0].T_base_cam
    result = db.locator("remote").locate([replace(f, T_base_cam=None) for f in frames], mask=ids == k + 1)
    assert result.T_base_obj is None
    dt, dr = pose_error(T_base_cam @ result.T_cam_obj, truth[k].T_base_obj, specs[k])
    assert dt < POSITION_TOL_M and dr < ROTATION_TOL_DEG


def test_a_bounding_box_crop_finds_the_box_and_says_the_table_lowers_the_fitness(scenes):
    frames, ids, truth, specs, db = scenes[0]
    k = [s.name for s in specs].index("box_long")
    rows, cols = np.nonzero(ids == k + 1)
    bbox = (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
    result = db.locator("box_long").locate(frames, bbox_px=bbox)
    dt, dr = pose_error(result.T_base_obj, truth[k].T_base_obj, specs[k])
    assert dt < POSITION_TOL_M and dr < ROTATION_TOL_DEG, f"{dt * 1e3:.1f} mm, {dr:.1f} deg"
    assert result.fitness < DEFAULT_ACCEPT.min_fitness and "explains" in result.reason   # the table in the box


def test_a_model_from_a_recorded_cloud_gets_outward_normals_and_locates(scenes, tmp_path):
    frames, ids, truth, specs, _ = scenes[0]
    k = [s.name for s in specs].index("box_long")
    cloud = np.asarray(mesh_of_spec(specs[k]).sample_points_poisson_disk(6000).points)
    np.save(tmp_path / "scan.npy", cloud)
    db = ObjectDatabase(tmp_path / "db")
    assert known_cli(["add", "scanned_box", "--cloud", str(tmp_path / "scan.npy"), "--db", str(db.root)]) == 0
    model = db.get("scanned_box").model
    outward = np.einsum("ij,ij->i", model.points_obj - model.points_obj.mean(0), model.normals_obj) > 0
    assert outward.mean() > 0.95
    result = db.locator("scanned_box").locate(frames, mask=ids == k + 1)
    dt, dr = pose_error(result.T_base_obj, truth[k].T_base_obj, specs[k])
    assert dt < POSITION_TOL_M and dr < ROTATION_TOL_DEG and result.accepted


# --- the database and its CLI --------------------------------------------------------------------------


@pytest.fixture
def box_mesh(tmp_path):
    """A 60 x 40 x 30 mm box as an STL file in millimetres."""
    path = tmp_path / "box_mm.stl"
    mesh = o3d.geometry.TriangleMesh.create_box(60, 40, 30)
    mesh.compute_triangle_normals()
    o3d.io.write_triangle_mesh(str(path), mesh)
    return path


GRASP = {"T_obj_gripper": [[0, 1, 0, 0.03], [1, 0, 0, 0.02], [0, 0, -1, 0.06], [0, 0, 0, 1]], "width_m": 0.05}


def test_cli_adds_lists_and_removes_with_grasps(tmp_path, box_mesh, capsys):
    db = tmp_path / "db"
    grasps = tmp_path / "grasps.json"
    grasps.write_text(json.dumps({"grasps": [GRASP]}))
    assert known_cli(["add", "box", "--mesh", str(box_mesh), "--scale", "0.001", "--grasps", str(grasps),
                      "--class-name", "box", "--db", str(db)]) == 0
    obj = ObjectDatabase(db).get("box")
    assert obj.class_name == "box" and len(obj.grasps) == 1
    np.testing.assert_allclose(obj.grasps[0].T_obj_gripper, GRASP["T_obj_gripper"])
    assert obj.grasps[0].width_m == 0.05
    np.testing.assert_allclose(obj.model.points_obj.min(0), [0, 0, 0], atol=1e-3)     # the mesh's own frame, in m
    np.testing.assert_allclose(obj.model.points_obj.max(0), [0.06, 0.04, 0.03], atol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(obj.model.normals_obj, axis=1), 1.0, atol=1e-6)
    capsys.readouterr()
    assert known_cli(["--db", str(db), "list", "--json"]) == 0          # --db before or after the command
    listed = json.loads(capsys.readouterr().out)
    assert [o["name"] for o in listed["objects"]] == ["box"] and listed["objects"][0]["grasps"] == 1
    assert known_cli(["add", "box", "--mesh", str(box_mesh), "--scale", "0.001", "--db", str(db)]) == 2
    assert "already" in capsys.readouterr().err
    assert known_cli(["add", "box", "--mesh", str(box_mesh), "--scale", "0.001", "--force", "--db", str(db)]) == 0
    assert ObjectDatabase(db).get("box").grasps == ()
    assert known_cli(["remove", "box", "--db", str(db)]) == 0
    assert ObjectDatabase(db).names() == []


@pytest.mark.parametrize("args, message", [
    (["add", "box", "--mesh", "{mesh}"], "Is the unit right"),                    # millimetres without --scale
    (["add", "../box", "--mesh", "{mesh}", "--scale", "0.001"], "not allowed"),
    (["add", "box", "--mesh", "{tmp}/missing.obj"], "no such file"),
    (["add", "box", "--cloud", "{tmp}/grasps.json"], "not a cloud file"),
    (["add", "box", "--mesh", "{mesh}", "--scale", "0.001", "--grasps", "{tmp}/grasps.json"], "width_m"),
    (["remove", "nothing"], "no object"),
])
def test_cli_refuses_bad_input_with_a_message(tmp_path, box_mesh, capsys, args, message):
    (tmp_path / "grasps.json").write_text(json.dumps([{**GRASP, "width_m": 0.2}]))     # wider than the stroke
    args = [a.format(mesh=box_mesh, tmp=tmp_path) for a in args] + ["--db", str(tmp_path / "db")]
    assert known_cli(args) == 2
    assert message in capsys.readouterr().err


def test_damaged_entries_and_unknown_names_raise_known_object_error(tmp_path, box_mesh):
    db = ObjectDatabase(tmp_path / "db")
    assert known_cli(["add", "box", "--mesh", str(box_mesh), "--scale", "0.001", "--db", str(db.root)]) == 0
    with pytest.raises(KnownObjectError, match="no object 'cup'.*known: box"):
        db.get("cup")
    with pytest.raises(KnownObjectError, match="not allowed"):
        db.get("../box")
    folder = db.root / "box"
    damage = [
        ("grasps.json", "{not json", "grasps.json: not readable JSON"),
        ("grasps.json", json.dumps([{"T_obj_gripper": np.diag([2, 1, 1, 1]).tolist(), "width_m": 0.01}]), "not a rigid"),
        ("object.json", json.dumps({"format": 99, "name": "box"}), "not a format-1 entry"),
        ("model.ply", "ply\nformat ascii 1.0\nend_header\n", "model.ply: missing, unreadable"),
    ]
    for file, text, message in damage:
        original = (folder / file).read_bytes()
        (folder / file).write_text(text)
        with pytest.raises(KnownObjectError, match=message):
            ObjectDatabase(db.root).get("box")
        (folder / file).write_bytes(original)
    ObjectDatabase(db.root).get("box")                           # repaired, it reads again


def test_bad_crops_raise_known_object_error(scenes):
    frames, ids, _, specs, db = scenes[0]
    locator: KnownObjectLocator = db.locator("mug")
    mask = ids == [s.name for s in specs].index("mug") + 1
    h, w = frames[0].shape
    with pytest.raises(KnownObjectError, match="valid depth points"):
        locator.locate(frames, mask=np.zeros((h, w), bool))
    with pytest.raises(KnownObjectError, match="mask or its bounding box"):
        locator.locate(frames)
    with pytest.raises(KnownObjectError, match="holds no pixel"):
        locator.locate(frames, bbox_px=(w + 10, 0, w + 50, 40))
    with pytest.raises(KnownObjectError, match="the mask is"):
        locator.locate(frames, mask=mask[:-1])
    with pytest.raises(KnownObjectError, match="2 masks for 5 frames"):
        locator.locate(frames, mask=[mask, mask])
    with pytest.raises(KnownObjectError, match="every frame of the burst"):
        locator.locate([frames[0], replace(frames[1], T_base_cam=None)], mask=mask)
    with pytest.raises(KnownObjectError, match="at least one frame"):
        locator.locate([], mask=mask)
    with pytest.raises(KnownObjectError, match="at least 50 points"):
        model_from_cloud(np.zeros((3, 3)))
    assert issubclass(KnownObjectError, ValueError)
