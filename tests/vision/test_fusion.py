"""Two-view fusion (sec. 4.3) on frames of the simulated world: the views land on the true surfaces
in the base frame, a second camera pose that is off by millimetres and a degree is aligned back
by ICP, and bad input gets FusionError. The parameters are the vision service's ``[fusion]`` settings."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from schemas import keys
from schemas.vision import SceneReply, SceneRequest
from services.common.client import call
from services.common.config import ConfigError, client_of, load_settings
from services.common.service import Service
from services.sim.world import SimWorld
from services.vision.fusion import (DEFAULT_FUSION, FusionError, FusionParams, ReferenceView, ViewCache, fuse_views, in_crop,
                                    on_reference_surface)
from services.vision.wiring import VisionConfig, build
from services.sim.evaluation import look_at
from services.sim.meshes import mesh_of_spec

SCENE = ["box_long", "mug", "bottle"]
MUG = 1                      # index of the selected object in SCENE
VIEW_EYES_M = [(0.25, -0.12, 0.45), (0.3, 0.2, 0.4)]   # two view poses about 45 deg apart round the mug


@pytest.fixture(scope="module")
def views():
    """Two views of the mug's scene: (frames, object masks, ground-truth mug surface, selected point)."""
    with SimWorld() as world:
        truth = world.reset(1, SCENE)
        center = truth[MUG].T_base_obj[:3, 3] + (0.0, 0.0, 0.05)     # a point the user clicked on the mug
        frames, masks = [], []
        for eye in VIEW_EYES_M:
            world.move_to(look_at(eye, center, world.T_gripper_cam), speed_mps=0.5)
            assert world.run_until_idle()
            (frame,), (ids,) = world.capture_with_ids(1)
            frames.append(frame)
            masks.append(ids == MUG + 1)
        mesh = mesh_of_spec(world.objects[MUG]).transform(truth[MUG].T_base_obj)
    surface = o3d.t.geometry.RaycastingScene()
    surface.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return frames, masks, surface, center


def distance_to(surface, points: np.ndarray) -> np.ndarray:
    return surface.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def perturbed(frame, dt_m=(0.006, -0.004, 0.005), rot_deg=(0.8, -1.0, 0.6)):
    """The frame with its camera pose off, as after a slightly wrong calibration (9 mm, 1.4 deg)."""
    D = np.eye(4)
    D[:3, :3] = Rotation.from_euler("xyz", rot_deg, degrees=True).as_matrix()
    D[:3, 3] = dt_m
    return replace(frame, T_base_cam=D @ frame.T_base_cam)


def test_two_views_land_on_the_true_surface(views):
    frames, masks, surface, center = views
    fused = fuse_views(frames, center, masks=masks)
    d = distance_to(surface, fused.object_points_base)
    assert np.median(d) < 0.001 and np.percentile(d, 95) < 0.003, (np.median(d), np.percentile(d, 95))
    # The views agree where they overlap; with exact poses ICP finds nothing to gain and changes nothing.
    second = fused.alignments[1]
    assert second.residual_after_m < 0.0015 and second.overlap > 0.5
    assert not second.applied
    np.testing.assert_array_equal(fused.T_base_cam[1], frames[1].T_base_cam)
    # Cropped round the selected point (the column of in_crop), voxelized, with colours and unit normals.
    assert in_crop(fused.points_base, center, replace(DEFAULT_FUSION, crop_radius_m=DEFAULT_FUSION.crop_radius_m + 1e-9)).all()
    assert len(fused.points_base) == len(fused.normals_base) == len(fused.colors_rgb) > 5000
    np.testing.assert_allclose(np.linalg.norm(fused.normals_base, axis=1), 1.0, atol=1e-6)
    # The second view adds object surface the first does not see.
    one = fuse_views(frames[:1], center, masks=masks[:1])
    # Each point has the colour of the pixel it was seen in (voxels average neighbouring pixels).
    T_cam_base = np.linalg.inv(frames[0].T_base_cam)
    p = one.points_base @ T_cam_base[:3, :3].T + T_cam_base[:3, 3]
    k = frames[0].intrinsics
    u = np.round(k.cx_px + k.fx_px * p[:, 0] / p[:, 2]).astype(int)
    v = np.round(k.cy_px + k.fy_px * p[:, 1] / p[:, 2]).astype(int)
    seen_colour = frames[0].color_rgb[v, u].astype(int)
    assert np.median(np.abs(one.colors_rgb.astype(int) - seen_colour)) <= 8
    assert len(fused.object_points_base) > 1.2 * len(one.object_points_base)
    # The support under the point, fitted on the first view: level, the mug above it, the table in it.
    support = fused.reference.support
    assert support is not None and support.normal[2] > 0.99
    assert np.percentile(support.height_m(fused.object_points_base), 5) > -0.002
    table = fused.points_base[np.abs(support.height_m(fused.points_base)) < 0.004]
    assert len(table) > 0.3 * len(fused.points_base)


def test_a_camera_pose_off_by_millimetres_is_aligned_back(views):
    frames, masks, surface, center = views
    off = [frames[0], perturbed(frames[1])]
    unaligned = fuse_views(off, center, masks=masks, align=False)
    aligned = fuse_views(off, center, masks=masks)
    before, after = unaligned.alignments[1], aligned.alignments[1]
    assert before.residual_after_m > 0.005                    # the views disagree by the pose error ...
    assert after.applied and after.residual_after_m < 0.0015    # ... and agree again after ICP
    d_before = distance_to(surface, unaligned.object_points_base)
    d_after = distance_to(surface, aligned.object_points_base)
    assert np.percentile(d_before, 95) > 0.008
    assert np.median(d_after) < 0.001 and np.percentile(d_after, 95) < 0.003, (np.median(d_after), np.percentile(d_after, 95))


def test_bad_input_gets_a_fusion_error(views):
    frames, masks, _, center = views
    with pytest.raises(FusionError, match="at least one frame"):
        fuse_views([], center)
    with pytest.raises(FusionError, match="no camera pose"):
        fuse_views([replace(frames[0], T_base_cam=None)], center)
    with pytest.raises(FusionError, match="depth points within"):
        fuse_views(frames, center + (0.0, 0.0, 1.0))             # a point in mid-air, far from any surface
    with pytest.raises(FusionError, match="3 finite numbers"):
        fuse_views(frames, (np.nan, 0.0, 0.0))
    with pytest.raises(FusionError, match="masks for"):
        fuse_views(frames, center, masks=masks[:1])
    with pytest.raises(FusionError, match="mask 0 is"):
        fuse_views(frames[:1], center, masks=[np.ones((4, 4), bool)])


def test_a_cached_view_gives_the_same_fusion(views):
    frames, masks, surface, center = views
    cache = ViewCache()
    fuse_views(frames[:1], center, cache=cache)                  # view 0 prepared alone
    fused = fuse_views(frames, center, masks=masks, cache=cache)
    assert cache.hits == 1
    plain = fuse_views(frames, center, masks=masks)
    np.testing.assert_array_equal(fused.points_base, plain.points_base)
    np.testing.assert_array_equal(fused.object_points_base, plain.object_points_base)
    # Another centre is another crop: no hit.
    fuse_views(frames, np.asarray(center) + 0.01, cache=cache)
    assert cache.hits == 1


def test_a_setting_reaches_the_services_fusion(views, router, session, tmp_path):
    """``fusion.crop_radius_m`` set on the command line crops what ``vision/scene`` returns."""
    frames, masks, _, _ = views
    config = load_settings(VisionConfig, None, ["fusion.crop_radius_m=0.05", f"object_db={tmp_path}"])
    assert config.fusion == replace(DEFAULT_FUSION, crop_radius_m=0.05)
    service = Service("vision", config, client_of(router))
    build(service)
    rows, cols = np.nonzero(masks[0])
    request = SceneRequest(views=[f.to_message() for f in frames], pixel_uv=(float(np.median(cols)), float(np.median(rows))),
                           mask=masks[0])
    with service:
        reply = call(session, keys.VISION_SCENE.key(config.robot), request, SceneReply, 60)
    across = np.linalg.norm(reply.scene.points_m[:, :2] - np.asarray(reply.point_base)[:2], axis=1)
    assert 0.04 < across.max() <= 0.05 + 1e-9                   # the default column's radius is 0.15 m
    assert len(reply.object.points_m) > 0
    assert reply.support is not None and reply.support.frame == "base" and reply.support.normal[2] > 0.99
    assert np.linalg.norm(reply.object.points_m[:, :2] - np.asarray(reply.point_base)[:2], axis=1).max() <= 0.05 + 1e-9


def test_bad_fusion_parameters_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="voxel_m must be a finite number > 0"):
        FusionParams(voxel_m=0.0)
    with pytest.raises(ValueError, match="align_distances_m must be distances > 0, widest first"):
        FusionParams(align_distances_m=(0.004, 0.02))
    with pytest.raises(ConfigError, match="fusion: voxel_m must be smaller than crop_radius_m"):
        load_settings(VisionConfig, None, ["fusion.crop_radius_m=0.002"])
    with pytest.raises(ConfigError, match="fusion.icp_iterations: Input should be a valid integer"):
        load_settings(VisionConfig, None, ["fusion.icp_iterations=2.5"])


def test_the_crop_window_holds_every_pixel_of_the_crop(views):
    """Only the pixels of the window are deprojected: none whose point lies in the crop column is outside it."""
    from services.vision.fusion import crop_window
    frames, _, _, center = views
    for frame in frames:
        valid = frame.depth_m > 0
        points = frame.points_base(valid)
        for c in (center, center + (0.1, -0.05, 0.0), center + (0.0, 0.0, 0.25)):
            window = crop_window(frame, c)
            inside = in_crop(points, c)
            assert inside.any() and not (inside & ~window[valid]).any()
        for c in (center, center + (0.1, -0.05, 0.0)):
            # A window, not the image (these views look 45 deg down: the column's foot, 0.37 m under
            # the click, images far across the frame; what the crop then keeps is in_crop's).
            assert crop_window(frame, c).mean() < 0.97
    behind = frames[0].T_base_cam[:3, 3] - 0.05 * frames[0].T_base_cam[:3, 2]   # the column reaches behind the camera
    assert crop_window(frames[0], behind).all()


def test_the_second_view_adds_only_what_the_first_did_not_see(views):
    """Step 5: the second view's points on surfaces the first holds are left out (most of its table),
    and nothing it saw is lost: each point of it, processed alone, has a fused point within
    ``same_surface_m`` whose normal agrees."""
    frames, _, _, center = views
    fused = fuse_views(frames, center)
    assert 0.05 < fused.alignments[1].added < 0.8, fused.alignments[1].added
    alone = fuse_views(frames[1:], center)
    d, i = cKDTree(fused.points_base).query(alone.points_base, k=8, distance_upper_bound=DEFAULT_FUSION.same_surface_m)
    near = np.isfinite(d)
    normals = fused.normals_base[np.minimum(i, len(fused.points_base) - 1)]
    agree = near & (np.einsum("ijk,ik->ij", normals, alone.normals_base) > 0.5)
    assert agree.any(axis=1).mean() > 0.99, agree.any(axis=1).mean()


def test_the_same_view_twice_adds_almost_nothing(views):
    frames, _, _, center = views
    twice = fuse_views([frames[0], replace(frames[0], frame_id="the same pixels again")], center)
    once = fuse_views(frames[:1], center)
    assert twice.alignments[1].added < 0.05
    assert len(once.points_base) <= len(twice.points_base) < 1.05 * len(once.points_base)
    assert len(twice.normals_base) == len(twice.points_base)
    np.testing.assert_allclose(np.linalg.norm(twice.normals_base, axis=1), 1.0, atol=1e-6)


def test_a_thin_wall_seen_from_its_other_side_is_new():
    """The two sides of a 3 mm wall lie within ``same_surface_m`` of each other; the side facing
    away from the first camera is still what the second view adds."""
    ys, zs = np.meshgrid(np.arange(-0.03, 0.03, 0.002), np.arange(0.0, 0.06, 0.002))
    side = np.column_stack([np.zeros(ys.size), ys.ravel(), zs.ravel()])
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(side))
    cloud.normals = o3d.utility.Vector3dVector(np.tile([1.0, 0.0, 0.0], (len(side), 1)))  # towards camera 0 at +x
    reference = ReferenceView(cloud, np.zeros(3), DEFAULT_FUSION)
    other_side = side - (0.003, 0.0, 0.0)
    assert not on_reference_surface(reference, other_side, np.array([-0.4, 0.0, 0.03]), DEFAULT_FUSION).any()
    same_side = side + (0.001, 0.001, 0.0)                 # the first view's side, resampled
    assert on_reference_surface(reference, same_side, np.array([0.4, 0.1, 0.03]), DEFAULT_FUSION).all()
