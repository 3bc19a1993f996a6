"""Hand-camera calibration (sec. 4.1, eqs. 4.1-4.8): a known T_gripper_cam is recovered from
synthetic pattern samples, exactly without noise and within a few mm / tenths of a degree with
D435-like pick and depth noise; bad samples get CalibrationError."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.sim.camera import D435_COLOR_640x480, DepthNoise
from services.vision.calibration import (CalibrationError, calibrate, camera_pose, load_extrinsic, load_samples, main,
                                         pattern_in_camera, pattern_pose_from_gripper)
from services.sim.evaluation import look_at

K = D435_COLOR_640x480
GRIPPER_AT_PATTERN_M = (0.55, 0.05, 0.0)          # eq. 4.3: where the gripper held the pattern


def true_extrinsic() -> np.ndarray:
    """A camera beside the gripper, tilted and slightly yawed: no axis of it lines up with G's."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [10.0, -2.0, 3.0], degrees=True).as_matrix()
    T[:3, 3] = (0.004, 0.052, -0.035)
    return T


def pattern_points(rng: np.random.Generator, n_more: int = 15) -> np.ndarray:
    """Centre, a point 5 cm along +x, then n_more points on the 10 cm pattern (in P, z = 0)."""
    more = np.column_stack([rng.uniform(-0.05, 0.05, (n_more, 2)), np.zeros(n_more)])
    return np.vstack([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], more])


def view_poses(T_gripper_cam: np.ndarray) -> list[np.ndarray]:
    """Eight view poses looking at the pattern from 0.3 to 0.45 m, from all sides."""
    target = np.asarray(GRIPPER_AT_PATTERN_M)
    poses = []
    for k, (radius, height) in enumerate([(0.08, 0.35), (0.12, 0.3), (0.05, 0.45), (0.15, 0.4)] * 2):
        a = k * np.pi / 4
        eye = target + [radius * np.cos(a), radius * np.sin(a), height]
        poses.append(look_at(eye, target, T_gripper_cam))
    return poses


def picked_samples(rng: np.random.Generator, noisy: bool) -> dict:
    """A sample file as a user's picks would give it: pixels (rounded clicks) and their depths."""
    T_gc = true_extrinsic()
    T_base_pattern = pattern_pose_from_gripper(GRIPPER_AT_PATTERN_M)
    noise = DepthNoise()
    samples = []
    for T_base_gripper in view_poses(T_gc):
        T_cam_pattern = np.linalg.inv(camera_pose(T_base_gripper, T_gc)) @ T_base_pattern
        p = pattern_points(rng) @ T_cam_pattern[:3, :3].T + T_cam_pattern[:3, 3]
        u = K.fx_px * p[:, 0] / p[:, 2] + K.cx_px
        v = K.fy_px * p[:, 1] / p[:, 2] + K.cy_px
        z = p[:, 2]
        if noisy:   # a click within about half a pixel, on whole pixels; D435 depth noise, 1 mm units
            u, v = np.round(u + rng.normal(0, 0.5, len(u))), np.round(v + rng.normal(0, 0.5, len(v)))
            z = np.round((z + rng.normal(0, noise.sigma_m(z))) / noise.depth_unit_m) * noise.depth_unit_m
        samples.append({"T_base_gripper": T_base_gripper.tolist(), "pixels_uv": np.column_stack([u, v]).tolist(),
                        "depths_m": z.tolist()})
    return {"pattern": {"gripper_position_m": list(GRIPPER_AT_PATTERN_M)},
            "intrinsics": {"width_px": K.width_px, "height_px": K.height_px, "fx_px": K.fx_px, "fy_px": K.fy_px,
                           "cx_px": K.cx_px, "cy_px": K.cy_px},
            "samples": samples}


def errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    dT = np.linalg.inv(T_true) @ T_est
    return float(np.linalg.norm(dT[:3, 3])), float(np.degrees(Rotation.from_matrix(dT[:3, :3]).magnitude()))


def test_noise_free_samples_give_the_extrinsic_exactly(tmp_path):
    extrinsic = calibrate(*load_samples(write(tmp_path, picked_samples(np.random.default_rng(0), noisy=False))))
    dt, dr = errors(extrinsic.T_gripper_cam, true_extrinsic())
    assert dt < 1e-9 and dr < 1e-6
    assert max(v.plane_rms_m for v in extrinsic.views) < 1e-12


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_noisy_picks_recover_the_extrinsic_through_the_cli(tmp_path, seed, capsys):
    # 8 views, 17 picks each, clicks within about 0.5 px and D435 depth noise.
    samples, out = tmp_path / "samples.json", tmp_path / "extrinsic.json"
    samples.write_text(json.dumps(picked_samples(np.random.default_rng(seed), noisy=True)))
    assert main([str(samples), "--out", str(out)]) == 0
    T = load_extrinsic(out)
    dt, dr = errors(T, true_extrinsic())
    # Seeds 1 to 10 measured 0.2 to 3.2 mm and 0.15 to 0.42 deg, single views up to 7 mm and 1.7 deg.
    assert dt < 0.004 and dr < 0.6, f"extrinsic off by {dt * 1e3:.2f} mm, {dr:.3f} deg"
    doc = json.loads(out.read_text())
    assert doc["views"] == 8 and (doc["parent"], doc["child"]) == ("gripper", "camera_optical")
    # Each single view is worse than the mean: averaging over views is what buys the accuracy.
    assert max(v["rotation_dev_deg"] for v in doc["per_view"]) > dr
    assert "T_gripper_cam from 8 view(s)" in capsys.readouterr().out


def write(tmp_path, doc: dict):
    path = tmp_path / "samples.json"
    path.write_text(json.dumps(doc))
    return path


def test_a_bad_view_stands_out_in_the_per_view_deviation(tmp_path):
    T_pattern, samples = load_samples(write(tmp_path, picked_samples(np.random.default_rng(4), noisy=True)))
    T_bad = samples[3][0].copy()
    T_bad[:3, 3] += (0.02, 0.0, 0.0)             # the arm was not where its kinematics said
    samples[3] = (T_bad, samples[3][1])
    extrinsic = calibrate(T_pattern, samples)
    assert int(np.argmax(extrinsic.translation_dev_m)) == 3
    assert extrinsic.translation_dev_m[3] > 0.015


def test_points_in_the_camera_frame_are_accepted_as_well(tmp_path):
    rng = np.random.default_rng(5)
    T_gc = true_extrinsic()
    T_base_pattern = pattern_pose_from_gripper(GRIPPER_AT_PATTERN_M)
    samples = []
    for T_base_gripper in view_poses(T_gc)[:3]:
        T_cam_pattern = np.linalg.inv(camera_pose(T_base_gripper, T_gc)) @ T_base_pattern
        samples.append((T_base_gripper, pattern_points(rng) @ T_cam_pattern[:3, :3].T + T_cam_pattern[:3, 3]))
    doc = {"pattern": {"T_base_pattern": T_base_pattern.tolist()},
           "samples": [{"T_base_gripper": T.tolist(), "points_cam_m": p.tolist()} for T, p in samples]}
    dt, dr = errors(calibrate(*load_samples(write(tmp_path, doc))).T_gripper_cam, T_gc)
    assert dt < 1e-9 and dr < 1e-6


def test_the_pattern_frame_follows_eqs_4_4_to_4_8():
    # A tilted plane z = 0.1 x - 0.2 y + 0.5 in C: the fit returns its normal towards the camera,
    # the origin at the first point and x towards the second.
    x, y = np.meshgrid(np.linspace(-0.05, 0.05, 4), np.linspace(-0.05, 0.05, 4))
    pts = np.column_stack([x.ravel(), y.ravel(), 0.1 * x.ravel() - 0.2 * y.ravel() + 0.5])
    pts = np.vstack([[0.0, 0.0, 0.5], [0.04, 0.0, 0.504], pts])
    T, rms = pattern_in_camera(pts)
    n = np.array([0.1, -0.2, -1.0]) / np.linalg.norm([0.1, -0.2, -1.0])
    np.testing.assert_allclose(T[:3, 2], n, atol=1e-12)           # towards the camera: n . p < 0
    np.testing.assert_allclose(T[:3, 3], [0, 0, 0.5], atol=1e-12)
    np.testing.assert_allclose(T[:3, 0], np.array([1, 0, 0.1]) / np.linalg.norm([1, 0, 0.1]), atol=1e-12)
    assert rms < 1e-12


@pytest.mark.parametrize("points, match", [
    ([[0, 0, 0.5], [0.05, 0, 0.5]], "at least 3"),
    ([[0, 0, 0.5], [0.05, 0, 0.5], [0.1, 0, 0.5], [0.15, 0, 0.5]], "collinear"),
    ([[0, 0, 0.5], [0.005, 0, 0.5], [0, 0.05, 0.5], [0.05, 0.05, 0.5]], "at least 10 mm"),
    ([[0, 0, 0.5], [0.05, 0, 0.5], [0, 0.05, 0.5], [0.05, 0.05, float("nan")]], "finite"),
    ([[0, 0, 0.5], [0.05, 0, 0.5 + 0.05 * 5], [0, 0.05, 0.5], [0.05, 0.05, 0.5 + 0.05 * 5]], "off its normal"),
])
def test_degenerate_picks_are_refused(points, match):
    with pytest.raises(CalibrationError, match=match):
        pattern_in_camera(np.asarray(points, dtype=float))


def test_bad_sample_files_get_a_clear_error(tmp_path, capsys):
    good = picked_samples(np.random.default_rng(6), noisy=False)
    cases = {
        "not json": "{",
        "no pattern": json.dumps({"samples": good["samples"]}),
        "both pattern forms": json.dumps({**good, "pattern": {"gripper_position_m": [0, 0, 0], "T_base_pattern": np.eye(4).tolist()}}),
        "no intrinsics for pixels": json.dumps({k: v for k, v in good.items() if k != "intrinsics"}),
        "bad intrinsics": json.dumps({**good, "intrinsics": {"fx_px": -1}}),
        "non-rigid gripper pose": json.dumps({**good, "samples": [{**good["samples"][0], "T_base_gripper": (2 * np.eye(4)).tolist()}]}),
        "missing depth": json.dumps({**good, "samples": [{**good["samples"][0], "depths_m": [0.0] * 17}]}),
        "unknown key": json.dumps({**good, "samples": [{**good["samples"][0], "extra": 1}]}),
    }
    for name, text in cases.items():
        path = tmp_path / "bad.json"
        path.write_text(text)
        with pytest.raises(CalibrationError):
            calibrate(*load_samples(path))
        assert main([str(path), "--out", str(tmp_path / "x.json")]) == 2, name
        assert "error:" in capsys.readouterr().err, name
    with pytest.raises(CalibrationError, match="extrinsic from"):
        load_extrinsic(tmp_path / "bad.json")
