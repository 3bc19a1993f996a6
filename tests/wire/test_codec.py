"""The codec: every message round-trips; every kind of bad payload gets a clear DecodeError."""
from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import schemas  # noqa: F401
from schemas import codec
from schemas.base import REGISTRY
from schemas.errors import DecodeError, ErrorCode, ErrorReply
from schemas.geometry import FRAME_BASE, FRAME_CAMERA, FRAME_GRIPPER, Plane, Pose, PoseStamped
from schemas.grasp import Grasp, GraspList
from schemas.sensing import Intrinsics, PointCloud, RGBDFrame
from schemas.driver import ArmCommand, ArmCommandReply, ArmState, CaptureRequest, FramesRequest, GripperCommand, MoveTo, RGBDBurst, Stop, Velocity
from schemas.motion import AssistRequest, AssistState, ExecuteReply, ExecuteRequest, MotionStopReply, MotionStopRequest, ReleaseReply, ReleaseRequest, StageTime, TeleopInput, ViewRequest
from schemas.orchestrator import (CancelReply, CancelRequest, ConfirmReply, ConfirmRequest, TaskReply, TaskRequest,
                                  WorkflowEvent)
from schemas.quality import (CameraMask, CollisionBox, QualityReply, QualityRequest, QualitySummary, RefineReply,
                             RefineRequest, StagePose)
from schemas.vision import (DetectReply, DetectRequest, LocateReply, LocateRequest, ObjectsReply, ObjectsRequest,
                            SceneReply, SceneRequest, SegmentReply, SegmentRequest)
from schemas.service import Health, HealthRequest
from schemas.sim import CardMotion, GroundTruth, GroundTruthRequest, ObjectTruth, SimObject, SimReset, SimScene

RNG = np.random.default_rng(7)


def pose(parent=FRAME_BASE, child=FRAME_GRIPPER) -> Pose:
    q = RNG.normal(size=4)
    return Pose(parent=parent, child=child, position_m=tuple(RNG.normal(size=3)), orientation_xyzw=tuple(q / np.linalg.norm(q)))


FRAME_COUNT = iter(range(10**6))


def frame(h=48, w=64) -> RGBDFrame:
    return RGBDFrame(frame_id=f"hand/test/{next(FRAME_COUNT):06d}", camera="hand", source="camera", stamp_s=12.5,
                     intrinsics=Intrinsics(width_px=w, height_px=h, fx_px=60.0, fy_px=60.0, cx_px=w / 2, cy_px=h / 2),
                     color_rgb=RNG.integers(0, 255, (h, w, 3), dtype=np.uint8),
                     depth_m=RNG.uniform(0, 2, (h, w)).astype(np.float32), T_base_cam=pose(FRAME_BASE, FRAME_CAMERA))


def arm_state() -> ArmState:
    return ArmState(stamp_s=1.0, T_base_gripper=pose(), T_base_gripper_cmd=pose(), twist_base=(0, 0, 0.1, 0, 0, 0),
                    mode="pose", moving=True, at_limit=False, protective_stop=False, gripper_width_m=0.085,
                    gripper_width_cmd_m=0.085, gripper_force_n=0.0, gripper_moving=False, object_detected=False)


def truth() -> GroundTruth:
    return GroundTruth(stamp_s=2.0, objects=[ObjectTruth(instance_id=1, name="mug", class_name="cup",
                                                         T_base_obj=pose(FRAME_BASE, "object_1"),
                                                         card_corners_base=RNG.normal(size=(4, 3)),
                                                         bounds_base=RNG.normal(size=(2, 3)),
                                                         motion=CardMotion(translation_m=0.001, rotation_rad=0.01,
                                                                           tilt_m=0.0))],
                       instance_ids=RNG.integers(-1, 3, (48, 64), dtype=np.int32), T_base_cam=pose(FRAME_BASE, FRAME_CAMERA))


N_POSES, N_LINES = 7, 4

#: One valid instance of every message; the test below fails if a new message is not added here.
EXAMPLES = {
    "hitl.ErrorReply": ErrorReply(code=ErrorCode.BAD_REQUEST, message="no", detail={"field": "x", "n": [1, 2]}),
    "hitl.HealthRequest": HealthRequest(),
    "hitl.Health": Health(service="refine", version="0.1.0", machine="vm", pid=12, started_at_s=1.0, uptime_s=2.0,
                          queries=["hitl/demo/refine/health"]),
    "hitl.PoseStamped": PoseStamped(stamp_s=3.0, pose=pose()),
    "hitl.RGBDFrame": frame(),
    "hitl.PointCloud": PointCloud(frame=FRAME_BASE, points_m=RNG.normal(size=(500, 3)).astype(np.float32),
                                  colors_rgb=RNG.integers(0, 255, (500, 3), dtype=np.uint8)),
    "hitl.GraspList": GraspList(grasps=[Grasp(pose=pose(), width_m=0.04, score=0.8, category="top")]),
    "hitl.QualityRequest": QualityRequest(silhouette=RNG.integers(0, 2, (30, 40), dtype=np.uint8),
                                          poses_px=RNG.uniform(0, 29, (N_POSES, 3)), open_width_px=20.0,
                                          finger_width_px=6.0, n_lines=N_LINES, with_lines=True),
    "hitl.QualityReply": QualityReply(
        score=RNG.uniform(size=N_POSES), collision=RNG.integers(0, 2, N_POSES).astype(bool),
        missing=np.zeros(N_POSES, bool), features=np.full((N_POSES, 4), np.nan), feature_scores=RNG.uniform(size=(N_POSES, 4)),
        translation_px=RNG.normal(size=N_POSES), line_offset_px=np.linspace(-2, 2, N_LINES),
        grasp_point_px=RNG.normal(size=(N_POSES, 2, N_LINES, 2)), contact=np.ones((N_POSES, 2, N_LINES), bool),
        normal=RNG.normal(size=(N_POSES, 2, N_LINES, 2))),
    "hitl.CaptureRequest": CaptureRequest(n_frames=5),
    "hitl.FramesRequest": FramesRequest(frame_ids=["hand/3f9a2c1d/000041", "hand/3f9a2c1d/000042"]),
    "hitl.RGBDBurst": RGBDBurst(frames=[frame(), frame()]),
    "hitl.ArmState": arm_state(),
    "hitl.ArmCommand": ArmCommand(command=Velocity(twist_base=(0.1, 0, 0, 0, 0, 0.2), deadman_s=0.2)),
    "hitl.ArmCommandReply": ArmCommandReply(state=arm_state()),
    "hitl.SimReset": SimReset(seed=3, objects=["mug", "cell_phone"], placement="random"),
    "hitl.SimScene": SimScene(objects=[SimObject(instance_id=1, name="mug", class_name="cup", category="cup")], at_rest=True),
    "hitl.GroundTruthRequest": GroundTruthRequest(with_mask=True, motion_since=truth().objects),
    "hitl.GroundTruth": truth(),
    "hitl.ExecuteRequest": ExecuteRequest(grasp=Grasp(pose=pose(), width_m=0.05, score=0.5), lift_m=0.1, hold_s=1.0),
    "hitl.ExecuteReply": ExecuteReply(holding=True, gripper_width_m=0.03, stages=[StageTime(stage="close", seconds=0.8)]),
    "hitl.ViewRequest": ViewRequest(index=1),
    "hitl.ReleaseRequest": ReleaseRequest(),
    "hitl.ReleaseReply": ReleaseReply(placed=True, message="put it back", gripper_width_m=0.085,
                                      stages=[StageTime(stage="open", seconds=0.5)]),
    "hitl.MotionStopRequest": MotionStopRequest(),
    "hitl.MotionStopReply": MotionStopReply(interrupted=["execute"]),
    "hitl.TeleopInput": TeleopInput(c1=1, c2=0, c3=-1),
    "hitl.AssistRequest": AssistRequest(frame=frame(), pixel_uv=(10.0, 20.0)),
    "hitl.SegmentRequest": SegmentRequest(pixel_uv=(3.0, 4.0), frames=[frame(), "hand/3f9a2c1d/000042"], n_frames=5, graspable=["cup"]),
    "hitl.SegmentReply": SegmentReply(found=True, name="cup", votes={"cup": 420.0, "unknown": 100.0},
                                      mask=RNG.integers(0, 2, (48, 64)).astype(bool), bbox_px=(1, 2, 30, 40), frame_id="hand/3f9a2c1d/000042"),
    "hitl.SceneRequest": SceneRequest(views=[frame(), "hand/3f9a2c1d/000042"], pixel_uv=(5.0, 6.0)),
    "hitl.SceneReply": SceneReply(object=PointCloud(frame=FRAME_BASE, points_m=RNG.normal(size=(20, 3))),
                                  scene=PointCloud(frame=FRAME_BASE, points_m=RNG.normal(size=(50, 3))),
                                  point_base=(0.5, 0.0, 0.02), alignment_residual_m=0.001),
    "hitl.LocateRequest": LocateRequest(name="mug", frames=[frame()], pixel_uv=(1.0, 1.0)),
    "hitl.ObjectsRequest": ObjectsRequest(),
    "hitl.ObjectsReply": ObjectsReply(names=["box_long", "mug"]),
    "hitl.LocateReply": LocateReply(found=True, T_base_obj=pose(FRAME_BASE, "object"), fitness=0.9, rmse_m=0.002,
                                    accepted=True, grasps=[Grasp(pose=pose(), width_m=0.05, score=0.9)]),
    "hitl.DetectRequest": DetectRequest(frame="hand/3f9a2c1d/000042", pixel_uv=(2.0, 3.0)),
    "hitl.DetectReply": DetectReply(grasps=[Grasp(pose=pose(), width_m=0.05, score=0.9, category="top")], candidates=12),
    "hitl.RefineRequest": RefineRequest(grasp=Grasp(pose=pose(), width_m=0.05, score=0.9),
                                        object=PointCloud(frame=FRAME_BASE, points_m=RNG.normal(size=(20, 3))),
                                        silhouette=CameraMask(mask=np.ones((48, 64), np.uint8),
                                                              intrinsics=frame().intrinsics,
                                                              T_base_cam=pose(FRAME_BASE, FRAME_CAMERA))),
    "hitl.RefineReply": RefineReply(
        initial=Grasp(pose=pose(), width_m=0.085, score=0.2), refined=Grasp(pose=pose(), width_m=0.085, score=0.97),
        stages=[StagePose(stage="depth", pose=pose(), seconds=0.01)],
        quality_before=QualitySummary(score=0.2, collision=False, missing=False, features={"D_t": 0.5, "R_r_deg": None}),
        quality_after=None, warnings=["low_quality"], collision_points=0,
        boxes_initial=[CollisionBox(name="housing", corners_base=RNG.normal(size=(8, 3)))], boxes_refined=[], total_s=0.05),
    "hitl.TaskRequest": TaskRequest(pixel_uv=(300.0, 200.0), auto_confirm=True),
    "hitl.TaskReply": TaskReply(task_id=3, path="a", success=True, message="holding the object",
                                stages=[StageTime(stage="scan", seconds=4.0)], name="mug"),
    "hitl.ConfirmRequest": ConfirmRequest(task_id=3, accept=False),
    "hitl.ConfirmReply": ConfirmReply(task_id=3),
    "hitl.CancelRequest": CancelRequest(),
    "hitl.CancelReply": CancelReply(cancelled=None),
    "hitl.WorkflowEvent": WorkflowEvent(task_id=3, stage="segment", status="done", seconds=0.3, path="b1",
                                        mask=np.zeros((48, 64), bool)),
    "hitl.AssistState": AssistState(active=True, mode="direction", note="go", last_switch="pre-grasp reached",
                                    approach="top-down", sphere_phi_theta_r=(3.1, 0.5, 0.1)),
}


def assert_same(a, b) -> None:
    assert type(a) is type(b)
    if not hasattr(type(a), "model_fields"):   # a list item that is a plain value (a frame id)
        assert a == b
        return
    for name in type(a).model_fields:
        va, vb = getattr(a, name), getattr(b, name)
        if isinstance(va, np.ndarray):
            assert va.dtype == vb.dtype and va.shape == vb.shape and np.array_equal(va, vb, equal_nan=va.dtype.kind == "f")
        elif isinstance(va, list) and va and hasattr(type(va[0]), "model_fields"):
            assert len(va) == len(vb)
            for item_a, item_b in zip(va, vb):
                assert_same(item_a, item_b)
        elif hasattr(type(va), "model_fields"):
            assert_same(va, vb)
        else:
            assert va == vb, name


def test_every_message_has_an_example():
    assert set(EXAMPLES) == set(REGISTRY)


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_round_trip(name):
    message = EXAMPLES[name]
    assert_same(codec.decode(codec.encode(message), type(message)), message)


def test_envelope_names_schema_and_version():
    envelope = msgpack.unpackb(codec.encode(EXAMPLES["hitl.PointCloud"]))
    assert envelope["schema"] == "hitl.PointCloud" and envelope["version"] == 1
    assert envelope["body"]["points_m"]["dtype"] == "float32" and envelope["body"]["points_m"]["shape"] == [500, 3]
    assert len(envelope["body"]["points_m"]["data"]) == 500 * 3 * 4


def envelope_of(name: str) -> dict:
    return msgpack.unpackb(codec.encode(EXAMPLES[name]))


def pack(envelope) -> bytes:
    return msgpack.packb(envelope, use_bin_type=True)


@pytest.mark.parametrize("payload, needle", [
    (b"\xc1\xc1\xc1", "not valid msgpack"),
    (b"", "empty payload"),
    (msgpack.packb([1, 2, 3]), "exactly the keys schema, version, body"),
    (msgpack.packb({"schema": "hitl.PointCloud", "version": 1}), "exactly the keys"),
    (msgpack.packb({"schema": "hitl.PointCloud", "version": 1, "body": 3}), "body must be a map"),
])
def test_malformed_payloads(payload, needle):
    with pytest.raises(DecodeError, match=needle) as err:
        codec.decode(payload, PointCloud)
    assert err.value.code == ErrorCode.BAD_REQUEST


def test_trailing_bytes_rejected():
    with pytest.raises(DecodeError, match="trailing bytes"):
        codec.decode(codec.encode(EXAMPLES["hitl.PointCloud"]) + b"\x00", PointCloud)


def test_wrong_schema_name():
    with pytest.raises(DecodeError, match="expected schema 'hitl.PointCloud', got 'hitl.Health'"):
        codec.decode(codec.encode(EXAMPLES["hitl.Health"]), PointCloud)


def test_wrong_version():
    env = envelope_of("hitl.PointCloud")
    env["version"] = 2
    with pytest.raises(DecodeError, match="expected version 1, got 2"):
        codec.decode(pack(env), PointCloud)


def test_oversize_payload():
    payload = codec.encode(EXAMPLES["hitl.PointCloud"])
    with pytest.raises(DecodeError, match=f"payload of {len(payload)} bytes exceeds the limit of 1000 bytes"):
        codec.decode(payload, PointCloud, max_bytes=1000)
    assert codec.decode(payload, PointCloud, max_bytes=len(payload)).points_m.shape == (500, 3)


def test_non_finite_array_rejected():
    env = envelope_of("hitl.PointCloud")
    points = np.zeros((4, 3), np.float32)
    points[2, 1] = np.nan
    env["body"] = {"frame": "base", "points_m": {"dtype": "float32", "shape": [4, 3], "data": points.tobytes()}}
    with pytest.raises(DecodeError, match=r"points_m: .*1 non-finite value"):
        codec.decode(pack(env), PointCloud)


def test_non_finite_scalar_rejected():
    env = envelope_of("hitl.GraspList")
    env["body"]["grasps"][0]["score"] = float("inf")
    with pytest.raises(DecodeError, match=r"grasps\.0\.score"):
        codec.decode(pack(env), GraspList)


@pytest.mark.parametrize("array, needle", [
    ({"dtype": "float64", "shape": [2, 3], "data": bytes(48)}, "expected dtype float32, got 'float64'"),
    ({"dtype": "float32", "shape": [2, 4], "data": bytes(32)}, r"expected float32 array of shape \(N, 3\), got shape \[2, 4\]"),
    ({"dtype": "float32", "shape": [2, 3], "data": bytes(20)}, "data holds 20 bytes but dtype float32 and shape"),
    ({"dtype": "float32", "shape": [-1, 3], "data": b""}, "non-negative integers"),
    ({"dtype": "float32", "shape": [2, 3], "data": "text"}, "raw bytes"),
    ({"dtype": "float32", "shape": [2, 3]}, "exactly the keys dtype, shape, data"),
])
def test_bad_arrays(array, needle):
    env = envelope_of("hitl.PointCloud")
    env["body"] = {"frame": "base", "points_m": array}
    with pytest.raises(DecodeError, match=needle):
        codec.decode(pack(env), PointCloud)


def test_wrong_field_types_and_unknown_fields():
    env = envelope_of("hitl.Health")
    env["body"]["pid"] = "12"
    with pytest.raises(DecodeError, match="pid"):
        codec.decode(pack(env), Health)
    env = envelope_of("hitl.Health")
    env["body"]["colour"] = "red"
    with pytest.raises(DecodeError, match="colour"):
        codec.decode(pack(env), Health)


def test_out_of_range_values():
    env = envelope_of("hitl.GraspList")
    env["body"]["grasps"][0]["width_m"] = 0.2  # wider than the 2F-85 stroke
    with pytest.raises(DecodeError, match="width_m"):
        codec.decode(pack(env), GraspList)
    env = envelope_of("hitl.GraspList")
    env["body"]["grasps"][0]["pose"]["orientation_xyzw"] = [0, 0, 0, 2]
    with pytest.raises(DecodeError, match="quaternion norm"):
        codec.decode(pack(env), GraspList)


def test_a_plane_normal_must_be_a_unit_vector():
    assert Plane(frame="base", normal=(0.0, 0.0, 1.0005), offset_m=-0.7).normal[2] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="a unit vector"):
        Plane(frame="base", normal=(0.0, 0.0, 2.0), offset_m=0.0)


def test_rgbd_frame_sizes_must_match_intrinsics():
    good = frame()
    with pytest.raises(ValueError, match="must both equal the intrinsics"):
        RGBDFrame(**{**dict(good), "depth_m": np.zeros((10, 10), np.float32)})


def test_pose_matrix_round_trip():
    p = pose()
    back = Pose.from_matrix(p.matrix(), p.parent, p.child)
    assert np.allclose(back.matrix(), p.matrix())


def test_python_side_casts_only_within_kind():
    cloud = PointCloud(frame="base", points_m=np.ones((3, 3)))  # float64 -> float32 is fine in Python
    assert cloud.points_m.dtype == np.float32
    with pytest.raises(ValueError, match="no safe cast"):
        PointCloud(frame="base", points_m=np.ones((3, 3)), colors_rgb=np.full((3, 3), 0.5))


@settings(max_examples=60, deadline=None)
@given(hnp.arrays(np.float32, hnp.array_shapes(min_dims=2, max_dims=2, max_side=50).map(lambda s: (s[0], 3)),
                  elements=st.floats(-1e6, 1e6, width=32)))
def test_any_finite_cloud_round_trips(points):
    back = codec.decode(codec.encode(PointCloud(frame="base", points_m=points)), PointCloud)
    assert back.points_m.tobytes() == points.tobytes()


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_crash_the_decoder(payload):
    with pytest.raises(DecodeError):
        codec.decode(payload, PointCloud)


@pytest.mark.parametrize("command", [
    MoveTo(pose=pose(), speed_mps=0.1), Velocity(twist_base=(0, 0, 0, 0, 0, 0.1), deadman_s=0.5),
    GripperCommand(action="width", width_m=0.03, force_n=30.0), Stop(),
])
def test_every_arm_command_kind_round_trips(command):
    back = codec.decode(codec.encode(ArmCommand(command=command)), ArmCommand)
    assert type(back.command) is type(command) and back.command.kind == command.kind


def test_teleop_inputs_are_minus_one_zero_or_one():
    env = envelope_of("hitl.TeleopInput")
    env["body"]["c2"] = 2
    with pytest.raises(DecodeError, match="c2"):
        codec.decode(pack(env), TeleopInput)


def test_a_task_names_a_target():
    with pytest.raises(ValueError, match="give pixel_uv, object_name, or both"):
        TaskRequest()
    with pytest.raises(ValueError, match="assisted velocity control starts from a pixel"):
        TaskRequest(object_name="mug", assisted=True)
    both = TaskRequest(pixel_uv=(1.0, 2.0), object_name="mug")     # the named object, at that pixel
    assert codec.decode(codec.encode(both), TaskRequest) == both


def test_large_arrays_are_spliced_byte_for_byte_as_msgpack_packs_them():
    """Arrays from 64 KiB up go into the payload as views (one copy); the bytes are msgpack's own."""
    burst = RGBDBurst(frames=[frame(480, 640), frame(480, 640)])      # 4 arrays of 0.9 and 1.2 MB
    envelope = {"schema": burst.schema_name, "version": burst.schema_version, "body": burst.model_dump(mode="python")}
    payload = codec.encode(burst)
    assert payload == msgpack.packb(envelope, use_bin_type=True)
    assert_same(codec.decode(payload, RGBDBurst), burst)


# -- the envelope accepts exactly what its schema says (issue 14) ---------------------------------
@pytest.mark.parametrize("version", [1.0, True, "1", None])
def test_version_must_be_an_integer(version):
    env = envelope_of("hitl.HealthRequest")
    env["version"] = version
    with pytest.raises(DecodeError, match="version must be an integer"):
        codec.decode(pack(env), HealthRequest)


def test_schema_must_be_a_string():
    env = envelope_of("hitl.HealthRequest")
    env["schema"] = 7
    with pytest.raises(DecodeError, match="schema must be a string"):
        codec.decode(pack(env), HealthRequest)


def raw_map(*pairs) -> bytes:
    """A msgpack map with the pairs as given: repeated keys survive (a dict would merge them)."""
    packer = msgpack.Packer(use_bin_type=True)
    return packer.pack_map_header(len(pairs)) + b"".join(packer.pack(k) + packer.pack(v) for k, v in pairs)


def test_a_duplicated_key_is_refused_in_the_envelope_and_in_the_body():
    envelope = raw_map(("schema", "hitl.Evil"), ("schema", "hitl.HealthRequest"), ("version", 1), ("body", {}))
    with pytest.raises(DecodeError, match="key 'schema' twice"):
        codec.decode(envelope, HealthRequest)
    packer = msgpack.Packer(use_bin_type=True)
    nested = (packer.pack_map_header(3) + packer.pack("schema") + packer.pack("hitl.PointCloud") + packer.pack("version")
              + packer.pack(1) + packer.pack("body") + raw_map(("frame", "x"), ("frame", "base")))
    with pytest.raises(DecodeError, match="key 'frame' twice"):
        codec.decode(nested, PointCloud)


def test_errors_never_echo_a_huge_input():
    name = "x" * 5_000_000
    for env in ({"schema": name, "version": 1, "body": {}},
                {"schema": "hitl.HealthRequest", "version": 1, "body": {name: 1}},
                {"schema": "hitl.Health", "version": 1, "body": {**envelope_of("hitl.Health")["body"], "pid": name}}):
        with pytest.raises(DecodeError) as err:
            codec.decode(pack(env), REGISTRY[env["schema"]] if env["schema"] in REGISTRY else HealthRequest)
        assert len(codec.encode(err.value.to_reply())) < 8192


def test_huge_finite_numbers_are_refused_where_geometry_would_overflow():
    env = envelope_of("hitl.SceneRequest")
    view = env["body"]["views"][0]
    view["T_base_cam"]["position_m"] = [1e308, 0.0, 0.0]   # finite, but inf once squared
    with pytest.raises(DecodeError, match="position_m"):
        codec.decode(pack(env), SceneRequest)
    env = envelope_of("hitl.SceneRequest")
    env["body"]["pixel_uv"] = [1e308, 10.0]
    with pytest.raises(DecodeError, match="pixel_uv"):
        codec.decode(pack(env), SceneRequest)
    env = envelope_of("hitl.PointCloud")
    env["body"]["points_m"] = {"dtype": "float32", "shape": [1, 3], "data": np.array([[3e38, 0, 0]], np.float32).tobytes()}
    with pytest.raises(DecodeError, match="non-finite value"):
        codec.decode(pack(env), PointCloud)
