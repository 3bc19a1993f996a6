"""Pictures (Fig. 3.7 style and the score map) and the command line."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from services.refine.quality import QualityInputError, evaluate_batch
from services.refine.quality.__main__ import main
from services.refine.quality.draw import CONTACT, GRPV_COLOUR, NORMAL, draw_pose, draw_score_map, score_map
from tests.refine import quality_shapes as shapes

X0, Y0 = shapes.CENTRE


def count_colour(img: np.ndarray, bgr) -> int:
    return int(np.all(img == np.array(bgr, np.uint8), axis=2).sum())


def test_pose_picture_shows_the_low_level_features():
    sil = shapes.trapezoid(15, math.radians(20), 120)
    img, q = draw_pose(sil, (X0, Y0, 0.2), 120, 20, 10)
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8 and min(img.shape[:2]) >= 400
    assert q.score[0] == evaluate_batch(sil, np.array([[X0, Y0, 0.2]]), 120, 20, 10).score[0]
    for colour in (*GRPV_COLOUR.values(), CONTACT, NORMAL):
        assert count_colour(img, colour) > 20, colour


def test_pose_picture_of_a_collision_has_no_grasp_points():
    img, q = draw_pose(shapes.rectangle(70, 50), (X0, Y0, 0.0), 120, 20, 10)
    assert q.collision[0]
    assert count_colour(img, CONTACT) == 0 and count_colour(img, GRPV_COLOUR[0]) == 0


def test_score_map_peaks_on_the_object():
    sil = shapes.rectangle(12, 40)  # 24 x 80 px bar, upright
    scores, best_theta, xs, ys = score_map(sil, 60, 10, 5, stride_px=4, n_thetas=12)
    assert scores.shape == (len(ys), len(xs)) and best_theta.shape == scores.shape
    assert np.all((scores >= 0) & (scores <= 1))
    k = np.unravel_index(np.argmax(scores), scores.shape)
    assert abs(xs[k[1]] - X0) <= 2 and abs(ys[k[0]] - Y0) <= 36 and scores[k] > 1 - 0.9 * 2 * 2 / 60
    assert best_theta[k] == 0  # close across the bar
    assert scores[0, 0] == 0  # a corner of the grid: nothing between the fingers
    fixed, _, _, _ = score_map(sil, 60, 10, 5, stride_px=4, theta_rad=math.pi / 2)
    assert fixed.max() < 0.5  # closing along the bar's 80 px length collides or slides


def test_score_map_picture():
    img, best = draw_score_map(shapes.spoon(), 100, 20, 10, stride_px=8, n_thetas=8)
    assert img.ndim == 3 and img.shape[1] >= 400
    assert evaluate_batch(shapes.spoon(), best[None], 100, 20, 10).score[0] > 0.9


def test_pictures_reject_bad_input():
    with pytest.raises(QualityInputError):
        draw_pose(shapes.blank(), (X0, Y0, 0.0), 120, 20, 10)
    with pytest.raises(QualityInputError):
        draw_score_map(shapes.rectangle(12, 40), 120, 20, 30)


@pytest.fixture
def mask_png(tmp_path):
    path = tmp_path / "mask.png"
    cv2.imwrite(str(path), shapes.trapezoid(15, math.radians(20), 120) * 255)
    return path


def test_cli_draw(mask_png, tmp_path, capsys):
    out = tmp_path / "pose.png"
    args = ["draw", "--silhouette", str(mask_png), "--pose", f"{X0},{Y0},0.1", "--r", "120", "--w", "20", "--n", "10"]
    assert main(args + ["--out", str(out)]) == 0
    assert cv2.imread(str(out)) is not None
    assert "score 0." in capsys.readouterr().out


def test_cli_scoremap(mask_png, tmp_path, capsys):
    out = tmp_path / "map.png"
    args = ["scoremap", "--silhouette", str(mask_png), "--r", "120", "--w", "20", "--n", "10", "--out", str(out)]
    assert main(args + ["--stride", "12", "--thetas", "6"]) == 0
    assert cv2.imread(str(out)) is not None and "best pose" in capsys.readouterr().out


def test_cli_errors_are_clear(mask_png, tmp_path, capsys):
    common = ["--r", "120", "--w", "20", "--n", "10", "--out", str(tmp_path / "x.png")]
    with pytest.raises(SystemExit) as exit_info:
        main(["draw", "--silhouette", str(mask_png), "--pose", "1,2", *common])
    assert exit_info.value.code == 2 and "X,Y,THETA" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["draw", "--silhouette", str(tmp_path / "nope.png"), "--pose", "1,2,3", *common])
    assert "cannot read the silhouette" in capsys.readouterr().err

    grey = tmp_path / "grey.png"
    cv2.imwrite(str(grey), np.arange(256, dtype=np.uint8).reshape(16, 16))
    assert main(["draw", "--silhouette", str(grey), "--pose", "1,2,3", *common]) == 2
    assert "silhouette: must be binary" in capsys.readouterr().err
    assert main(["draw", "--silhouette", str(mask_png), "--pose", "1e4,2,3", *common]) == 2
    assert "poses[0, 0]" in capsys.readouterr().err
    bad_out = ["--r", "120", "--w", "20", "--n", "10", "--out", str(tmp_path / "no_dir" / "x.png")]
    assert main(["draw", "--silhouette", str(mask_png), "--pose", f"{X0},{Y0},0", *bad_out]) == 2
    assert "cannot write" in capsys.readouterr().err
