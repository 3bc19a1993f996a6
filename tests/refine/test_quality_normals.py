"""Contact normals from the 7 x 7 weighted window, eqs. (3.8)-(3.13)."""
from __future__ import annotations

import numpy as np
import pytest

from services.refine.quality import evaluate_batch, normals
from services.refine.quality.params import NORMAL_WINDOW_WEIGHTS
from tests.refine import quality_shapes as shapes


@pytest.mark.parametrize("radius", [20, 40, 80])
def test_disk_contact_normals_point_radially(radius):
    rng = np.random.default_rng(radius)
    count = 400
    x0, y0 = shapes.CENTRE
    centres = np.array([x0, y0]) + rng.uniform(-radius / 2, radius / 2, (count, 2))
    poses = np.column_stack([centres, rng.uniform(-np.pi, np.pi, count)])
    q = evaluate_batch(shapes.disk(radius), poses, 2.5 * radius, 20, 10)
    contact = q.contact
    assert contact.sum() > 1000
    pixel = np.rint(q.grasp_point_px[contact])
    radial = (pixel - shapes.CENTRE) / np.linalg.norm(pixel - shapes.CENTRE, axis=1, keepdims=True)
    error_deg = np.degrees(np.arccos(np.clip(np.sum(radial * q.normal[contact], axis=1), -1, 1)))
    # A rasterized circle's staircase bends the window normal by up to ~7 degrees at a step.
    assert np.median(error_deg) < 3 and np.percentile(error_deg, 95) < 6.5 and error_deg.max() < 8
    assert np.allclose(np.linalg.norm(q.normal[contact], axis=1), 1)


def test_straight_edges_have_exact_normals():
    rect = shapes.rectangle(30, 50)
    x0, y0 = shapes.CENTRE
    sum_x, sum_y = normals.window_sum_maps(rect)
    nx, ny = normals.unit_normals(sum_x.astype(float), sum_y.astype(float), np.nan, np.nan)
    assert (nx[y0, x0 - 30], ny[y0, x0 - 30]) == (-1, 0)  # left face, far from corners
    assert (nx[y0, x0 + 30], ny[y0, x0 + 30]) == (1, 0)
    assert (nx[y0 - 50, x0], ny[y0 - 50, x0]) == (0, -1)  # top face: image -y


def test_window_maps_equal_the_spelled_out_window():
    mask = shapes.blobs(2)
    sum_x, sum_y = normals.window_sum_maps(mask)
    rows, cols = np.nonzero(mask)
    rng = np.random.default_rng(0)
    for k in rng.choice(len(rows), 300, replace=False):
        assert normals.window_sum(mask, cols[k], rows[k]) == (sum_x[rows[k], cols[k]], sum_y[rows[k], cols[k]])
    # at the image border: pixels beyond it are background in both
    for row, col in [(0, 0), (mask.shape[0] - 1, 5), (3, mask.shape[1] - 1)]:
        assert normals.window_sum(mask, col, row) == (sum_x[row, col], sum_y[row, col])


def test_window_weights_are_those_of_eq_3_13():
    assert NORMAL_WINDOW_WEIGHTS.shape == (7, 7)
    assert np.array_equal(NORMAL_WINDOW_WEIGHTS, NORMAL_WINDOW_WEIGHTS.T)
    assert NORMAL_WINDOW_WEIGHTS[0, :4].tolist() == [0, 0.314, 0.813, 1]
    assert normals.WINDOW_X0[0].tolist() == [-3, -2, -1, 0, 1, 2, 3]
    assert normals.WINDOW_Y0[:, 0].tolist() == [-3, -2, -1, 0, 1, 2, 3]


def test_symmetric_window_takes_the_fallback():
    line = shapes.blank()
    line[:, 100] = 1  # a one-pixel line: left and right neighbours balance
    sum_x, sum_y = normals.window_sum(line, 100, 50)
    assert (sum_x, sum_y) == (0, 0)
    assert normals.unit_normals(sum_x, sum_y, -1.0, 0.0) == (-1.0, 0.0)
    # r = 64: d_step 8, and the line (point j = 32) is a coarse point seen from both ends.
    q = evaluate_batch(line, np.array([[100.0, 50.0, 0.0]]), 64, 10, 5)
    assert q.contact[0].all()
    assert np.all(q.contact_angle_deg[0] == 0)
    assert np.allclose(q.normal[0, 0], [-1, 0]) and np.allclose(q.normal[0, 1], [1, 0])  # facing each finger
