"""services/core/meshfile.py: mesh files of every format, made here, read as they come."""
from __future__ import annotations

import logging

import numpy as np
import pytest
import trimesh

from services.core.meshfile import (MeshFileError, MeshImport, MeshPart, convex_parts, is_convex, read_mesh_file,
                                    resolve_urdf_path)

SIZE_M = np.array([0.06, 0.04, 0.03])                   # a 60 x 40 x 30 mm box
CORNERS = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], dtype=float) * SIZE_M


def _box() -> trimesh.Trimesh:
    return trimesh.Trimesh(CORNERS, trimesh.convex.convex_hull(CORNERS).faces)


def _bounds(mesh) -> np.ndarray:
    v = mesh.joined().vertices
    return np.array([v.min(0), v.max(0)])


def _obj_block(name: str, corners: np.ndarray, first: int, tag: str = "o") -> str:
    """One box as an OBJ block of quads (1-based indices continuing from ``first``)."""
    quads = [(1, 3, 4, 2), (5, 6, 8, 7), (1, 2, 6, 5), (2, 4, 8, 6), (4, 3, 7, 8), (3, 1, 5, 7)]
    lines = [f"{tag} {name}"] + [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in corners]
    lines += ["f " + " ".join(str(first + i - 1) for i in q) for q in quads]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("name, export", [
    ("box.stl", dict(file_type="stl")),                 # binary
    ("box_ascii.stl", dict(file_type="stl_ascii")),
    ("box.ply", dict(file_type="ply")),                 # binary
    ("box_ascii.ply", dict(file_type="ply", encoding="ascii")),
    ("box.off", dict(file_type="off")),
    ("box.obj", dict(file_type="obj")),
])
def test_every_format_reads_the_box(tmp_path, name, export):
    path = tmp_path / name
    _box().export(path, **export)
    mesh = read_mesh_file(path)
    np.testing.assert_allclose(_bounds(mesh), [[0, 0, 0], SIZE_M], atol=1e-6)
    part = mesh.joined()
    assert len(part.vertices) == 8 and len(part.faces) == 12       # STL's repeated vertices merged
    assert trimesh.Trimesh(part.vertices, part.faces).volume == pytest.approx(np.prod(SIZE_M), rel=1e-4)


def test_obj_quads_and_ngons_become_triangles(tmp_path):
    # A hexagonal prism: two hexagon caps (n-gons) and six quad sides; open3d's reader dropped both.
    a = np.linspace(0, 2 * np.pi, 7)[:-1]
    ring = np.c_[0.03 * np.cos(a), 0.03 * np.sin(a)]
    lines = [f"v {x:.6f} {y:.6f} 0" for x, y in ring] + [f"v {x:.6f} {y:.6f} 0.05" for x, y in ring]
    lines += ["vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1", "vn 0 0 1"]
    lines += ["f 6 5 4 3 2 1", "f 7//1 8//1 9//1 10//1 11//1 12//1"]                      # v, v//vn
    lines += [f"f {i + 1}/1 {(i + 1) % 6 + 1}/2 {(i + 1) % 6 + 7}/3 {i + 7}/4" for i in range(6)]  # v/vt
    path = tmp_path / "prism.obj"
    path.write_text("\n".join(lines) + "\n")
    part = read_mesh_file(path).joined()
    assert len(part.vertices) == 12 and len(part.faces) == 2 * 4 + 6 * 2
    volume = trimesh.Trimesh(part.vertices, part.faces).volume
    assert volume == pytest.approx(3 * np.sqrt(3) / 2 * 0.03 ** 2 * 0.05, rel=1e-4)   # closed, wound outwards


def test_obj_blocks_and_groups_are_parts(tmp_path):
    a, b = CORNERS, CORNERS + [0.1, 0, 0]
    objects = tmp_path / "objects.obj"
    objects.write_text(_obj_block("left", a, 1) + _obj_block("right", b, 9))
    groups = tmp_path / "groups.obj"
    groups.write_text(_obj_block("left", a, 1, tag="g") + _obj_block("right", b, 9, tag="g"))
    # ``o`` blocks holding material groups: the blocks are the parts.
    mixed = tmp_path / "mixed.obj"
    mixed.write_text(_obj_block("left", a, 1).replace("f 1 ", "g side\nf 1 ", 1) + _obj_block("right", b, 9))
    for path in (objects, groups, mixed):
        parts = read_mesh_file(path).parts
        assert sorted(p.name for p in parts) == ["left", "right"], path.name
        for p in parts:
            offset = 0.1 if p.name == "right" else 0.0
            np.testing.assert_allclose(p.vertices.min(0), [offset, 0, 0], atol=1e-6)
            assert len(p.vertices) == 8 and len(p.faces) == 12
    # Negative (relative) indices, as some exporters write them.
    relative = tmp_path / "relative.obj"
    relative.write_text("v 0 0 0\nv .05 0 0\nv 0 .05 0\nv 0 0 .05\nf -4 -2 -3\nf -4 -3 -1\nf -4 -1 -2\nf -3 -2 -1\n")
    assert len(read_mesh_file(relative).joined().faces) == 4


def test_gltf_nodes_are_placed_by_the_scene_graph_and_turned_z_up(tmp_path):
    # A box standing 30 mm tall along glTF's up (+y), twice: once at the origin, once moved 0.1 m
    # along x and turned 90 deg about the up axis.
    tall_y = trimesh.Trimesh(CORNERS[:, [0, 2, 1]], _box().faces[:, ::-1])
    scene = trimesh.Scene()
    scene.add_geometry(tall_y, node_name="plain", geom_name="box")
    T = trimesh.transformations.translation_matrix([0.1, 0, 0]) @ trimesh.transformations.rotation_matrix(
        np.pi / 2, [0, 1, 0])
    scene.add_geometry(tall_y, node_name="moved", geom_name="box", transform=T)
    for name in ("two.glb", "two.gltf"):
        scene.export(tmp_path / name)
        parts = {p.name: p for p in read_mesh_file(tmp_path / name).parts}
        assert set(parts) == {"plain", "moved"}
        np.testing.assert_allclose(np.ptp(parts["plain"].vertices, 0), SIZE_M, atol=1e-6)    # 30 mm tall in z
        np.testing.assert_allclose(np.ptp(parts["moved"].vertices, 0), SIZE_M[[1, 0, 2]], atol=1e-6)
        np.testing.assert_allclose(parts["moved"].vertices.min(0)[0], 0.1, atol=1e-6)
        assert parts["moved"].vertices[:, 2].min() == pytest.approx(0.0, abs=1e-6)


def test_urdf_collision_and_visual_meshes_with_scale_origin_and_joints(tmp_path, monkeypatch):
    pkg = tmp_path / "my_robot_objects"
    (pkg / "urdf").mkdir(parents=True)
    (pkg / "meshes").mkdir()
    (_box().apply_scale(1000)).export(pkg / "meshes" / "box_mm.stl")             # millimetres
    (pkg / "meshes" / "box_parts.obj").write_text(_obj_block("a", CORNERS, 1) + _obj_block("b", CORNERS + [0.06, 0, 0], 9))
    urdf = pkg / "urdf" / "thing.urdf"
    urdf.write_text("""<?xml version="1.0"?>
<robot name="thing">
  <link name="base">
    <visual><geometry><mesh filename="package://my_robot_objects/meshes/box_mm.stl" scale="0.001 0.001 0.001"/></geometry></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><mesh filename="../meshes/box_parts.obj"/></geometry></collision>
  </link>
  <link name="cap">
    <collision><origin xyz="0 0 0.03" rpy="0 0 1.5707963"/><geometry><box size="0.02 0.01 0.004"/></geometry></collision>
  </link>
  <joint name="glued" type="fixed"><parent link="base"/><child link="cap"/><origin xyz="0.1 0 0"/></joint>
</robot>
""")
    visual = read_mesh_file(urdf, role="visual")
    np.testing.assert_allclose(_bounds(visual), [[0, 0, 0], SIZE_M], atol=1e-6)
    collision = read_mesh_file(urdf, role="collision")
    assert len(collision.parts) == 3                                             # two OBJ blocks, one box
    cap = next(p for p in collision.parts if p.name.startswith("cap/"))
    np.testing.assert_allclose(cap.vertices.min(0), [0.1 - 0.005, -0.01, 0.03 - 0.002], atol=1e-6)  # turned 90 deg
    np.testing.assert_allclose(cap.vertices.max(0), [0.1 + 0.005, 0.01, 0.03 + 0.002], atol=1e-6)
    # package:// is also found through $ROS_PACKAGE_PATH, and a missing one names the URDF and the URI.
    with pytest.raises(MeshFileError, match=r"thing\.urdf: package://other_pkg/x\.stl not found"):
        resolve_urdf_path(urdf, "package://other_pkg/x.stl")
    (tmp_path / "ws" / "other_pkg").mkdir(parents=True)
    (tmp_path / "ws" / "other_pkg" / "x.stl").write_bytes(b"")
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "ws"))
    assert resolve_urdf_path(urdf, "package://other_pkg/x.stl") == tmp_path / "ws" / "other_pkg" / "x.stl"


def test_a_millimetre_mesh_is_warned_about_naming_the_scale_option(tmp_path, caplog):
    path = tmp_path / "part_mm.stl"
    _box().apply_scale(1000).export(path)
    with caplog.at_level(logging.WARNING, logger="services.core.meshfile"):
        read_mesh_file(path)
    assert "part_mm.stl" in caplog.text and "millimetres" in caplog.text and "--scale" in caplog.text
    assert "scale (object config)" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="services.core.meshfile"):
        mesh = read_mesh_file(path, scale=0.001)
    assert caplog.text == ""
    np.testing.assert_allclose(_bounds(mesh), [[0, 0, 0], SIZE_M], atol=1e-6)
    with caplog.at_level(logging.WARNING, logger="services.core.meshfile"):
        read_mesh_file(path, scale=1e-6)                                           # scaled twice
    assert "only" in caplog.text and "--scale" in caplog.text


def test_degenerate_collision_parts_are_dropped_naming_file_and_part(tmp_path, caplog):
    flat = np.array([[0, 0, 0], [0.05, 0, 0], [0.05, 0.05, 0], [0, 0.05, 0]], dtype=float)
    text = _obj_block("good", CORNERS, 1)
    text += "o triangle\nv 0 0 0.1\nv 0.01 0 0.1\nv 0 0.01 0.1\nf 9 10 11\n"
    text += "o flat\n" + "".join(f"v {x} {y} {z}\n" for x, y, z in flat + [0, 0, 0.2]) + "f 12 13 14 15\n"
    path = tmp_path / "collision_vhacd.obj"
    path.write_text(text)
    with caplog.at_level(logging.WARNING, logger="services.core.meshfile"):
        parts = convex_parts(read_mesh_file(path), collision_file=True)
    assert len(parts) == 1
    np.testing.assert_allclose(np.ptp(parts[0], 0), SIZE_M, atol=1e-6)
    assert "collision_vhacd.obj: collision part triangle dropped: 3 distinct vertices" in caplog.text
    assert "collision_vhacd.obj: collision part flat dropped: flat" in caplog.text
    # Nothing usable left is an error naming the file.
    only_flat = tmp_path / "flat.obj"
    only_flat.write_text(text.split("o triangle")[0].replace("o good", "o flat").replace(
        "\n".join(f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in CORNERS),
        "\n".join(f"v {x:.6f} {y:.6f} 0" for x, y, _ in CORNERS)))
    with pytest.raises(MeshFileError, match="flat.obj: no usable collision part"):
        convex_parts(read_mesh_file(only_flat), collision_file=True)


def test_convex_solids_are_told_from_concave_or_open_meshes():
    box = _box()
    assert is_convex(MeshPart("box", box.vertices, box.faces))
    # An L (two overlapping boxes as one mesh) is concave; an open box (a bowl's inside) is no solid.
    a, b = CORNERS * [2, 0.5, 1], CORNERS * [0.5, 2, 1]
    l_faces = np.vstack([trimesh.convex.convex_hull(a).faces, trimesh.convex.convex_hull(b).faces + 8])
    assert not is_convex(MeshPart("ell", np.vstack([a, b]), l_faces))
    assert not is_convex(MeshPart("open box", box.vertices, box.faces[2:]))
    with pytest.raises(ValueError, match="convex_tolerance_rel"):
        MeshImport(convex_tolerance_rel=0.0)


@pytest.mark.parametrize("name, content, message", [
    ("missing.obj", None, "no such file"),
    ("model.fbx", b"Kaydara FBX Binary", "unknown mesh format '.fbx'"),
    ("empty.stl", b"", "the file is empty"),
    ("words.obj", b"this is not a mesh\n", "no triangles could be read"),
    ("points.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no triangles could be read"),
    ("dangling.obj", b"v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 9\n", "not a readable OBJ file"),
    ("zeros.stl", b"\0" * 100, "no triangles could be read"),
    ("short.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n", "not a readable PLY file"),
    ("short.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n", "not a readable OFF file"),
    ("junk.glb", b"glTF\x02\x00\x00\x00junk", "not a readable GLB file"),
    ("nan.obj", b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "non-finite"),
    ("broken.urdf", b"<robot><link name='a'>", "not readable URDF XML"),
    ("nolinks.urdf", b"<robot name='r'/>", "has no <link>"),
    ("nogeometry.urdf", b"<robot name='r'><link name='a'/></robot>", "no <visual> or <collision> geometry"),
    ("nomesh.urdf", b"<robot name='r'><link name='a'><visual><geometry><mesh filename='gone.stl'/></geometry>"
                    b"</visual></link></robot>", "gone.stl: no such file"),
    ("badscale.urdf", b"<robot name='r'><link name='a'><visual><geometry><mesh filename='x.stl' scale='1 a'/>"
                      b"</geometry></visual></link></robot>", "scale='1 a' is not 3 finite numbers"),
])
def test_broken_files_are_a_typed_error_naming_the_file(tmp_path, name, content, message):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(MeshFileError, match=message) as info:
        read_mesh_file(path)
    assert str(info.value).startswith(str(tmp_path))          # the file (or the file it names) comes first
    assert isinstance(info.value, ValueError)


def test_a_bad_scale_is_a_typed_error(tmp_path):
    path = tmp_path / "box.stl"
    _box().export(path)
    for scale in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(MeshFileError, match="box.stl: scale must be a finite number > 0"):
            read_mesh_file(path, scale)
