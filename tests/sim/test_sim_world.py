"""The simulated world: scenes at rest, the object library, reproducibility, the driver's command checks."""
from __future__ import annotations

import numpy as np
import pytest

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from services.core.gripper import GRIPPER
from services.sim.objects import LIBRARY, MeshObject, load_object_config
from services.sim.world import TABLE_TOP_Z_M, CommandError, SimWorld, T_home


@pytest.fixture(scope="module")
def world():
    with SimWorld() as w:
        yield w


def test_library_covers_the_dissertation_categories():
    rng = np.random.default_rng(0)
    specs = [make(rng) for make in LIBRARY.values()]
    assert len(specs) >= 20
    categories = {s.category for s in specs}
    assert {"thin_flat", "box", "cup", "bottle", "bowl", "tape", "ball", "curved"} <= categories
    classes = {s.class_name for s in specs}
    assert {"spoon", "toothbrush", "cell phone", "cup", "bottle", "bowl", "banana", "sports ball"} <= classes
    mug = LIBRARY["mug"](rng)
    assert len(mug.geoms) > 10          # hollow wall + handle: a composition, not one convex shape


def test_dropped_objects_come_to_rest_on_the_table(world):
    names = ["box_long", "mug", "tennis_ball", "banana", "bottle"]
    states = world.reset(3, names, drop_height_m=0.03)
    assert world.at_rest
    assert len(states) == len(names)
    for s in states:
        assert np.linalg.norm(s.twist_base[:3]) < 0.005, s.name
        assert abs(s.bounds_base[0, 2] - TABLE_TOP_Z_M) < 0.006, s.name      # resting on the table ...
        assert 0.15 < s.T_base_obj[0, 3] < 0.85 and abs(s.T_base_obj[1, 3]) < 0.5   # ... and on it, not the floor
    # Nothing sank into or fell through the table.
    assert min(s.bounds_base[0, 2] for s in states) > TABLE_TOP_Z_M - 0.008


@pytest.mark.parametrize("name", ["cell_phone", "spoon", "toothbrush", "marker"])
def test_thin_objects_lie_flat_and_are_under_2cm(world, name):
    for seed in range(3):
        (s,) = world.reset(seed, [name])
        height = s.bounds_base[1, 2] - s.bounds_base[0, 2]
        assert height < 0.02, (name, seed, height)
        assert s.T_base_obj[2, 2] > 0.999, (name, seed)        # the object's z axis stays vertical: flat


def test_same_seed_same_scene_and_other_seed_another(world):
    names = ["box_flat", "cup", "orange"]
    a = world.reset(11, names)
    specs_a = world.objects
    b = world.reset(11, names)
    for sa, sb in zip(a, b):
        np.testing.assert_array_equal(sa.T_base_obj, sb.T_base_obj)
    assert [s.rgba for s in world.objects] == [s.rgba for s in specs_a]
    c = world.reset(12, names)
    assert not np.allclose(a[0].T_base_obj, c[0].T_base_obj)


def _pose(xyz, R=None) -> np.ndarray:
    T = T_home()
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = xyz
    return T


BAD_POSES = {
    "nan": _pose([0.5, 0.0, np.nan]),
    "inf": _pose([np.inf, 0.0, 0.3]),
    "not rigid": _pose([0.5, 0.0, 0.3], R=np.diag([1.0, 2.0, 1.0])),
    "mirror": _pose([0.5, 0.0, 0.3], R=np.diag([1.0, 1.0, -1.0])),
    "beyond reach": _pose([1.5, 0.0, 0.3]),
    "behind the base": _pose([-0.3, 0.0, 0.3]),
    "fingers under the table": _pose([0.5, 0.0, TABLE_TOP_Z_M + GRIPPER.fingertip_z_m - 0.01]),
    "wrong shape": np.eye(3),
}


def test_bad_commands_raise_typed_errors_and_nothing_moves(world):
    world.reset(0, ["box_cube"])
    world.gripper(0.05)
    world.run_until_idle()
    before = world.arm_state()
    obj_before = world.ground_truth()[0].T_base_obj

    bad = [lambda T=T: world.move_to(T) for T in BAD_POSES.values()]
    good = _pose([0.5, 0.1, 0.3])
    bad += [lambda: world.move_to(good, speed_mps=0.0), lambda: world.move_to(good, speed_mps=-0.1),
            lambda: world.move_to(good, speed_mps=10.0), lambda: world.move_to(good, speed_mps=float("nan"))]
    bad += [lambda: world.set_velocity([np.nan, 0, 0, 0, 0, 0], 0.1),
            lambda: world.set_velocity([5.0, 0, 0, 0, 0, 0], 0.1),
            lambda: world.set_velocity([0, 0, 0, 0, 0, 9.0], 0.1),
            lambda: world.set_velocity([0.1, 0, 0], 0.1),
            lambda: world.set_velocity([0.1, 0, 0, 0, 0, 0], 0.0),
            lambda: world.set_velocity([0.1, 0, 0, 0, 0, 0], 60.0)]
    bad += [lambda: world.gripper(-0.01), lambda: world.gripper(0.1), lambda: world.gripper(float("nan")),
            lambda: world.gripper("squeeze"), lambda: world.gripper(True),
            lambda: world.gripper("close", force_n=500.0), lambda: world.gripper("close", force_n=1.0)]
    bad += [lambda: world.capture(0), lambda: world.capture(1000), lambda: world.step(-1.0)]
    bad += [lambda: world.reset(0, ["no_such_object"]), lambda: world.reset(-1, ["box_cube"]),
            lambda: world.reset(0, ["box_cube"], placement="stacked"),
            lambda: world.reset(0, ["box_cube", "box_cube"], placement="center"),
            lambda: world.reset(0, ["box_cube"] * 13),
            lambda: world.reset(0, ["box_cube", "box_cube"], region_half_m=(0.0, 0.0)),   # cannot both fit
            lambda: world.reset(0, ["/nonexistent/mesh.obj"])]
    for command in bad:
        with pytest.raises(CommandError):
            command()
    assert issubclass(CommandError, ValueError)

    world.step(0.5)
    after = world.arm_state()
    np.testing.assert_allclose(after.T_base_gripper_cmd.matrix(), before.T_base_gripper_cmd.matrix(), atol=1e-12)
    np.testing.assert_allclose(after.T_base_gripper.matrix(), before.T_base_gripper.matrix(), atol=1e-4)
    assert after.mode == "idle" and not after.moving
    assert after.gripper_width_cmd_m == pytest.approx(before.gripper_width_cmd_m)
    assert after.gripper_width_m == pytest.approx(before.gripper_width_m, abs=1e-4)
    np.testing.assert_allclose(world.ground_truth()[0].T_base_obj, obj_before, atol=1e-4)


def test_move_to_keeps_the_speed_limit_and_arrives(world):
    world.reset(0, [])
    target = _pose([0.45, 0.15, 0.25])
    world.move_to(target, speed_mps=0.2)
    p_prev, top_speed = world.arm_state().T_base_gripper_cmd.matrix()[:3, 3], 0.0
    for _ in range(2000):
        world.step(world.timestep_s)
        p = world.arm_state().T_base_gripper_cmd.matrix()[:3, 3]
        top_speed = max(top_speed, np.linalg.norm(p - p_prev) / world.timestep_s)
        p_prev = p
        if not world.arm_state().moving:
            break
    state = world.arm_state()
    assert not state.moving
    assert top_speed <= 0.2 + 1e-6
    assert top_speed > 0.19                      # it did cruise at the asked speed
    world.step(0.2)
    np.testing.assert_allclose(world.arm_state().T_base_gripper.matrix(), target, atol=2e-3)


def test_velocity_command_stops_at_the_deadman(world):
    world.reset(0, [])
    start = world.arm_state().T_base_gripper_cmd.matrix()[:3, 3]
    world.set_velocity([0.1, 0, 0, 0, 0, 0], deadman_s=0.3)
    world.step(1.0)
    state = world.arm_state()
    travelled = state.T_base_gripper_cmd.matrix()[0, 3] - start[0]
    assert state.mode == "idle" and not state.moving
    assert 0.02 < travelled < 0.04              # about 0.1 m/s for 0.3 s, plus ramps at 1 m/s^2


def test_gripper_opens_to_a_width_and_closes(world):
    world.reset(0, [])
    world.gripper(0.04)
    world.run_until_idle()
    assert world.arm_state().gripper_width_m == pytest.approx(0.04, abs=1e-3)
    world.gripper("close")
    world.run_until_idle()
    state = world.arm_state()
    assert state.gripper_width_m < 1e-3 and not state.object_detected


def test_user_mesh_objects_from_a_path_and_from_a_config(world, tmp_path):
    import open3d as o3d

    # An L-shaped object as a visual mesh plus two convex collision parts, V-HACD style.
    a = o3d.geometry.TriangleMesh.create_box(0.12, 0.03, 0.03)
    b = o3d.geometry.TriangleMesh.create_box(0.03, 0.08, 0.03)
    o3d.io.write_triangle_mesh(str(tmp_path / "ell.obj"), a + b)
    o3d.io.write_triangle_mesh(str(tmp_path / "collision_0.obj"), a)
    o3d.io.write_triangle_mesh(str(tmp_path / "collision_1.obj"), b)
    (tmp_path / "objects.toml").write_text(
        '[[object]]\nname = "ell"\nmesh = "ell.obj"\nclass_name = "tool"\nmass_kg = 0.15\nfriction = 0.7\n')
    user = load_object_config(tmp_path / "objects.toml")
    spec = user["ell"].spec()
    assert spec.class_name == "tool" and len([g for g in spec.geoms if g.role == "collision"]) == 2

    world.user_objects = user
    (s,) = world.reset(0, ["ell"])
    assert world.at_rest
    assert abs(s.bounds_base[0, 2] - TABLE_TOP_Z_M) < 0.003
    assert s.bounds_base[1, 2] - s.bounds_base[0, 2] == pytest.approx(0.03, abs=0.003)
    assert world.model.body("obj0").mass[0] == pytest.approx(0.15)
    # The two convex parts, not one hull of the L, are what collides: the L's inner corner stays empty.
    m = world.model
    parts = np.flatnonzero((m.geom_bodyid == m.body("obj0").id) & (m.geom_contype > 0))
    assert len(parts) == 2
    notch_base = s.T_base_obj[:3, :3] @ np.array([0.02, 0.015, 0.015]) + s.T_base_obj[:3, 3]
    for g in parts:
        in_geom = world.data.geom_xmat[g].reshape(3, 3).T @ (notch_base - world.data.geom_xpos[g])
        center, half = world.model.geom_aabb[g, :3], world.model.geom_aabb[g, 3:]
        assert np.any(np.abs(in_geom - center) > half), "the notch lies inside a collision part"

    # An STL path works too (its own convex hull when no parts lie beside it and CoACD finds one part).
    stl = tmp_path / "stl" / "block.stl"
    stl.parent.mkdir()
    box = o3d.geometry.TriangleMesh.create_box(0.05, 0.04, 0.03)
    box.compute_triangle_normals()
    o3d.io.write_triangle_mesh(str(stl), box)
    world.user_objects = {}
    (s,) = world.reset(0, [str(stl)])
    assert s.bounds_base[1, 2] == pytest.approx(TABLE_TOP_Z_M + 0.03, abs=0.003)
    assert MeshObject(mesh=stl).spec().name == "block"


def test_stop_brakes_within_the_acceleration_limit(world):
    world.reset(0, [])
    world.move_to(_pose([0.5, 0.4, 0.35]), speed_mps=0.4)
    world.step(0.6)                               # cruising at 0.4 m/s by now
    y_at_stop = world.arm_state().T_base_gripper_cmd.matrix()[1, 3]
    world.stop()
    world.step(1.0)
    state = world.arm_state()
    braking = state.T_base_gripper_cmd.matrix()[1, 3] - y_at_stop
    assert not state.moving and state.mode == "idle"
    assert 0 < braking <= 0.4 ** 2 / (2 * world.arm.max_accel_mps2) + 1e-3
    assert state.T_base_gripper_cmd.matrix()[1, 3] < 0.4 - 0.05    # stopped short of the target


def test_velocity_command_stops_at_the_workspace_boundary(world):
    world.reset(0, [])
    world.move_to(_pose([0.5, 0.0, 0.2]))
    world.run_until_idle()
    world.set_velocity([0, 0, -0.3, 0, 0, 0], deadman_s=1.0)   # straight down at the table
    world.step(1.0)
    state = world.arm_state()
    assert state.at_limit and not state.moving
    fingertip_z = state.T_base_gripper_cmd.matrix()[2, 3] - GRIPPER.fingertip_z_m      # top-down: tips below G
    assert TABLE_TOP_Z_M - 0.002 < fingertip_z < TABLE_TOP_Z_M + 0.01
