"""The offline CLI: ``grasps --replay FOLDER --at U,V [--frame N] --json`` on a recorded simulated frame."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.detect.cli import main
from services.detect.filtering import CATEGORY_LABELS
from services.sim.world import SimWorld
from tests.detect.detect_scenes import capture, click_center

DEPTH_SCALE_M = 0.001   # the D435's default depth unit


def record(folder: Path, frames, with_poses: bool, first_number: int = 0) -> Path:
    """Write frames in the replay format: color/, depth/, camera.json, optionally poses.json."""
    (folder / "color").mkdir(parents=True)
    (folder / "depth").mkdir()
    k = frames[0].intrinsics
    (folder / "camera.json").write_text(json.dumps({"fx": k.fx_px, "fy": k.fy_px, "cx": k.cx_px, "cy": k.cy_px,
                                                    "width": k.width_px, "height": k.height_px,
                                                    "depth_scale": DEPTH_SCALE_M}))
    poses = {}
    for i, f in enumerate(frames):
        n = first_number + i
        cv2.imwrite(str(folder / "color" / f"{n:06d}.png"), cv2.cvtColor(f.color_rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(folder / "depth" / f"{n:06d}.png"), np.round(f.depth_m / DEPTH_SCALE_M).astype(np.uint16))
        poses[f"{n:06d}"] = f.T_base_cam.tolist()
    if with_poses:
        (folder / "poses.json").write_text(json.dumps(poses))
    return folder


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    with SimWorld() as world:
        _, box, box_ids = capture(world, 0, ["box_cube"])
        _, phone, phone_ids = capture(world, 5, ["cell_phone"])
    root = tmp_path_factory.mktemp("replay")
    return {"posed": (record(root / "posed", [phone, box], True, first_number=7), click_center(box, box_ids, 1)),
            "bare": (record(root / "bare", [box], False), click_center(box, box_ids, 1)),
            "phone": (record(root / "phone", [phone], True), click_center(phone, phone_ids, 1))}


def run(capsys, *argv) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_grasps_in_the_base_frame_when_the_recording_has_poses(scenes, capsys):
    folder, (u, v) = scenes["posed"]
    code, out, _ = run(capsys, "grasps", "--replay", str(folder), "--at", f"{u},{v}", "--frame", "8", "--json")
    assert code == 0
    report = json.loads(out)
    assert report["frame"] == 8 and report["pose_frame"] == "base" and report["reason"] == ""
    assert len(report["grasps"]) >= 3
    assert all(g["category"] in CATEGORY_LABELS for g in report["grasps"])
    assert len({g["category"] for g in report["grasps"]}) == len(report["grasps"])     # one per category
    scores = [g["score"] for g in report["grasps"]]
    assert scores == sorted(scores, reverse=True)
    for g in report["grasps"]:
        assert 0.0 < g["width_m"] <= 0.085 and len(g["position_m"]) == 3 and len(g["orientation_xyzw"]) == 4
        assert 0.0 < g["position_m"][2] < 0.3                 # above the table (z = 0), near the box


def test_grasps_stay_in_the_camera_frame_without_poses(scenes, capsys):
    folder, (u, v) = scenes["bare"]
    code, out, _ = run(capsys, "grasps", "--replay", str(folder), "--at", f"{u},{v}", "--json")
    report = json.loads(out)
    assert code == 0 and report["pose_frame"] == "camera_optical" and report["grasps"]
    assert all(g["sub_category"] is None for g in report["grasps"])
    assert {g["main_category"] for g in report["grasps"]} <= {"top-down", "angled-down", "side", "angled-up",
                                                              "bottom-up"}
    assert all(g["position_m"][2] > 0.2 for g in report["grasps"])      # metres in front of the camera


def test_a_flat_phone_gives_no_grasp_and_a_table_says_so(scenes, capsys):
    folder, (u, v) = scenes["phone"]
    code, out, _ = run(capsys, "grasps", "--replay", str(folder), "--at", f"{u},{v}", "--json")
    report = json.loads(out)
    assert code == 0 and report["grasps"] == [] and report["reason"] == "thin_object"
    code, out, _ = run(capsys, "grasps", "--replay", str(folder), "--at", f"{u},{v}")
    assert code == 0 and "no grasp (thin_object)" in out
    assert f"stands {report['object_height_m']:.3f} m over the support under the click" in out


@pytest.mark.parametrize("args, message", [
    (["--at", "9999,10"], "outside the 640 x 480 image"),
    (["--at", "10,10", "--frame", "3"], "no frame 000003"),
])
def test_bad_requests_exit_2_with_a_message(scenes, capsys, args, message):
    folder, _ = scenes["bare"]
    code, out, err = run(capsys, "grasps", "--replay", str(folder), *args)
    assert code == 2 and message in err and out == ""


def test_bad_recordings_and_arguments(tmp_path, capsys):
    code, _, err = run(capsys, "grasps", "--replay", str(tmp_path / "missing"), "--at", "1,1")
    assert code == 2 and "not a folder" in err
    (tmp_path / "color").mkdir()
    code, _, err = run(capsys, "grasps", "--replay", str(tmp_path), "--at", "1,1")
    assert code == 2 and "camera.json: missing" in err
    (tmp_path / "camera.json").write_text(json.dumps({"fx": 615.0, "fy": 615.0, "cx": 320.0, "cy": 240.0, "width": 640,
                                                      "height": 480, "depth_scale": DEPTH_SCALE_M}))
    code, _, err = run(capsys, "grasps", "--replay", str(tmp_path), "--at", "1,1")
    assert code == 2 and "depth: missing" in err
    (tmp_path / "depth").mkdir()
    code, _, err = run(capsys, "grasps", "--replay", str(tmp_path), "--at", "1,1")
    assert code == 2 and "no NNNNNN.png frames" in err
    with pytest.raises(SystemExit) as exc:
        main(["grasps", "--replay", str(tmp_path), "--at", "one,two"])
    assert exc.value.code == 2 and "U,V as two integers" in capsys.readouterr().err
