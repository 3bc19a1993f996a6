"""User mesh files in the simulated world: the scanned objects of ../shared/objects, the three
failures of issue 13's defect 7, and the command lines that take a mesh."""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import trimesh

from services.sim import SCANNED_ASSET_DIR  # (importing services.sim sets MUJOCO_GL before mujoco)
from services.sim.__main__ import main as sim_cli
from services.sim.objects import MeshObject
from services.sim.trial import trial_on_object
from services.sim.world import TABLE_TOP_Z_M, SimWorld
from services.vision.known.__main__ import main as known_cli
from services.vision.known.database import ObjectDatabase

REPO = Path(__file__).resolve().parents[2]
SHARED_OBJECTS = REPO.parent / "shared" / "objects"
YCB = ("YcbChipsCan", "YcbCrackerBox", "YcbHammer", "YcbPear", "YcbStrawberry", "YcbTennisBall")
needs_shared = pytest.mark.skipif(not SHARED_OBJECTS.is_dir(), reason=f"{SHARED_OBJECTS} is not here")
#: Their V-HACD collision files: the shared folder's, or the copies shipped for the data generator (CI).
SCANNED_COLLISION = SHARED_OBJECTS if SHARED_OBJECTS.is_dir() else SCANNED_ASSET_DIR


@pytest.fixture(scope="module")
def world():
    with SimWorld() as w:
        yield w


def _collision_geoms(world: SimWorld) -> np.ndarray:
    m = world.model
    return np.flatnonzero((m.geom_bodyid == m.body("obj0").id) & (m.geom_contype > 0))


def _inside_a_part(world: SimWorld, p_obj: np.ndarray) -> bool:
    """Whether a point of the object frame lies inside the bounding box of one of its collision parts."""
    T = world.ground_truth()[0].T_base_obj
    p_base = T[:3, :3] @ p_obj + T[:3, 3]
    for g in _collision_geoms(world):
        local = world.data.geom_xmat[g].reshape(3, 3).T @ (p_base - world.data.geom_xpos[g])
        center, half = world.model.geom_aabb[g, :3], world.model.geom_aabb[g, 3:]
        if np.all(np.abs(local - center) <= half):
            return True
    return False


def _box_corners(lo, hi) -> np.ndarray:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for k in (0, 1) for j in (0, 1) for i in (0, 1)])


def _vhacd_obj(boxes: list[np.ndarray], tag: str = "o") -> str:
    """Convex boxes as V-HACD writes them: one block each, quad faces, indices over the whole file."""
    quads = [(1, 3, 4, 2), (5, 6, 8, 7), (1, 2, 6, 5), (2, 4, 8, 6), (4, 3, 7, 8), (3, 1, 5, 7)]
    lines = []
    for k, corners in enumerate(boxes):
        lines.append(f"{tag} hull_{k}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in corners]
        lines += ["f " + " ".join(str(8 * k + i) for i in q) for q in quads]
    return "\n".join(lines) + "\n"


# A U of three convex boxes (two arms 12 cm long, 4 cm apart, and a bar): its hull covers the gap.
U_PARTS = [_box_corners([0, 0, 0], [0.12, 0.02, 0.03]), _box_corners([0, 0.06, 0], [0.12, 0.08, 0.03]),
           _box_corners([0, 0.02, 0], [0.02, 0.06, 0.03])]
U_GAP_OBJ = np.array([0.0, 0.0, 0.015])   # the middle of the gap, in the object frame (footprint centre at 0)


# --- the scanned objects of ../shared/objects ---------------------------------------------------


def test_every_scanned_collision_file_loads(caplog):
    with caplog.at_level(logging.WARNING):
        specs = {name: MeshObject(mesh=SCANNED_COLLISION / name / "collision_vhacd.obj").spec() for name in YCB}
    parts = {name: sum(k.startswith("part") for k in s.meshes) for name, s in specs.items()}
    assert parts == {"YcbChipsCan": 1, "YcbCrackerBox": 1, "YcbHammer": 9, "YcbPear": 1, "YcbStrawberry": 1,
                     "YcbTennisBall": 1}
    assert "WARNING" not in caplog.text                  # metres, z up, no degenerate part: nothing to say
    assert 0.02 < np.ptp(specs["YcbStrawberry"].meshes["part0"].vertices_m, axis=0).max() < 0.07   # about 5 cm


@needs_shared
def test_the_shared_visual_mesh_and_urdf_load(caplog):
    with caplog.at_level(logging.WARNING):
        visual = MeshObject(mesh=SHARED_OBJECTS / "YcbCrackerBox" / "textured_simple_reoriented.obj").spec()
        urdf = MeshObject(mesh=SHARED_OBJECTS / "YcbCrackerBox" / "model.urdf").spec()
    assert "WARNING" not in caplog.text
    # The textured box and its URDF: the scanned visual mesh, the V-HACD box beside it as collision.
    for spec in (visual, urdf):
        assert len(spec.meshes["visual"].faces) > 10000
        size = np.ptp(spec.meshes["visual"].vertices_m, axis=0)
        np.testing.assert_allclose(np.sort(size), [0.072, 0.164, 0.213], atol=0.003)
        assert sum(k.startswith("part") for k in spec.meshes) == 1


def test_the_default_trial_runs_on_a_scanned_multi_part_object(world):
    result = trial_on_object(world, str(SCANNED_COLLISION / "YcbHammer" / "collision_vhacd.obj"), seed=0)
    assert not result.collision
    assert result.success                              # the hammer's handle


@needs_shared
def test_the_default_trial_runs_on_the_shared_urdf(world):
    result = trial_on_object(world, str(SHARED_OBJECTS / "YcbCrackerBox" / "model.urdf"), seed=0)
    assert not result.collision
    assert result.success                              # the box across its 7 cm side


# --- defect 7 (issue 13): each of its three failures ---------------------------------------------


def test_quad_faces_are_read_by_the_known_object_database(tmp_path, capsys):
    # Defect 7, failure 1: "OBJ quad faces are dropped (no triangles could be read)".
    path = tmp_path / "box_quads.obj"
    path.write_text(_vhacd_obj([_box_corners([0, 0, 0], [0.06, 0.04, 0.03])]))
    db = tmp_path / "db"
    assert known_cli(["add", "box", "--mesh", str(path), "--db", str(db)]) == 0, capsys.readouterr().err
    model = ObjectDatabase(db).get("box").model
    np.testing.assert_allclose(model.points_obj.max(0) - model.points_obj.min(0), [0.06, 0.04, 0.03], atol=2e-3)


def test_a_coacd_part_under_4_vertices_is_dropped_not_passed_to_mujoco(world, tmp_path, monkeypatch, caplog):
    # Defect 7, failure 2: "CoACD parts with fewer than 4 vertices stop MuJoCo". CoACD emits such parts
    # on some real scans; none of the inputs tried here made the installed coacd do it, so its real
    # output gets one appended, as observed (a stand-in for that rare output of a third-party library).
    import coacd

    real = coacd.run_coacd
    sliver = [np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.01, 0.0]]), np.array([[0, 1, 2]])]
    monkeypatch.setattr(coacd, "run_coacd", lambda mesh, **kw: list(real(mesh, **kw)) + [sliver])
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))    # nothing of this run in the user's cache
    # A box with a loose flap (one triangle beside it): no convex solid, so CoACD decomposes it (in
    # seconds; CoACD takes 10 s or more for boxes that touch).
    corners = _box_corners([0, 0, 0], [0.05, 0.04, 0.03])
    flap = trimesh.Trimesh([[0.07, 0, 0], [0.09, 0, 0], [0.07, 0.02, 0]], [[0, 1, 2]])
    path = tmp_path / "flap.stl"
    trimesh.util.concatenate([trimesh.Trimesh(corners, trimesh.convex.convex_hull(corners).faces), flap]).export(path)
    with caplog.at_level(logging.WARNING):
        (state,) = world.reset(0, [str(path)])
    assert "flap.stl: collision part" in caplog.text and "(CoACD) dropped: 3 distinct vertices" in caplog.text
    assert world.at_rest and len(_collision_geoms(world)) >= 2
    assert state.bounds_base[1, 2] - state.bounds_base[0, 2] == pytest.approx(0.03, abs=0.003)


def test_a_flat_vhacd_part_is_dropped_not_passed_to_mujoco(world, tmp_path, caplog):
    # Defect 7, failure 2 again, from a collision file: a flat part (4 coplanar vertices) stopped MuJoCo
    # with "coplanar vertices, cannot compute convex hull".
    flat = _box_corners([0, 0, 0.03], [0.06, 0.04, 0.03])
    text = _vhacd_obj([_box_corners([0, 0, 0], [0.06, 0.04, 0.03]), flat])
    (tmp_path / "collision_vhacd.obj").write_text(text)
    with caplog.at_level(logging.WARNING):
        world.reset(0, [str(tmp_path / "collision_vhacd.obj")])
    assert "collision_vhacd.obj: collision part hull_1 dropped: flat" in caplog.text
    assert len(_collision_geoms(world)) == 1 and world.at_rest


@pytest.mark.parametrize("tag, name", [("o", "u_vhacd.obj"), ("g", "collision_u.obj")])
def test_a_vhacd_file_of_several_blocks_is_several_convex_parts(world, tmp_path, tag, name):
    # Defect 7, failure 3: "a V-HACD OBJ holding several parts (one `o` block each) is read as one convex
    # hull" (a banana's footprint 68 -> 104 cm2). The file given as the object's only mesh, with `o`
    # blocks; and a collision file whose parts are `g` groups.
    path = tmp_path / name
    path.write_text(_vhacd_obj(U_PARTS, tag=tag))
    spec = MeshObject(mesh=path).spec()
    assert sum(k.startswith("part") for k in spec.meshes) == 3
    world.reset(0, [str(path)])
    assert len(_collision_geoms(world)) == 3
    assert not _inside_a_part(world, U_GAP_OBJ), "the gap between the arms collides: one hull of all parts"
    assert _inside_a_part(world, U_GAP_OBJ + [0.0, 0.03, 0.0])              # an arm does


def test_a_vhacd_file_given_as_the_mesh_keeps_its_parts(tmp_path):
    # Defect 7, failure 3, on a real file: the shipped hammer's V-HACD OBJ (9 `o` blocks) under a name
    # of its own. It was decomposed again by CoACD (4 parts in 11 s, an approximation of the hull of its
    # blocks) unless it was called collision_*.obj; its 9 blocks are the hammer's convex parts.
    from scipy.spatial import ConvexHull

    source = SCANNED_ASSET_DIR / "YcbHammer" / "collision_vhacd.obj"
    path = tmp_path / "hammer.obj"
    path.write_bytes(source.read_bytes())
    meshes = MeshObject(mesh=path).spec().meshes
    parts = [m.vertices_m for k, m in meshes.items() if k.startswith("part")]
    assert len(parts) == 9
    # The footprint (area covered seen from above) is the blocks', much less than one hull of them all.
    lo, hi = np.vstack(parts)[:, :2].min(0), np.vstack(parts)[:, :2].max(0)
    grid = np.stack(np.meshgrid(*[np.linspace(a, b, 300) for a, b in zip(lo, hi)]), -1).reshape(-1, 2)
    covered = np.zeros(len(grid), bool)
    for p in parts:
        eq = ConvexHull(p[:, :2]).equations
        covered |= (grid @ eq[:, :2].T + eq[:, 2] <= 1e-9).all(1)
    footprint_m2 = covered.mean() * np.prod(hi - lo)
    hull_m2 = ConvexHull(np.vstack(parts)[:, :2]).volume
    assert footprint_m2 < 0.6 * hull_m2


def test_a_urdf_with_a_flat_visual_and_a_solid_collision_loads(world, tmp_path):
    # A visual mesh is only drawn: a flat one (a label, a sheet) compiles beside a solid collision box.
    (tmp_path / "label.obj").write_text("v 0 0 0.03\nv 0.06 0 0.03\nv 0.06 0.04 0.03\nv 0 0.04 0.03\nf 1 2 3 4\n")
    (tmp_path / "tag.urdf").write_text(
        '<robot name="tag"><link name="body">'
        '<visual><geometry><mesh filename="label.obj"/></geometry></visual>'
        '<collision><origin xyz="0.03 0.02 0.015"/><geometry><box size="0.06 0.04 0.03"/></geometry></collision>'
        '</link></robot>')
    (state,) = world.reset(0, [str(tmp_path / "tag.urdf")])
    assert world.at_rest and len(_collision_geoms(world)) == 1
    assert state.bounds_base[0, 2] == pytest.approx(TABLE_TOP_Z_M, abs=0.003)      # the box stands on the table
    assert state.bounds_base[1, 2] - state.bounds_base[0, 2] == pytest.approx(0.03, abs=0.003)


# --- the command lines that take a mesh -----------------------------------------------------------


def test_sim_commands_take_mesh_files_with_a_scale(tmp_path, capsys, caplog):
    mm = tmp_path / "box_mm.ply"
    trimesh.creation.box((50.0, 40.0, 30.0)).export(mm)                   # millimetres
    out = tmp_path / "trials"
    with caplog.at_level(logging.WARNING):
        assert sim_cli(["trials", "--objects", str(mm), "--seeds", "1", "--scale", "0.001", "--no-progress",
                        "--out", str(out)]) == 0
    assert "millimetres" not in caplog.text and (out / "trials.csv").is_file()
    assert "box_mm" in capsys.readouterr().out
    with caplog.at_level(logging.WARNING):
        assert sim_cli(["export-models", str(tmp_path / "models"), "--objects", str(mm)]) == 0   # no --scale
    assert "box_mm.ply: the mesh is 70.71 m across; is it in millimetres" in caplog.text and "--scale" in caplog.text


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    (b"solid x\n garbage", "no triangles could be read"),
    (b"v 0 0 0\nv 1 0 0\nv 0 0 1\nf 1 2 3\n", "no usable collision part"),
])
def test_a_bad_mesh_file_is_one_line_and_exit_2(tmp_path, capsys, content, message):
    path = tmp_path / ("part.stl" if content and content.startswith(b"solid") else "part.obj")
    if content is not None:
        path.write_bytes(content)
    assert sim_cli(["trial", "--object", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and str(path) in err and message in err


def test_the_known_object_cli_takes_every_format(tmp_path, capsys):
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box((0.06, 0.03, 0.04)), node_name="box")   # 3 cm tall along glTF's +y
    scene.export(tmp_path / "box.glb")
    assert known_cli(["add", "box", "--mesh", str(tmp_path / "box.glb"), "--db", str(tmp_path / "db")]) == 0
    model = ObjectDatabase(tmp_path / "db").get("box").model
    np.testing.assert_allclose(np.ptp(model.points_obj, 0), [0.06, 0.04, 0.03], atol=2e-3)    # z up
    (tmp_path / "broken.glb").write_bytes(b"glTF\x02\x00\x00\x00junk")
    assert known_cli(["add", "bad", "--mesh", str(tmp_path / "broken.glb"), "--db", str(tmp_path / "db")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "broken.glb: not a readable GLB file" in err
