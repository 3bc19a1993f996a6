"""``python -m services.sim capture`` writes a recording that ``--replay`` reads, with ground-truth
labels; ``python -m services.vision evaluate`` scores a backend on it: every labelled instance
clicked and reported with its IoU, the mean and the time; bad input exits 2 naming the problem."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.sim.__main__ import main as sim_main
from services.vision.__main__ import main
from services.vision.replay import Replay
from services.vision.segmentation.scoring import MIN_CLICKABLE_PX, read_labels

REPO = Path(__file__).resolve().parents[2]
#: The demo's scene of seed 3: three objects apart on the table, each segmented whole today.
OBJECTS, SEED = ("box_cube", "bottle_small", "box_small"), 3


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], cwd=REPO, capture_output=True, text=True, timeout=180)


@pytest.fixture(scope="module")
def capture(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("capture") / "scene"
    proc = _run("services.sim", "capture", "--objects", ",".join(OBJECTS), "--seed", str(SEED), "--frames", "2",
                "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "1 = box_cube, 2 = bottle_small, 3 = box_small" in proc.stdout
    return out


def test_capture_writes_the_replay_layout_with_labels(capture):
    files = sorted(str(p.relative_to(capture)) for p in capture.rglob("*") if p.is_file())
    assert files == ["camera.json", "color/000000.png", "color/000001.png", "depth/000000.png", "depth/000001.png",
                     "labels/000000.png", "labels/000001.png", "poses.json"]
    replay = Replay(capture)
    assert replay.numbers == [0, 1] and replay.has_poses
    frame = replay.frame(0)
    assert frame.color_rgb.shape == (480, 640, 3) and np.isfinite(frame.T_base_cam).all()
    depth = cv2.imread(str(capture / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and 200 < np.median(depth[depth > 0]) < 1500   # millimetres, arm's length
    for n in (0, 1):
        raw = cv2.imread(str(capture / "labels" / f"{n:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16 and raw.shape == (480, 640)
        assert set(np.unique(raw)) == {0, 1, 2, 3}                 # background, table and robot all 0
    # The labels are the frame's objects: their pixels stand above the table, the background's mostly not.
    ids = read_labels(capture / "labels" / "000000.png").ids
    table_m = np.median(frame.depth_m[(ids == 0) & (frame.depth_m > 0)])
    for k in (1, 2, 3):
        assert np.median(frame.depth_m[(ids == k) & (frame.depth_m > 0)]) < table_m - 0.01


def test_capture_refuses_to_overwrite_a_recording(capture, capsys):
    assert sim_main(["capture", "--objects", "can", "--out", str(capture)]) == 2
    assert "a recording exists already (--overwrite replaces it)" in capsys.readouterr().err
    assert sim_main(["capture", "--objects", "can", "--frames", "0", "--out", str(capture)]) == 2
    assert "--frames must be in [1, 30]" in capsys.readouterr().err


def test_capture_overwrite_replaces_frames_and_labels(capture, tmp_path):
    old = tmp_path / "old"
    for p in capture.rglob("*"):
        if p.is_file():
            (old / p.relative_to(capture)).parent.mkdir(parents=True, exist_ok=True)
            (old / p.relative_to(capture)).write_bytes(p.read_bytes())
    assert sim_main(["capture", "--objects", "can", "--seed", "4", "--out", str(old), "--overwrite"]) == 0
    assert sorted(p.name for p in (old / "labels").iterdir()) == ["000000.png"]   # frame 1's are gone
    assert Replay(old).numbers == [0]
    assert set(np.unique(read_labels(old / "labels" / "000000.png").ids)) == {0, 1}


def test_evaluate_reports_every_instance_with_its_iou(capture):
    labels = capture / "labels" / "000000.png"
    proc = _run("services.vision", "evaluate", "--replay", str(capture), "--labels", str(labels), "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["frame"] == 0 and doc["backend"] == "hybrid" and doc["image_px"] == [640, 480]
    truth = read_labels(labels).ids
    assert [r["id"] for r in doc["instances"]] == [1, 2, 3] and doc["skipped"] == []
    for r in doc["instances"]:
        u, v = r["click_uv"]
        assert truth[v, u] == r["id"]                             # the click is on the instance ...
        assert r["area_px"] == np.count_nonzero(truth == r["id"]) >= MIN_CLICKABLE_PX
        assert r["iou"] > 0.5 and r["class_name"], r
    assert doc["mean_iou"] == pytest.approx(np.mean([r["iou"] for r in doc["instances"]]), abs=1e-3)
    # The model-free backend at a click returns the instances near it only (one here: the objects stand apart).
    assert 0 < doc["segment_s"] < 30 and doc["segmented_instances"] >= 1


def test_evaluate_text_and_colour_labels_on_another_frame(capture, tmp_path, capsys):
    # Frame 1's labels as a colour PNG (what an annotation tool writes): the same instances, the same IoUs.
    ids = read_labels(capture / "labels" / "000001.png").ids
    palette = np.array([[0, 0, 0], [255, 0, 0], [0, 200, 0], [20, 40, 250]], dtype=np.uint8)  # RGB per id
    colour = tmp_path / "colour.png"
    cv2.imwrite(str(colour), cv2.cvtColor(palette[ids], cv2.COLOR_RGB2BGR))
    assert main(["evaluate", "--replay", str(capture), "--frame", "1", "--json"]) == 0
    by_id = json.loads(capsys.readouterr().out)
    assert main(["evaluate", "--replay", str(capture), "--frame", "1", "--labels", str(colour), "--json"]) == 0
    by_colour = json.loads(capsys.readouterr().out)
    assert by_colour["labels"] == str(colour) and by_id["labels"] == str(capture / "labels" / "000001.png")
    # Colours are numbered in the order of their value 0xRRGGBB: (0,200,0) < (20,40,250) < (255,0,0).
    order = {1: 2, 2: 3, 3: 1}                                       # colour id -> ground-truth id
    assert len(by_colour["instances"]) == 3
    for r in by_colour["instances"]:
        twin, = [t for t in by_id["instances"] if t["id"] == order[r["id"]]]
        assert r["color_rgb"] == palette[twin["id"]].tolist()
        assert (r["click_uv"], r["class_name"]) == (twin["click_uv"], twin["class_name"])
        # (GrabCut draws from OpenCV's global random state, so a second run in one process may move a few pixels.)
        assert r["iou"] == pytest.approx(twin["iou"], abs=0.01)

    assert main(["evaluate", "--replay", str(capture), "--frame", "1", "--min-px", "11000"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("hybrid on frame 000001 of ") and " s per click" in text
    assert "mean IoU " in text and "over 1 instance(s)" in text     # only the box_cube is that large
    assert "skipped (under 11000 px): 2 (" in text and "), 3 (" in text


def _labels(tmp_path: Path, img: np.ndarray) -> str:
    path = tmp_path / "labels.png"
    cv2.imwrite(str(path), img)
    return str(path)


@pytest.mark.parametrize("case, message", [
    ("missing folder", "nowhere: not a folder"),
    ("another size", "320x240 pixels, but the frame is 640x480"),
    ("unreadable", "not a readable PNG"),
    ("no instances", "no labelled instance (every pixel is background)"),
    ("only slivers", "no labelled instance of at least --min-px 1500 pixels (the largest has 100)"),
    ("float image", "expected an 8- or 16-bit PNG with 1 channel (instance ids) or 3-4 (colours), got 32-bit"),
    ("no labels file", "labels/000000.png: missing"),
    ("no such frame", "no frame 000007"),
])
def test_bad_input_exits_2_naming_the_problem(capture, tmp_path, capsys, case, message):
    args = ["evaluate", "--replay", str(capture)]
    if case == "missing folder":
        args[2] = str(tmp_path / "nowhere")
    elif case == "another size":
        args += ["--labels", _labels(tmp_path, np.ones((240, 320), np.uint8))]
    elif case == "unreadable":
        (tmp_path / "labels.png").write_text("not an image")
        args += ["--labels", str(tmp_path / "labels.png")]
    elif case == "no instances":
        args += ["--labels", _labels(tmp_path, np.zeros((480, 640), np.uint16))]
    elif case == "only slivers":
        sliver = np.zeros((480, 640), np.uint8)
        sliver[:10, :10] = 4
        args += ["--labels", _labels(tmp_path, sliver)]
    elif case == "float image":                                        # a TIFF of floats: readable, not ids
        cv2.imwrite(str(tmp_path / "labels.tiff"), np.ones((480, 640), np.float32))
        args += ["--labels", str(tmp_path / "labels.tiff")]
    elif case == "no labels file":
        bare = tmp_path / "bare"
        for sub in ("color", "depth"):
            (bare / sub).mkdir(parents=True)
            (bare / sub / "000000.png").write_bytes((capture / sub / "000000.png").read_bytes())
        (bare / "camera.json").write_bytes((capture / "camera.json").read_bytes())
        args[2] = str(bare)
    elif case == "no such frame":
        args += ["--frame", "7"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("python -m services.vision evaluate: error: ") and message in err, err
