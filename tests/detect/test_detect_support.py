"""The detector measures heights from the plane under the clicked object, the one vision's
segmentation fits at the same click (services.core.support.fit_support_under_click), in a frame with
a larger floor, a lower bench, a robot-like base and a shelf around a small table."""
from __future__ import annotations

import pytest

from services.core.support import up_in_camera
from services.detect.antipodal import AntipodalDetector, NoGraspReason
from services.vision.segmentation import geometry as g
from tests.vision.structure_scene import BOX_HEIGHT_M, structure_frame


@pytest.mark.parametrize("with_pose", [True, False], ids=["pose", "no_pose"])
def test_the_box_height_is_measured_over_the_table_under_it(with_pose):
    s = structure_frame(with_pose=with_pose)
    detection = AntipodalDetector().detect_report(s.frame, s.box_top_uv)
    assert detection.reason == NoGraspReason.NONE and detection.grasps
    assert detection.object_height_m == pytest.approx(BOX_HEIGHT_M, abs=0.01)
    up = up_in_camera(s.T_base_cam)
    assert detection.support.normal @ up > 0.999
    # The plane vision's segmentation fits at the same click (its own inlier band: a few mm apart).
    f = s.frame
    vision = g.analyze_depth(f.depth_m, f.intrinsics.matrix(), f.T_base_cam, click_uv=s.box_top_uv, edges=False).plane
    assert vision.normal @ detection.support.normal > 0.999
    assert vision.offset_m == pytest.approx(detection.support.offset_m, abs=0.005)
