"""The domain-randomized data generator (services/sim/randomized.py) and its CLI, at small sizes."""
from __future__ import annotations

import json

import numpy as np
import pytest

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from services.sim.__main__ import main
from services.sim.camera import DepthNoise, KinectNoise, occlusion_shadow
from services.sim.randomized import (CONTRACT_ARRAYS, MANIFEST_FILE, ROLE_OBJECT, ROLE_ROBOT, ROLE_ROOM,
                                     ROLE_SUPPORT, SceneGenerator, SceneRanges, ycb_objects)

W, H = 160, 120
N_SCENES = 8


@pytest.fixture(scope="module")
def scenes():
    with SceneGenerator(W, H) as gen:
        yield gen, [gen.scene(0, i) for i in range(N_SCENES)]


def _backproject(scene, mask):
    v, u = np.nonzero(mask)
    z = scene.depth_m[v, u].astype(np.float64)
    K = scene.K
    p_c = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0] * z, (v + 0.5 - K[1, 2]) / K[1, 1] * z, z], -1)
    return p_c @ scene.T_base_cam[:3, :3].T + scene.T_base_cam[:3, 3]


def test_a_scene_is_a_function_of_seed_and_index(scenes):
    gen, first = scenes
    again = gen.scene(0, 3)
    for name in CONTRACT_ARRAYS:
        assert np.array_equal(getattr(again, name), getattr(first[3], name)), name
    other = gen.scene(1, 3)
    assert not np.array_equal(other.color_rgb, first[3].color_rgb)
    assert not np.array_equal(first[2].color_rgb, first[3].color_rgb)


def test_arrays_follow_the_contract(scenes):
    _, ss = scenes
    for s in ss:
        assert s.color_rgb.dtype == np.uint8 and s.color_rgb.shape == (H, W, 3)
        assert s.depth_m.dtype == np.float32 and s.depth_m.shape == (H, W)
        assert s.instance_ids.dtype == np.uint16 and s.instance_ids.shape == (H, W)
        assert s.support_mask.dtype == bool and s.support_mask.shape == (H, W)
        n = len(s.class_names)
        assert 1 <= n <= 15 and len(s.object_names) == n and s.T_base_obj.shape == (n, 4, 4)
        assert s.K.shape == (3, 3) and s.T_base_cam.shape == (4, 4)
        assert str(s.sensor) in ("d435", "kinect")
        np.testing.assert_allclose(s.T_base_cam[:3, :3] @ s.T_base_cam[:3, :3].T, np.eye(3), atol=1e-9)
        assert abs(s.K[0, 2] - W / 2) <= 0.03 * W + 1e-9 and s.K[0, 0] == s.K[1, 1]
        # fovy in the 40-70 deg range
        fovy = np.degrees(2 * np.arctan(H / 2 / s.K[1, 1]))
        assert 40 - 1e-6 <= fovy <= 70 + 1e-6


def test_labels_are_consistent(scenes):
    _, ss = scenes
    classes = set()
    for s in ss:
        ids = np.unique(s.instance_ids)
        assert ids.max() <= len(s.class_names)                    # every id has a class name
        assert not (s.support_mask & (s.instance_ids > 0)).any()   # support and objects never overlap
        assert ((s.instance_ids > 0) == (s.roles == ROLE_OBJECT)).all()
        assert (s.support_mask <= (s.roles == ROLE_SUPPORT)).all()
        classes |= set(s.class_names.tolist())
        assert s.instance_ids.max() > 0, "the objects are in view"
    assert "object" in classes and len(classes) >= 4


def test_depth_agrees_with_camera_pose_intrinsics_and_poses(scenes):
    """Back-projected through K and T_base_cam, the support lies on z = 0 of B and each object's
    pixels lie around its pose: the geometry a learned or model-free backend relies on."""
    _, ss = scenes
    for s in ss:
        sup = s.support_mask & (s.depth_m > 0)
        if sup.sum() > 200:
            z = _backproject(s, sup)[:, 2]
            assert np.median(np.abs(z)) < 0.02, np.median(np.abs(z))   # a wrong K or pose is off by decimetres
        for k in np.unique(s.instance_ids[s.depth_m > 0]):
            if k == 0:
                continue
            mask = (s.instance_ids == k) & (s.depth_m > 0)
            if mask.sum() < 30:
                continue
            p = np.median(_backproject(s, mask), axis=0)
            # The object frame's origin is the bottom centre of its footprint; the largest object
            # (a hammer, 0.33 m long) keeps its visible middle within 0.18 m of it.
            d = p - s.T_base_obj[k - 1, :3, 3]
            assert np.linalg.norm(d[:2]) < 0.18 and -0.05 < d[2] < 0.3, (s.object_names[k - 1], d)


def test_the_render_follows_K_and_T_base_cam():
    """Small spheres at known points in B appear where K and T_base_cam project them, at the depth
    they have: the principal point offset and the optical frame convention hold."""
    import mujoco
    from services.sim.randomized import _GL, _camera, _camera_xml

    rng = np.random.default_rng(3)
    points = np.array([[0.1, 0.05, 0.02], [-0.1, 0.1, 0.0], [0.0, -0.12, 0.05]])
    geoms = "".join(f'<geom type="sphere" size="0.01" pos="{p[0]} {p[1]} {p[2]}"/>' for p in points)
    gl = _GL(320, 240)
    try:
        for _ in range(3):
            view = _camera(rng, SceneRanges(principal_jitter=0.1), np.zeros(3), 320, 240, 0.3)
            xml = (f'<mujoco><visual><global offwidth="320" offheight="240"/></visual><statistic extent="1" '
                   f'center="0 0 0"/><worldbody>{_camera_xml(view, 320, 240)}{geoms}</worldbody></mujoco>')
            m = mujoco.MjModel.from_xml_string(xml)
            d = mujoco.MjData(m)
            mujoco.mj_forward(m, d)
            _, depth, geom_ids = gl.render(m, d, shadows=False)
            T_cam_base = np.linalg.inv(view.T_base_cam)
            for g, p in enumerate(points):
                p_c = T_cam_base[:3, :3] @ p + T_cam_base[:3, 3]
                uv = (view.K @ p_c)[:2] / p_c[2]
                v, u = np.nonzero(geom_ids == g)
                assert len(u) > 5
                np.testing.assert_allclose([u.mean() + 0.5, v.mean() + 0.5], uv, atol=0.7)
                assert abs(depth[v, u].min() - (p_c[2] - 0.01)) < 0.003
    finally:
        gl.close()


def test_depth_is_zero_only_where_the_sensor_loses_it(scenes):
    """Holes (0) only at what the models make: edges, shadows, dark, shiny or thin parts, range;
    most of every scene has a reading and nothing is negative or beyond the range."""
    _, ss = scenes
    for s in ss:
        assert (s.depth_m >= 0).all() and s.depth_m.max() <= 4.5     # the range, and noise at its end
        assert (s.depth_m > 0).mean() > 0.3
    # On a flat bright plane in range with no edges neither model makes holes, but for the band at
    # the left border that the second imager (the projector) does not cover: fx * baseline / z wide.
    z = np.full((60, 120), 1.0, np.float32)
    ids, luma = np.zeros(z.shape, np.int32), np.ones(z.shape, np.float32)
    rng = np.random.default_rng(0)
    for noise in (DepthNoise(stereo_shadow=True, flying_pixel_p=0.5, planar_edges=True, shiny_hole_p=0.5, blob_px=2),
                  KinectNoise()):
        out = noise.apply(rng, z, ids, luma, shiny=np.zeros(z.shape, bool), fx_px=500.0)
        band = int(np.ceil(500.0 * noise.baseline_m / 1.0))
        assert (out[:, :band - 1] == 0).all() and (out[:, band + 1:] > 0).all()
        assert abs(float(out[:, band + 1:].mean()) - 1.0) < 0.01


def test_holes_lie_only_at_edges_in_shadows_and_on_dark_parts():
    """A box in front of a wall, half of it black: both models leave holes only in the band around
    its contour, in the occlusion band beside it and on the black half; the rest reads depth."""
    z = np.full((40, 120), 1.2, np.float32)
    z[10:30, 50:80] = 0.7
    ids = np.zeros(z.shape, np.int32)
    ids[10:30, 50:80] = 1
    luma = np.ones(z.shape, np.float32)
    luma[10:30, 65:80] = 0.0
    for noise in (DepthNoise(stereo_shadow=True, flying_pixel_p=0.3, planar_edges=True), KinectNoise()):
        out = noise.apply(np.random.default_rng(1), z, ids, luma, fx_px=400.0)
        allowed = np.zeros(z.shape, bool)
        allowed[6:34, 46:84] = True                                  # the contour band (a 5 px test window, dilated)
        allowed[10:30, 30:50] = True                                 # the occlusion band: 12 or 18 px wide, on -x
        allowed[10:30, 65:80] = True                                 # the black half
        allowed[:, :int(400.0 * noise.baseline_m / 1.2) + 1] = True   # the left border band
        assert (out[~allowed] > 0).all(), type(noise).__name__
        assert (out[10:30, 40:46] == 0).all()                        # the shadow itself, beyond the contour band


def test_background_structures_are_present_and_not_objects(scenes):
    _, ss = scenes
    robot = sum(int((s.roles == ROLE_ROBOT).sum()) for s in ss)
    room = sum(int((s.roles == ROLE_ROOM).sum()) for s in ss)
    assert robot > 0 and room > 0
    for s in ss:
        structure = (s.roles == ROLE_ROBOT) | (s.roles == ROLE_ROOM)
        assert (s.instance_ids[structure] == 0).all() and not s.support_mask[structure].any()


def test_kinect_noise_quantises_disparity_and_is_blind_near():
    k = KinectNoise(sigma_k_per_m=0.0, flying_pixel_p=0.0)
    z = np.linspace(0.3, 2.0, 400, dtype=np.float32)[None, :].repeat(4, 0)
    out = k.apply(np.random.default_rng(0), z, np.zeros(z.shape, np.int32), np.ones(z.shape, np.float32),
                  fx_px=580.0)
    assert (out[z < 0.5] == 0).all()
    far = out[(z > 1.8) & (out > 0)]
    fb = 580.0 * 0.075
    disparity = fb / far.astype(np.float64)
    # Every reading is a whole number of 1/8 pixel disparity steps (up to the 1 mm output unit).
    assert np.all(np.abs(disparity * 8 - np.round(disparity * 8)) < 0.1)
    assert len(np.unique(far)) < len(far) / 4          # steps of several mm at 2 m


def test_occlusion_shadow_lies_beside_the_near_surface_on_one_side():
    z = np.full((20, 100), 1.0, np.float32)
    z[:, 40:60] = 0.6                                  # a box in front of a wall
    hidden = occlusion_shadow(z, 400.0 * 0.05)         # 20 px m: the shadow is 20 * (1/0.6 - 1) = 13 px wide
    assert hidden[:, 27:40].all() and not hidden[:, 21:25].any() and not hidden[:, 40:].any()
    assert hidden[:, :19].all()                        # the left border band: 20 px at 1 m


def test_the_scanned_meshes_load():
    names = {spec.name for spec, _ in ycb_objects()}
    assert {"YcbChipsCan", "YcbCrackerBox", "YcbHammer", "YcbPear", "YcbStrawberry", "YcbTennisBall"} <= names
    hammer = next(spec for spec, _ in ycb_objects() if spec.name == "YcbHammer")
    assert sum(k.startswith("part") for k in hammer.meshes) == 9      # one convex part per V-HACD block


def test_ranges_are_checked():
    with pytest.raises(ValueError, match="mesh_p"):
        SceneRanges(mesh_p=1.5)
    with pytest.raises(ValueError, match="height_m"):
        SceneRanges(height_m=(1.0, 0.5))


def test_cli_writes_the_contract_and_refuses_bad_arguments(tmp_path, capsys):
    out = tmp_path / "set"
    assert main(["generate", "--out", str(out), "--scenes", "2", "--seed", "5", "--size", "64x48"]) == 0
    doc = json.loads((out / MANIFEST_FILE).read_text())
    assert doc["count"] == 2 and doc["seed"] == 5 and doc["size"] == [64, 48] and "ranges" in doc
    with np.load(out / "scene_000001.npz") as z:
        assert set(z.files) == set(CONTRACT_ARRAYS)
        assert z["color_rgb"].shape == (48, 64, 3)
    assert "s per scene" in capsys.readouterr().out
    assert main(["generate", "--out", str(out), "--scenes", "1", "--seed", "5", "--size", "64x48"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main(["generate", "--out", str(out), "--scenes", "0", "--seed", "5"]) == 2
    assert main(["generate", "--out", str(out), "--scenes", "1", "--seed", "-1"]) == 2
    with pytest.raises(SystemExit) as exc:
        main(["generate", "--out", str(out), "--scenes", "1", "--seed", "0", "--size", "64by48"])
    assert exc.value.code == 2
    assert main(["generate", "--out", str(out), "--scenes", "1", "--seed", "5", "--size", "64x48",
                 "--overwrite"]) == 0
    assert not (out / "scene_000001.npz").exists()     # the old set is gone, not mixed in
    assert main(["generate", "--out", str(out), "--scenes", "1", "--seed", "5", "--workers", "0"]) == 2


def test_workers_write_the_same_set(tmp_path):
    """Two processes writing a set share its scenes and write exactly what one writes."""
    one, two = tmp_path / "one", tmp_path / "two"
    assert main(["generate", "--out", str(one), "--scenes", "3", "--seed", "2", "--size", "64x48"]) == 0
    assert main(["generate", "--out", str(two), "--scenes", "3", "--seed", "2", "--size", "64x48",
                 "--workers", "2"]) == 0
    for i in range(3):
        with np.load(one / f"scene_{i:06d}.npz") as a, np.load(two / f"scene_{i:06d}.npz") as b:
            assert all(np.array_equal(a[k], b[k]) for k in a.files)
    assert json.loads((two / MANIFEST_FILE).read_text())["count"] == 3
