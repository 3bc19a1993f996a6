"""The replay backend: a recorded folder plays back what was written; broken folders are refused
with a RecordingError that names the file."""
from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from schemas.sensing import Intrinsics
from services.core.frames import RGBD
from services.vision.replay import RecordingError, Replay, write_recording
from tests.vision import segmentation_scenes as scenes


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The simulated mug burst (5 frames with camera poses), recorded."""
    view = scenes.mug_burst()
    folder = write_recording(tmp_path_factory.mktemp("rec") / "mug", view.frames)
    return folder, view


def _copy(recorded, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(recorded[0], dst)
    return dst


def test_a_recording_plays_back_what_was_recorded(recorded):
    folder, view = recorded
    replay = Replay(folder)
    assert len(replay) == 5 and replay.numbers == [0, 1, 2, 3, 4] and replay.has_poses
    assert replay.intrinsics == view.frames[0].intrinsics
    for original, played in zip(view.frames, replay):
        assert isinstance(played, RGBD)
        assert np.array_equal(played.color_rgb, original.color_rgb)
        assert played.depth_m.dtype == np.float32
        assert np.abs(played.depth_m - original.depth_m).max() <= 0.0005 + 1e-6    # 1 mm units, rounded
        assert np.array_equal(played.depth_m > 0, original.depth_m > 0)
        assert np.allclose(played.T_base_cam, original.T_base_cam)
        assert played.stamp_s == pytest.approx(original.stamp_s)
    burst = replay.burst(3, 5)
    assert len(burst) == 2                                  # the recording ends after frame 4
    assert np.array_equal(burst[0].color_rgb, view.frames[3].color_rgb)


def test_a_recording_without_poses_stays_in_the_camera_frame(tmp_path):
    k = Intrinsics(width_px=8, height_px=6, fx_px=10.0, fy_px=10.0, cx_px=4.0, cy_px=3.0)
    frame = RGBD(color_rgb=np.full((6, 8, 3), 7, np.uint8), depth_m=np.full((6, 8), 0.5, np.float32),
                 intrinsics=k, T_base_cam=None)
    folder = write_recording(tmp_path / "r", [frame, frame], depth_scale_m=0.0001, first_number=7)
    replay = Replay(folder)
    assert replay.numbers == [7, 8] and not replay.has_poses
    assert replay.frame(8).T_base_cam is None
    assert replay.frame(7).depth_m == pytest.approx(np.full((6, 8), 0.5), abs=5e-5)
    assert json.loads((folder / "camera.json").read_text())["depth_scale"] == 0.0001


def test_the_writer_refuses_what_it_cannot_store(recorded, tmp_path):
    frames = scenes.mug_burst().frames
    with pytest.raises(FileExistsError):
        write_recording(recorded[0], frames)
    far = RGBD(color_rgb=frames[0].color_rgb, depth_m=np.full(frames[0].shape, 70.0, np.float32),
               intrinsics=frames[0].intrinsics, T_base_cam=None)
    with pytest.raises(ValueError, match="16 bits"):
        write_recording(tmp_path / "far", [far])
    with pytest.raises(ValueError, match="every frame or none"):
        write_recording(tmp_path / "mixed", [frames[0], far])
    with pytest.raises(ValueError, match="no frames"):
        write_recording(tmp_path / "none", [])


@pytest.mark.parametrize("breakage, names", [
    (lambda d: (d / "camera.json").unlink(), "camera.json"),
    (lambda d: (d / "camera.json").write_text("{not json"), "camera.json"),
    (lambda d: (d / "camera.json").write_text(json.dumps({"fx": 600})), "camera.json"),
    (lambda d: _edit_camera(d, depth_scale=0), "camera.json"),
    (lambda d: _edit_camera(d, width=-5), "camera.json"),
    (lambda d: _edit_camera(d, lens="wide"), "camera.json"),
    (lambda d: (d / "depth" / "000002.png").unlink(), "depth/000002.png: missing"),   # ragged: colour without depth
    (lambda d: (d / "color" / "000004.png").unlink(), "color/000004.png: missing"),   # ragged: depth without colour
    (lambda d: shutil.rmtree(d / "depth"), "depth"),
    (lambda d: (d / "poses.json").write_text(json.dumps({"T_base_cam": {"000000": np.eye(4).tolist()}})),
     "poses.json"),                                                              # poses for one frame of five
    (lambda d: _edit_pose(d, "000001", (np.eye(4) * 2).tolist()), "poses.json"),  # not rigid
    (lambda d: _edit_pose(d, "000001", [[1, 0], [0, 1]]), "poses.json"),
])
def test_broken_folders_are_refused_when_opened(recorded, tmp_path, breakage, names):
    folder = _copy(recorded, tmp_path)
    breakage(folder)
    with pytest.raises(RecordingError) as err:
        Replay(folder)
    assert names in str(err.value)
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize("breakage, names", [
    (lambda d: (d / "color" / "000001.png").write_bytes(b"\x89PNG garbage"), "color/000001.png"),
    (lambda d: cv2.imwrite(str(d / "depth" / "000001.png"), np.zeros((480, 640), np.uint8)), "depth/000001.png"),
    (lambda d: cv2.imwrite(str(d / "color" / "000001.png"), np.zeros((480, 640), np.uint8)), "color/000001.png"),
    (lambda d: cv2.imwrite(str(d / "depth" / "000001.png"), np.zeros((240, 320), np.uint16)), "depth/000001.png"),
])
def test_corrupt_images_are_refused_when_read(recorded, tmp_path, breakage, names):
    folder = _copy(recorded, tmp_path)
    breakage(folder)
    replay = Replay(folder)                    # the layout is fine
    replay.frame(0)
    with pytest.raises(RecordingError) as err:
        replay.frame(1)
    assert names in str(err.value)


def test_missing_frames_and_folders(recorded, tmp_path):
    with pytest.raises(RecordingError, match="not a folder"):
        Replay(tmp_path / "nowhere")
    with pytest.raises(RecordingError, match="no frame 000009"):
        Replay(recorded[0]).frame(9)
    empty = tmp_path / "empty"
    (empty / "color").mkdir(parents=True)
    (empty / "depth").mkdir()
    shutil.copy(recorded[0] / "camera.json", empty)
    with pytest.raises(RecordingError, match="no NNNNNN.png frames"):
        Replay(empty)


def test_other_pose_layouts_are_read(recorded, tmp_path):
    folder = _copy(recorded, tmp_path)
    poses = json.loads((folder / "poses.json").read_text())["T_base_cam"]
    as_list = [poses[f"{i:06d}"]["T_base_cam"] for i in range(5)]
    (folder / "poses.json").write_text(json.dumps(as_list))
    assert np.allclose(Replay(folder).frame(2).T_base_cam, as_list[2])


def _edit_camera(folder, **changes):
    doc = json.loads((folder / "camera.json").read_text())
    doc.update(changes)
    (folder / "camera.json").write_text(json.dumps(doc))


def _edit_pose(folder, name, T):
    doc = json.loads((folder / "poses.json").read_text())
    doc["T_base_cam"][name]["T_base_cam"] = T
    (folder / "poses.json").write_text(json.dumps(doc))
