"""``python -m services.vision overlay`` draws what each click selects on a recorded frame: the
selected masks, where the ground truth says the objects are; "nothing" for a click on the table;
one panel per backend; bad clicks exit 2."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.sim.__main__ import main as sim_main
from services.vision.__main__ import main
from services.vision.overlay import TITLE_HEIGHT_PX
from services.vision.segmentation.scoring import click_points, read_labels

OBJECTS, SEED = ("box_cube", "bottle_small", "box_small"), 3


@pytest.fixture(scope="module")
def capture(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("overlay") / "scene"
    assert sim_main(["capture", "--objects", ",".join(OBJECTS), "--seed", str(SEED), "--out", str(out)]) == 0
    return out


def test_overlay_draws_the_clicked_objects_and_says_nothing_on_the_table(capture, tmp_path, capsys):
    ids = read_labels(capture / "labels" / "000000.png").ids
    clicks = click_points(ids)
    table = np.argwhere((ids == 0) & (cv2.dilate((ids > 0).astype(np.uint8), np.ones((81, 81), np.uint8)) == 0))
    table_uv = (int(table[len(table) // 2][1]), int(table[len(table) // 2][0]))
    out = tmp_path / "overlay.png"
    args = ["overlay", "--replay", str(capture), "--out", str(out), "--json"]
    for u, v in list(clicks.values()) + [table_uv]:
        args += ["--at", f"{u},{v}"]
    assert main(args) == 0
    report = json.loads(capsys.readouterr().out)
    (panel,) = report["panels"]
    assert panel["backend"] == "hybrid" and len(panel["clicks"]) == len(clicks) + 1
    for click in panel["clicks"][:-1]:
        assert click["name"] is not None and 0 < click["image_share"] < 0.05   # an object, not the table
    assert panel["clicks"][-1]["name"] is None and panel["clicks"][-1]["image_share"] == 0.0
    image = cv2.imread(str(out))
    assert image.shape == (480 + TITLE_HEIGHT_PX, 640, 3)
    # Where an object was selected the image is tinted: it differs from the frame there, not far off.
    frame = cv2.imread(str(capture / "color" / "000000.png"))
    changed = np.abs(image[TITLE_HEIGHT_PX:].astype(int) - frame.astype(int)).sum(axis=2) > 30
    for k in clicks:
        assert changed[ids == k].mean() > 0.8
    assert changed[table[:, 0], table[:, 1]].mean() < 0.05


def test_overlay_puts_backends_side_by_side(capture, tmp_path):
    out = tmp_path / "two.png"
    u, v = next(iter(click_points(read_labels(capture / "labels" / "000000.png").ids).values()))
    assert main(["overlay", "--replay", str(capture), "--at", f"{u},{v}", "--backend", "model_free",
                 "--backend", "model_free", "--out", str(out)]) == 0
    assert cv2.imread(str(out)).shape[1] == 2 * 640 + 8


def test_overlay_refuses_a_click_off_the_image(capture, tmp_path, capsys):
    assert main(["overlay", "--replay", str(capture), "--at", "700,10", "--out", str(tmp_path / "x.png")]) == 2
    assert "--at 700,10 lies outside the 640x480 image" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
