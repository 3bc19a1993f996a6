"""The stage pictures and the command line of the refinement."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from services.refine.refinement import refine_grasp
from services.refine.refinement.__main__ import main
from services.refine.refinement.draw import draw_stages, write_stages
from tests.refine.refinement_scenes import box_top_down

STAGE_IMAGES = {"direction", "coarse", "depth", "finetune", "final"}


@pytest.fixture(scope="module")
def refined():
    case = box_top_down(yaw_deg=12, grasp_xy=(0.51, 0.006), tips_below_top_m=0.01)
    return case, refine_grasp(case.T, case.obj, case.scene)


def test_every_stage_gets_a_colour_picture_with_both_grippers(refined):
    case, result = refined
    images = draw_stages(result, case.obj, case.scene)
    assert set(images) == STAGE_IMAGES
    for name, img in images.items():
        assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3, name
        red = (img[..., 2] > 200) & (img[..., 1] < 100) & (img[..., 0] < 100)
        green = (img[..., 1] > 180) & (img[..., 2] < 120)
        assert red.any() and green.any(), f"{name}: the gripper before (red) and after (green)"


def test_pictures_are_written_as_png(refined, tmp_path):
    case, result = refined
    paths = write_stages(result, case.obj, case.scene, tmp_path)
    assert {p.stem for p in paths} == STAGE_IMAGES
    for p in paths:
        assert cv2.imread(str(p)) is not None


def test_a_far_pose_still_draws(refined):
    case, _ = refined
    result = refine_grasp(case.T, case.obj + (0.0, 0.5, 0.0), case.scene)
    assert set(draw_stages(result, case.obj + (0.0, 0.5, 0.0), case.scene)) == STAGE_IMAGES


def test_the_cli_refines_a_npy_cloud_with_a_given_grasp(refined, tmp_path):
    case, _ = refined
    np.save(tmp_path / "object.npy", case.obj)
    np.save(tmp_path / "scene.npy", case.scene)
    from scipy.spatial.transform import Rotation

    grasp = [*case.T[:3, 3], *Rotation.from_matrix(case.T[:3, :3]).as_quat()]
    out = tmp_path / "out"
    rc = main([str(tmp_path / "object.npy"), "--scene", str(tmp_path / "scene.npy"),
               "--grasp", *map(str, grasp), "--out", str(out)])
    assert rc == 0
    doc = json.loads((out / "result.json").read_text())
    np.testing.assert_allclose(doc["stage_poses"]["initial"], case.T, atol=1e-9)
    assert {p.stem for p in out.glob("*.png")} == STAGE_IMAGES


def test_the_cli_reads_ply_and_defaults_to_a_top_down_grasp(refined, tmp_path):
    import open3d as o3d

    case, _ = refined
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(case.obj))
    assert o3d.io.write_point_cloud(str(tmp_path / "object.ply"), cloud)
    rc = main([str(tmp_path / "object.ply"), "--out", str(tmp_path / "out")])
    assert rc == 0
    doc = json.loads((tmp_path / "out" / "result.json").read_text())
    assert np.allclose(np.array(doc["stage_poses"]["initial"])[:3, 2], (0, 0, -1))


def test_the_cli_demo_and_its_errors(tmp_path, capsys):
    assert main(["--demo", "--out", str(tmp_path / "demo")]) == 0
    assert (tmp_path / "demo" / "result.json").exists()
    np.save(tmp_path / "bad.npy", np.zeros((3, 2)))
    assert main([str(tmp_path / "bad.npy"), "--out", str(tmp_path / "x")]) == 2
    assert "object_points_base" in capsys.readouterr().err
    (tmp_path / "cloud.xyz").write_text("0 0 0\n")
    assert main([str(tmp_path / "cloud.xyz"), "--out", str(tmp_path / "x")]) == 2
