"""Object silhouette extraction, sec. 6.4.1: Algorithm 6.1, the mask route and the skeleton."""
from __future__ import annotations

import numpy as np

from services.refine.refinement import synthetic as S
from services.refine.refinement.params import SILHOUETTE_PIXEL_M
from services.refine.refinement.silhouette import (
    CameraMask,
    Silhouette,
    fill_point_image,
    from_cloud,
    from_mask,
    image_shape,
    skeleton_points,
)

from tests.refine.refinement_scenes import G, box_top_down


def test_algorithm_6_1_fills_a_sparse_disk_and_drops_an_outlier():
    grid = np.stack(np.meshgrid(np.arange(-30, 31, 3), np.arange(-30, 31, 3)), -1).reshape(-1, 2)
    disk = grid[np.hypot(*grid.T) <= 30] + 60
    points = np.vstack([disk, [[110, 110]]])
    out = fill_point_image(points, (121, 121), radius_px=7.0)
    yy, xx = np.mgrid[:121, :121]
    r = np.hypot(xx - 60, yy - 60)
    assert out[r <= 27].all()  # solid: the gaps between the points are filled
    assert not out[r >= 33].any()  # nothing grows beyond the points
    assert out[110, 110] == 0  # the outlier (no neighbours) is left out


def test_points_with_at_most_five_neighbours_are_outliers():
    line = np.column_stack([np.arange(10, 40, 5), np.full(6, 20)])  # 6 points: 5 neighbours each at most
    assert not fill_point_image(line, (50, 50), radius_px=40.0).any()
    line7 = np.column_stack([np.arange(10, 45, 5), np.full(7, 20)])
    assert fill_point_image(line7, (50, 50), radius_px=40.0)[20, 10:41].all()


def test_the_cloud_silhouette_of_a_box_is_its_top_face():
    case = box_top_down(size=(0.06, 0.04, 0.05), tips_below_top_m=0.03)
    sil = from_cloud(case.T, case.obj)
    assert sil.source == "cloud" and sil.mask.shape == image_shape()
    rows, cols = np.nonzero(sil.mask)
    centre = sil.to_G(np.array([cols.mean(), rows.mean()]))
    np.testing.assert_allclose(centre, (0.0, 0.0), atol=0.002)
    # The hulls reach the outermost noisy points: up to about 4 sigma (3 mm) beyond each face.
    for extent_px, size_m in ((np.ptp(cols) + 1, 0.06), (np.ptp(rows) + 1, 0.04)):  # G x = base x
        assert size_m <= extent_px * SILHOUETTE_PIXEL_M <= size_m + 2 * 4 * S.NOISE_M + SILHOUETTE_PIXEL_M
    inner = sil.to_px(np.array([[-0.028, -0.018], [0.028, 0.018]])).astype(int)
    assert sil.mask[inner[0, 1]:inner[1, 1], inner[0, 0]:inner[1, 0]].all()  # solid inside


def test_no_points_in_the_silhouette_roi_give_none():
    case = box_top_down(tips_below_top_m=-0.05)
    assert from_cloud(case.T, case.obj) is None


def test_a_camera_mask_lands_where_the_cloud_silhouette_is():
    inside = S.rectangle_footprint((0.52, 0.01), (0.06, 0.03), np.radians(25))
    obj, _ = S.flat_on_table(inside, 0.01)
    cam = S.top_down_camera((0.45, 0.05, 0.4))
    mask = S.camera_mask(inside, 0.01, cam)
    T = S.top_down((0.5, 0.0, 0.01 - 0.005 + G.fingertip_z_m), closing_xy=(1.0, 1.0))
    from_image = from_mask(T, CameraMask(mask, S.D435_K, cam), plane_z_m=G.fingertip_z_m - 0.005)
    from_points = from_cloud(T, obj)
    iou = (from_image.mask & from_points.mask).sum() / (from_image.mask | from_points.mask).sum()
    assert from_image.source == "mask"
    assert iou > 0.9


def test_a_plane_behind_the_camera_gives_none():
    cam = S.top_down_camera((0.5, 0.0, 0.4))
    mask = np.ones((480, 640), bool)
    T = S.top_down((0.5, 0.0, 0.6))  # the grasp plane above the camera
    assert from_mask(T, CameraMask(mask, S.D435_K, cam), plane_z_m=0.0) is None


def test_the_skeleton_of_a_bar_is_its_centre_line():
    mask = np.zeros(image_shape(), bool)
    mask[100:120, 40:200] = True
    sil = Silhouette(mask, np.eye(4), SILHOUETTE_PIXEL_M, "mask")
    skeleton = skeleton_points(sil)
    middle = skeleton[(skeleton[:, 0] > 60) & (skeleton[:, 0] < 180)]
    assert len(middle) > 100
    np.testing.assert_allclose(middle[:, 1], 109.5, atol=1.0)
