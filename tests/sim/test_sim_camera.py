"""The eye-in-hand camera: depth against an analytic plane and the noise model, instance masks, bursts."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from schemas.sensing import Intrinsics
from services.core.frames import RGBD
from services.sim.camera import BACKGROUND_ID, D435_COLOR_640x480, DepthNoise
from services.sim.world import TABLE_TOP_Z_M, SimWorld, T_home


@pytest.fixture(scope="module")
def world():
    with SimWorld() as w:
        yield w


def _look_down_from(world: SimWorld, height_m: float) -> None:
    T = T_home()
    T[2, 3] = TABLE_TOP_Z_M + height_m
    world.move_to(T)
    world.run_until_idle()
    world.step(0.2)                    # let the wrist settle on its weld


def _table_depth(frame) -> np.ndarray:
    """The exact z-depth of the table plane z = TABLE_TOP_Z_M at every pixel of the frame."""
    K = frame.intrinsics
    u, v = np.meshgrid(np.arange(K.width_px) + 0.5, np.arange(K.height_px) + 0.5)
    rays_C = np.stack([(u - K.cx_px) / K.fx_px, (v - K.cy_px) / K.fy_px, np.ones_like(u)], axis=-1)
    R, o = frame.T_base_cam[:3, :3], frame.T_base_cam[:3, 3]
    return (TABLE_TOP_Z_M - o[2]) / (rays_C @ R.T)[..., 2]


#: Another camera than the default: a narrower view at a quarter of the pixels.
NARROW_320x240 = Intrinsics(width_px=320, height_px=240, fx_px=400.0, fy_px=400.0, cx_px=160.0, cy_px=120.0)


@pytest.fixture(scope="module")
def narrow_world():
    with SimWorld(intrinsics=NARROW_320x240) as w:
        yield w


@pytest.mark.parametrize("height_m, camera", [(0.3, "default"), (0.6, "default"), (0.4, "narrow")])
def test_depth_of_a_plane_matches_the_noise_model(world, narrow_world, height_m, camera):
    # The frame's intrinsics are the ones the image was rendered with (a wrong field of view would
    # put the plane at the wrong depth away from the image centre).
    world = narrow_world if camera == "narrow" else world
    world.reset(0, [])
    _look_down_from(world, height_m)
    (frame,), (ids,) = world.capture_with_ids(1)
    assert frame.intrinsics == world.intrinsics and frame.depth_m.shape == (world.intrinsics.height_px,
                                                                            world.intrinsics.width_px)
    truth = _table_depth(frame)
    table = (ids == BACKGROUND_ID) & (frame.depth_m > 0)
    assert table.mean() > 0.9                     # a bare table: almost every pixel reads
    err = (frame.depth_m - truth)[table]
    sigma = world.noise.sigma_m(truth[table])
    expected_std = np.sqrt(np.mean(sigma ** 2) + world.noise.depth_unit_m ** 2 / 12)   # noise + 1 mm quantization
    assert abs(err.mean()) < 0.2 * expected_std + 1e-4       # unbiased
    assert 0.8 < err.std() / expected_std < 1.2              # as noisy as the model says
    assert np.abs(err).max() < 6 * expected_std + world.noise.depth_unit_m


def test_depth_noise_grows_with_depth():
    noise = DepthNoise()
    assert noise.sigma_m(1.0) == pytest.approx(4 * noise.sigma_m(0.5))
    rng = np.random.default_rng(0)
    z = np.full((200, 200), 0.8, np.float32)
    ids = np.zeros(z.shape, np.int32)
    out = noise.apply(rng, z, ids, np.ones(z.shape))
    assert out.std() == pytest.approx(np.sqrt(noise.sigma_m(0.8) ** 2 + 1e-6 / 12), rel=0.1)
    # Out of range, on dark surfaces and on thin parts the sensor reads 0.
    assert (noise.apply(rng, np.full_like(z, 0.05), ids, np.ones(z.shape)) == 0).all()
    assert (noise.apply(rng, z, ids, np.zeros(z.shape)) == 0).mean() > 0.6
    ids_thin = ids.copy()
    ids_thin[:, 100:102] = 1                     # a 2 px wide part
    assert (noise.apply(rng, z, ids_thin, np.ones(z.shape))[:, 100:102] == 0).all()


def _box_top_and_silhouette(world, k: int, frame) -> tuple[np.ndarray, np.ndarray]:
    """Masks of where object k's (a box's) top face and whole box project into the image."""
    spec = world.objects[k]
    (geom,) = spec.geoms
    hx, hy, hz = geom.size
    corners_O = np.array([[sx * hx, sy * hy, geom.pos[2] + sz * hz]
                          for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    T = world.ground_truth()[k].T_base_obj
    pts_B = corners_O @ T[:3, :3].T + T[:3, 3]
    T_cam_base = np.linalg.inv(frame.T_base_cam)
    pts_C = pts_B @ T_cam_base[:3, :3].T + T_cam_base[:3, 3]
    uv, _ = cv2.projectPoints(pts_C, np.zeros(3), np.zeros(3), frame.intrinsics.matrix(), None)
    uv = uv.reshape(-1, 2)
    top, whole = np.zeros(frame.depth_m.shape, np.uint8), np.zeros(frame.depth_m.shape, np.uint8)
    cv2.fillConvexPoly(top, cv2.convexHull(uv[corners_O[:, 2] > geom.pos[2]].astype(np.float32)).astype(np.int32), 1)
    cv2.fillConvexPoly(whole, cv2.convexHull(uv.astype(np.float32)).astype(np.int32), 1)
    return cv2.erode(top, np.ones((3, 3), np.uint8)).astype(bool), cv2.dilate(whole, np.ones((3, 3), np.uint8)).astype(bool)


def test_instance_masks_cover_the_visible_objects(world):
    names = ["box_cube", "cell_phone", "box_flat"]
    world.reset(5, names)
    _look_down_from(world, 0.45)
    (frame,), (ids,) = world.capture_with_ids(1)
    assert ids.dtype == np.int32 and ids.shape == frame.depth_m.shape
    for k in range(len(names)):
        top, whole = _box_top_and_silhouette(world, k, frame)
        mask = ids == k + 1
        assert top.sum() > 500, names[k]                     # in view and not tiny
        assert mask[top].mean() > 0.98, names[k]             # the whole visible top face is labelled ...
        assert (mask & ~whole).sum() < 0.01 * mask.sum(), names[k]   # ... and nothing outside the box is


def test_capture_burst_has_fresh_noise_and_the_camera_pose(world):
    world.reset(2, ["mug"])
    frames, ids = world.capture_with_ids(3)
    assert len(frames) == len(ids) == 3 and all(isinstance(f, RGBD) for f in frames)
    assert frames[0].stamp_s < frames[1].stamp_s < frames[2].stamp_s
    f = frames[0]
    K = D435_COLOR_640x480
    assert f.color_rgb.shape == (K.height_px, K.width_px, 3) and f.color_rgb.dtype == np.uint8
    assert f.depth_m.shape == (K.height_px, K.width_px) and f.depth_m.dtype == np.float32
    assert not np.array_equal(frames[0].depth_m, frames[1].depth_m)      # each frame its own noise
    T_expected = world.arm_state().T_base_gripper.matrix() @ world.T_gripper_cam
    np.testing.assert_allclose(f.T_base_cam, T_expected, atol=1e-3)
    assert (ids[0] == 1).sum() > 1000                                    # the mug is in view from home
    assert f.camera == "hand" and f.intrinsics == K


def test_a_frame_goes_to_the_wire_and_back_unchanged(world):
    world.reset(2, ["mug"])
    (frame,) = world.capture(1)
    back = RGBD.from_message(frame.to_message())
    assert (back.camera, back.stamp_s, back.intrinsics) == (frame.camera, frame.stamp_s, frame.intrinsics)
    np.testing.assert_array_equal(back.color_rgb, frame.color_rgb)
    np.testing.assert_array_equal(back.depth_m, frame.depth_m)
    np.testing.assert_allclose(back.T_base_cam, frame.T_base_cam, atol=1e-9)


@pytest.mark.parametrize("change", [{"fy_px": 600.0}, {"cx_px": 300.0}, {"cy_px": 250.0}])
def test_intrinsics_the_renderer_cannot_make_are_refused(change):
    k = D435_COLOR_640x480.model_copy(update=change)
    with pytest.raises(ValueError, match="fx_px == fy_px"):
        SimWorld(intrinsics=k)
