"""Property-based tests: on any valid input the measure answers, in range and as the reference;
on any input it either answers or raises QualityInputError."""
from __future__ import annotations

import math

import cv2
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.refine.quality import QualityInputError, evaluate_batch, evaluate_reference
from tests.refine.test_quality_batch import assert_same

SETTINGS = settings(max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def silhouettes(draw):
    """A small mask from a few rectangles, ellipses and lines (or random pixels), as bool,
    0/1 or 0/255 uint8."""
    height, width = draw(st.integers(4, 48)), draw(st.integers(4, 48))
    mask = np.zeros((height, width), np.uint8)
    if draw(st.booleans()):
        for _ in range(draw(st.integers(1, 4))):
            x0, x1 = sorted(draw(st.integers(-5, width + 5)) for _ in range(2))
            y0, y1 = sorted(draw(st.integers(-5, height + 5)) for _ in range(2))
            kind = draw(st.sampled_from(["rect", "ellipse", "line"]))
            if kind == "rect":
                cv2.rectangle(mask, (x0, y0), (x1, y1), 1, -1)
            elif kind == "ellipse":
                box = (((x0 + x1) / 2, (y0 + y1) / 2), (x1 - x0 + 1, y1 - y0 + 1), draw(st.floats(0, 180)))
                cv2.ellipse(mask, box, 1, -1)
            else:
                cv2.line(mask, (x0, y0), (x1, y1), 1, draw(st.integers(1, 4)))
    else:
        seed = draw(st.integers(0, 2**32 - 1))
        mask = (np.random.default_rng(seed).random((height, width)) < draw(st.floats(0.05, 0.9))).astype(np.uint8)
    mask[draw(st.integers(0, height - 1)), draw(st.integers(0, width - 1))] = 1  # never empty
    form = draw(st.sampled_from(["bool", "01", "0255"]))
    return mask.astype(bool) if form == "bool" else mask * (255 if form == "0255" else 1)


@st.composite
def cases(draw):
    silhouette = draw(silhouettes())
    height, width = silhouette.shape
    count = draw(st.integers(0, 12))
    xs = draw(st.lists(st.floats(0, width - 1), min_size=count, max_size=count))
    ys = draw(st.lists(st.floats(0, height - 1), min_size=count, max_size=count))
    thetas = draw(st.lists(st.floats(-20, 20), min_size=count, max_size=count))
    poses = np.column_stack([xs, ys, thetas]) if count else np.zeros((0, 3))
    open_width = draw(st.floats(1.01, 90))
    finger_width = draw(st.floats(1, 30))
    n_lines = draw(st.integers(1, math.floor(finger_width)))
    return silhouette, poses, open_width, finger_width, n_lines


@SETTINGS
@given(cases())
def test_valid_input_always_answers_in_range_and_as_the_reference(case):
    silhouette, poses, r, w, n = case
    q = evaluate_batch(silhouette, poses, r, w, n)
    assert q.score.shape == (len(poses),) and q.features.shape == (len(poses), 4)
    assert np.all(np.isfinite(q.score)) and np.all((q.score >= 0) & (q.score <= 1))
    assert not np.any(q.collision & q.missing)
    scored = ~q.collision & ~q.missing
    assert np.all(q.score[~scored] == 0)
    assert np.all(np.isnan(q.features[~scored])) and np.all(np.isfinite(q.features[scored]))
    d_t, r_r, s_a, s_f = q.features[scored].T
    assert np.all((0 <= d_t) & (d_t <= 1))
    assert np.all((0 <= r_r) & (r_r <= 90)) and np.all((0 <= s_a) & (s_a <= 90))
    assert np.all((0 <= s_f) & (s_f <= w / 2 + 1e-9))
    assert np.all((q.feature_scores[scored] >= 0) & (q.feature_scores[scored] <= 1))
    assert np.all(q.contact[scored].any(axis=2))  # each scored side has a contact
    assert_same(q, evaluate_reference(silhouette, poses, r, w, n))


ANYTHING = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 5),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=3),
    st.lists(st.floats(allow_nan=True), max_size=4),
)


@st.composite
def maybe_bad_arrays(draw):
    shape = draw(st.lists(st.integers(0, 6), min_size=0, max_size=3))
    dtype = draw(st.sampled_from([np.uint8, np.bool_, np.float64, np.int32, np.complex64]))
    values = np.random.default_rng(draw(st.integers(0, 99))).random(shape) * draw(st.sampled_from([1, 2, 300]))
    return values.astype(dtype)


@SETTINGS
@given(
    silhouette=st.one_of(silhouettes(), maybe_bad_arrays(), ANYTHING),
    poses=st.one_of(maybe_bad_arrays(), ANYTHING, st.just(np.array([[1.0, 1.0, 0.0]]))),
    open_width=st.one_of(ANYTHING, st.floats(0, 100)),
    finger_width=st.one_of(ANYTHING, st.floats(0, 30)),
    n_lines=st.one_of(ANYTHING, st.integers(0, 30)),
)
def test_any_input_answers_or_raises_the_typed_error(silhouette, poses, open_width, finger_width, n_lines):
    try:
        q = evaluate_batch(silhouette, poses, open_width, finger_width, n_lines)
    except QualityInputError as exc:
        assert exc.field and str(exc)
    else:
        assert np.all((q.score >= 0) & (q.score <= 1))
