"""``python -m services.vision segment`` on a recorded folder: the voted name, votes, mask and box;
bad arguments and folders give a clear message and exit code 2."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.vision.__main__ import main
from services.vision.replay import write_recording
from services.sim.evaluation import click_points, iou
from tests.vision import segmentation_scenes as scenes

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    view = scenes.mug_burst()
    folder = write_recording(tmp_path_factory.mktemp("cli") / "mug", view.frames)
    (object_id, pixel), = click_points(view.instance_ids[0]).items()
    return folder, view, object_id, pixel


def test_segment_prints_json_and_writes_the_mask(recording, tmp_path):
    folder, view, object_id, (u, v) = recording
    out = tmp_path / "mask.png"
    proc = subprocess.run([sys.executable, "-m", "services.vision", "segment", "--replay", str(folder),
                           "--at", f"{u},{v}", "--out", str(out), "--json"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["found"] and doc["name"] == "cup"
    assert doc["total_votes"] == 500.0 and doc["frames"] == [0, 1, 2, 3, 4]
    assert sum(doc["votes"].values()) <= 500.0 + 1e-6 and doc["votes"]["cup"] > 250
    mask = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
    assert np.count_nonzero(mask) == doc["mask_area_px"]
    u0, v0, u1, v1 = doc["bbox_px"]
    assert np.count_nonzero(mask[v0:v1, u0:u1]) == doc["mask_area_px"]
    assert iou(mask > 0, view.instance_ids[doc["mask_frame"]] == object_id) >= 0.85


def test_segment_text_output_and_an_empty_pixel(recording, capsys):
    folder, _, _, (u, v) = recording
    assert main(["segment", "--replay", str(folder), "--at", f"{u},{v}", "--burst", "2"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("cup: ") and "/200 votes" in text and "mask: frame 00000" in text
    # A table corner far from the mug: every frame votes unknown; no mask.
    assert main(["segment", "--replay", str(folder), "--at", "5,5", "--burst", "1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["name"] == "unknown" and not doc["found"] and doc["mask_area_px"] == 0 and doc["bbox_px"] is None


@pytest.mark.parametrize("args, message", [
    (["--at", "10,10"], "nowhere: not a folder"),
    (["--at", "9999,10"], "outside the 640x480 image"),
    (["--at", "10,10", "--frame", "42"], "no frame 000042"),
    (["--at", "10,10", "--graspable", "dining table"], "not among the hybrid backend's classes"),
])
def test_bad_folders_and_pixels_exit_2(recording, capsys, args, message):
    folder = recording[0]
    replay = str(folder.parent / "nowhere") if message.startswith("nowhere") else str(folder)
    assert main(["segment", "--replay", replay, *args]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and message in err


@pytest.mark.parametrize("args", [["--at", "ten,10"], ["--at", "1,2,3"], ["--burst", "0", "--at", "1,2"],
                                  ["--radius-px", "-3", "--at", "1,2"], []])
def test_malformed_arguments_exit_2(recording, capsys, args):
    with pytest.raises(SystemExit) as exit_:
        main(["segment", "--replay", str(recording[0]), *args])
    assert exit_.value.code == 2
    assert "error:" in capsys.readouterr().err
