"""Bad input to the quality measure gets one clear, typed error naming the field."""
from __future__ import annotations

import numpy as np
import pytest

from services.refine.quality import QualityInputError, evaluate_batch, evaluate_reference, validate_inputs
from tests.refine import quality_shapes as shapes

SIL = shapes.rectangle(30, 50)
HEIGHT, WIDTH = SIL.shape
POSES = np.array([[160.0, 120.0, 0.0]])
GOOD = dict(silhouette=SIL, poses=POSES, open_width_px=120, finger_width_px=20, n_lines=10)


def bad(**change):
    return {**GOOD, **change}


with_255 = SIL * 255
with_255[0, 0] = 1
CASES = [
    # silhouette
    (bad(silhouette=SIL.tolist()), "silhouette", "numpy array"),
    (bad(silhouette=SIL[None]), "silhouette", "(H, W)"),
    (bad(silhouette=SIL.astype(np.float32)), "silhouette", "bool or uint8"),
    (bad(silhouette=SIL.astype(np.int64)), "silhouette", "bool or uint8"),
    (bad(silhouette=np.zeros((0, 5), np.uint8)), "silhouette", "is empty"),
    (bad(silhouette=np.zeros((10, 10), np.uint8)), "silhouette", "no object pixel"),
    (bad(silhouette=np.zeros((10, 10), bool)), "silhouette", "no object pixel"),
    (bad(silhouette=with_255), "silhouette", "binary"),
    # poses
    (bad(poses=np.array([160.0, 120.0, 0.0])), "poses", "(N, 3)"),
    (bad(poses=np.zeros((2, 2))), "poses", "(N, 3)"),
    (bad(poses=np.array([["a", "b", "c"]])), "poses", "(N, 3)"),
    (bad(poses=np.ones((1, 3), bool)), "poses", "(N, 3)"),
    (bad(poses=[[1, 2, 3], [4, 5]]), "poses", "(N, 3)"),
    (bad(poses=np.array([[160.0, 120.0, 0.0], [10, np.nan, 0]])), "poses[1, 1]", "finite"),
    (bad(poses=np.array([[160.0, 120.0, np.inf]])), "poses[0, 2]", "finite"),
    (bad(poses=np.array([[-0.5, 120.0, 0.0]])), "poses[0, 0]", "inside the image"),
    (bad(poses=np.array([[WIDTH - 0.5, 120.0, 0.0]])), "poses[0, 0]", "inside the image"),
    (bad(poses=np.array([[10.0, HEIGHT, 0.0]])), "poses[0, 1]", "inside the image"),
    # widths
    (bad(open_width_px=0), "open_width_px", "> 1"),
    (bad(open_width_px=1.0), "open_width_px", "> 1"),
    (bad(open_width_px=-5.0), "open_width_px", "> 1"),
    (bad(open_width_px=float("nan")), "open_width_px", "finite"),
    (bad(open_width_px="120"), "open_width_px", "real number"),
    (bad(open_width_px=True), "open_width_px", "real number"),
    (bad(open_width_px=1e9), "open_width_px", "at most"),
    (bad(finger_width_px=0.0), "finger_width_px", "> 0"),
    (bad(finger_width_px=float("inf")), "finger_width_px", "finite"),
    (bad(finger_width_px=None), "finger_width_px", "real number"),
    # n_lines
    (bad(n_lines=0), "n_lines", "[1, finger_width_px = 20]"),
    (bad(n_lines=21), "n_lines", "[1, finger_width_px = 20]"),
    (bad(n_lines=3, finger_width_px=2.5), "n_lines", "[1, finger_width_px = 2.5]"),
    (bad(n_lines=10.0), "n_lines", "integer"),
    (bad(n_lines=True), "n_lines", "integer"),
    (bad(n_lines="10"), "n_lines", "integer"),
]


@pytest.mark.parametrize("kwargs, field, words", CASES)
@pytest.mark.parametrize("evaluate", [evaluate_batch, evaluate_reference, validate_inputs])
def test_bad_input_names_the_field(kwargs, field, words, evaluate):
    with pytest.raises(QualityInputError) as caught:
        evaluate(**kwargs)
    assert caught.value.field == field
    assert words in str(caught.value) and str(caught.value).startswith(f"{field}: ")
    assert isinstance(caught.value, ValueError)


def test_error_shows_the_bad_value():
    with pytest.raises(QualityInputError, match=r"got -3\.5"):
        validate_inputs(**bad(open_width_px=-3.5))
    with pytest.raises(QualityInputError, match=r"value 1 at row 0, col 0 beside 0 and 255"):
        validate_inputs(**bad(silhouette=with_255))
    with pytest.raises(QualityInputError, match=r"got 400\.0"):
        validate_inputs(**bad(poses=np.array([[1, 1, 0], [400.0, 1, 0]])))


@pytest.mark.parametrize(
    "kwargs",
    [
        bad(silhouette=SIL.astype(bool)),
        bad(silhouette=SIL * 255),
        bad(silhouette=SIL * 7),
        bad(poses=[[160, 120, 0]]),  # a list of int
        bad(poses=np.zeros((0, 3))),
        bad(poses=np.array([[0.0, 0.0, -100.0], [WIDTH - 1, HEIGHT - 1, 100.0]])),  # the corners
        bad(open_width_px=np.float32(1.01), finger_width_px=1, n_lines=1),
        bad(finger_width_px=20, n_lines=np.int64(20)),
    ],
)
def test_valid_edge_inputs_are_accepted(kwargs):
    inputs = validate_inputs(**kwargs)
    assert inputs.silhouette.dtype == bool and inputs.poses.dtype == np.float64
    q = evaluate_batch(**kwargs)
    assert np.all((q.score >= 0) & (q.score <= 1))
