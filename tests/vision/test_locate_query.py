"""The ``vision/locate`` query over a real router (sec. 4.3): a named object found among the segmented
ones, with or without the user's pixel, its stored grasps carried to the base frame; a rejected
false match; a typed error for bad input. Also the principal-axis grasps of ``--grasps auto``."""
from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from schemas import keys
from schemas.errors import ErrorCode, RemoteError
from schemas.vision import LocateReply, LocateRequest
from services.common.client import call
from services.common.config import client_of
from services.core.gripper import GRIPPER
from services.common.service import Service
from services.sim.world import SimWorld, scene_specs
from services.vision.known import ObjectDatabase, model_from_mesh
from services.vision.known.__main__ import main as known_cli
from services.core.frames import RGBD
from services.vision.known.grasps import axis_grasps
from services.vision.known.pose import DEFAULT_ACCEPT
from services.vision.known.search import touching_pairs
from services.vision.segmentation import Instance, bbox_of
from services.sim.evaluation import look_at, pose_error
from services.sim.meshes import mesh_of_spec
from services.vision.wiring import VisionConfig, build

KEY = keys.VISION_LOCATE.key("demo")
SCENE, SEED = ["box_long", "mug", "banana"], 1
EYE_M, TARGET_M = (0.3, 0.0, 0.5), (0.5, 0.0, 0.0)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A burst of the scene, its ground truth, and a database of its box and mug (not the banana)."""
    with SimWorld() as world:
        truth = world.reset(SEED, SCENE)
        world.move_to(look_at(EYE_M, TARGET_M, world.T_gripper_cam), speed_mps=0.5)
        assert world.run_until_idle()
        captured, ids = world.capture_with_ids(5)
        specs = list(world.objects)
    root = tmp_path_factory.mktemp("objects")
    db = ObjectDatabase(root)
    for spec in specs[:2]:
        model = model_from_mesh(mesh_of_spec(spec))
        db.add(spec.name, model, grasps=axis_grasps(model))
    return [f.to_message() for f in captured], ids[0], truth, specs, root


@pytest.fixture
def vision(router, scene):
    service = Service("vision", VisionConfig(object_db=scene[4]), client_of(router))
    build(service)
    with service:
        yield service


def centre_px(ids: np.ndarray, k: int) -> tuple[float, float]:
    rows, cols = np.nonzero(ids == k + 1)
    return float(np.median(cols)), float(np.median(rows))


def test_a_named_object_is_found_among_the_segmented_ones(vision, session, scene):
    frames, ids, truth, specs, _ = scene
    reply = call(session, KEY, LocateRequest(name="box_long", frames=frames), LocateReply, 60)
    assert reply.found and reply.accepted, reply.reason
    position_m, rotation_deg = pose_error(reply.T_base_obj.matrix(), truth[0].T_base_obj, specs[0])
    assert position_m < 0.005 and rotation_deg < 5, (position_m, rotation_deg)
    iou = (reply.mask & (ids == 1)).sum() / (reply.mask | (ids == 1)).sum()
    assert iou > 0.8, iou
    # The stored grasps ride on the pose, into B; the model overlay too.
    stored = ObjectDatabase(scene[4]).get("box_long").grasps
    assert len(reply.grasps) == len(stored) > 0
    T_base_obj = reply.T_base_obj.matrix()
    np.testing.assert_allclose(reply.grasps[0].pose.matrix(), T_base_obj @ stored[0].T_obj_gripper, atol=1e-6)
    assert reply.grasps[0].pose.parent == "base" and reply.model.frame == "base"
    model_in_obj = (reply.model.points_m - T_base_obj[:3, 3]) @ T_base_obj[:3, :3]
    assert np.abs(model_in_obj.mean(axis=0) - ObjectDatabase(scene[4]).get("box_long").model.points_obj.mean(axis=0)).max() < 1e-4


def test_the_pixel_picks_the_instance(vision, session, scene):
    frames, ids, truth, specs, _ = scene
    reply = call(session, KEY, LocateRequest(name="mug", frames=frames, pixel_uv=centre_px(ids, 1)), LocateReply, 60)
    assert reply.found and reply.accepted, reply.reason
    position_m, _ = pose_error(reply.T_base_obj.matrix(), truth[1].T_base_obj, specs[1])
    assert position_m < 0.005
    # Pointing at the banana while naming the mug: a match is tried there and rejected.
    wrong = call(session, KEY, LocateRequest(name="mug", frames=frames, pixel_uv=centre_px(ids, 2)), LocateReply, 60)
    assert not wrong.accepted and wrong.reason
    # Pointing at bare table: nothing segmented there.
    empty = call(session, KEY, LocateRequest(name="mug", frames=frames, pixel_uv=(5.0, 5.0)), LocateReply, 60)
    assert not empty.found and "no object was segmented" in empty.reason


def test_bad_requests_get_typed_errors(vision, session, scene):
    frames = scene[0]
    small = frames[1].intrinsics.model_copy(update={"width_px": 320, "height_px": 240})
    small_rgb, small_depth = frames[1].color_rgb[::2, ::2].copy(), frames[1].depth_m[::2, ::2].copy()
    cases = [
        (LocateRequest(name="no_such_thing", frames=frames), ErrorCode.NOT_FOUND, "known: box_long, mug"),
        (LocateRequest(name="../etc", frames=frames), ErrorCode.NOT_FOUND, "no object"),
        (LocateRequest(name="mug", frames=frames, pixel_uv=(1e4, 3.0)), ErrorCode.BAD_REQUEST, "outside"),
        (LocateRequest(name="mug", frames=[frames[0], frames[1].model_copy(update={"intrinsics": small, "color_rgb": small_rgb,
                                                                                 "depth_m": small_depth})]),
         ErrorCode.BAD_REQUEST, "one image size"),
    ]
    for request, code, text in cases:
        with pytest.raises(RemoteError) as err:
            call(session, KEY, request, LocateReply, 60)
        assert err.value.code == code and text in str(err.value), (request.name, err.value)
    # ... and the service keeps serving.
    assert call(session, KEY, LocateRequest(name="box_long", frames=frames), LocateReply, 60).found


def test_axis_grasps_close_across_the_narrow_side_from_the_top_first():
    spec = scene_specs(SEED, SCENE)[0]                    # the box: its frame upright, z up
    model = model_from_mesh(mesh_of_spec(spec))
    grasps = axis_grasps(model)
    extent = np.ptp(model.points_obj, axis=0)
    top = grasps[0].T_obj_gripper
    np.testing.assert_allclose(top[:3, 2], [0, 0, -1], atol=0.01)  # straight down in O (the scan tilts it < 0.6 deg)
    narrow = int(np.argmin(extent[:2]))
    assert abs(top[narrow, 0]) > 0.99                                     # closing across the narrow side
    assert grasps[0].width_m == pytest.approx(extent[narrow], abs=0.002)
    # Fingertips d_gd below the top face.
    fingertips = top[:3, 3] + GRIPPER.fingertip_z_m * top[:3, 2]
    assert fingertips[2] == pytest.approx(model.points_obj[:, 2].max() - GRIPPER.desired_grasp_depth_m, abs=0.002)
    assert all(g.width_m + 0.02 <= GRIPPER.stroke_m for g in grasps)
    # A mug is too wide for the 2F-85 across every axis: no grasps rather than impossible ones.
    mug = model_from_mesh(mesh_of_spec(scene_specs(SEED, SCENE)[1]))
    assert all(g.width_m <= GRIPPER.stroke_m - 0.02 for g in axis_grasps(mug))


def test_the_cli_stores_auto_grasps(tmp_path):
    spec = scene_specs(SEED, SCENE)[0]
    mesh_file = tmp_path / "box.obj"
    o3d.io.write_triangle_mesh(str(mesh_file), mesh_of_spec(spec))
    assert known_cli(["add", "box", "--mesh", str(mesh_file), "--grasps", "auto", "--db", str(tmp_path / "db")]) == 0
    assert len(ObjectDatabase(tmp_path / "db").get("box").grasps) == 6
    assert known_cli(["add", "box2", "--mesh", str(mesh_file), "--grasps", str(tmp_path / "missing.json"),
                      "--db", str(tmp_path / "db")]) == 2


def test_a_large_model_fitted_to_a_small_object_fails_the_coverage_test(scene):
    frames, ids, truth, specs, root = scene
    rgbd = [RGBD.from_message(f) for f in frames]
    mug = ObjectDatabase(root).locator("mug")
    on_mug = mug.locate(rgbd, mask=ids == 2)
    assert mug.mask_coverage(rgbd[0], on_mug.T_cam_obj, ids == 2) > DEFAULT_ACCEPT.min_mask_coverage + 0.2
    # The mug's model on the banana's crop: the crop lies on the model, but most of the model is elsewhere.
    on_banana = mug.locate(rgbd, mask=ids == 3)
    assert mug.mask_coverage(rgbd[0], on_banana.T_cam_obj, ids == 3) < DEFAULT_ACCEPT.min_mask_coverage


def test_touching_instances_are_offered_joined_too():
    def inst(mask):
        return Instance(mask=mask, class_name="object", confidence=0.5, bbox_px=bbox_of(mask))
    left, right, far = (np.zeros((40, 60), bool) for _ in range(3))
    left[10:30, 5:20] = True
    right[10:30, 21:35] = True          # one pixel of gap: a segmentation's cut through one object
    far[10:30, 45:55] = True
    pairs = touching_pairs([inst(left), inst(right), inst(far)])
    assert len(pairs) == 1
    np.testing.assert_array_equal(pairs[0].mask, left | right)
    assert pairs[0].bbox_px == (5, 10, 35, 30)
