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
from schemas.geometry import FRAME_BASE, FRAME_CAMERA, FRAME_GRIPPER, Pose, PoseStamped
from schemas.grasp import Grasp, GraspList
from schemas.sensing import Intrinsics, PointCloud, RGBDFrame
from schemas.service import Health, HealthRequest

RNG = np.random.default_rng(7)


def pose(parent=FRAME_BASE, child=FRAME_GRIPPER) -> Pose:
    q = RNG.normal(size=4)
    return Pose(parent=parent, child=child, position_m=tuple(RNG.normal(size=3)), orientation_xyzw=tuple(q / np.linalg.norm(q)))


def frame(h=48, w=64) -> RGBDFrame:
    return RGBDFrame(camera="hand", stamp_s=12.5,
                     intrinsics=Intrinsics(width_px=w, height_px=h, fx_px=60.0, fy_px=60.0, cx_px=w / 2, cy_px=h / 2),
                     color_rgb=RNG.integers(0, 255, (h, w, 3), dtype=np.uint8),
                     depth_m=RNG.uniform(0, 2, (h, w)).astype(np.float32), T_base_cam=pose(FRAME_BASE, FRAME_CAMERA))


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
}


def assert_same(a, b) -> None:
    assert type(a) is type(b)
    for name in type(a).model_fields:
        va, vb = getattr(a, name), getattr(b, name)
        if isinstance(va, np.ndarray):
            assert va.dtype == vb.dtype and va.shape == vb.shape and np.array_equal(va, vb)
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
