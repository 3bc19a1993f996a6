"""The ``refine/grasp`` query over a real router: a refined grasp with its stages, or a typed error."""
from __future__ import annotations

from contextlib import contextmanager

import numpy as np
import pytest

from schemas import keys
from schemas.errors import ErrorCode, RemoteError
from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Plane, Pose
from schemas.grasp import Grasp
from schemas.quality import QualityReply, QualityRequest, RefineReply, RefineRequest
from schemas.sensing import PointCloud
from services.common.client import call
from services.common.config import client_of, load_settings
from services.common.service import Service
from services.common.watch import ServiceWatch
from services.core.gripper import GRIPPER as G
from services.refine.wiring import RefineConfig, build
from services.refine.refinement import synthetic

KEY = keys.REFINE_GRASP.key("demo")


@contextmanager
def refine_with(router: str, session, *overrides: str):
    """A refine service built from ``--set`` overrides, started and seen by ``session`` (its token,
    declared last, has come through the router, so its queryables have too)."""
    service = Service("refine", load_settings(RefineConfig, None, list(overrides)), client_of(router))
    build(service)
    with service:
        watch = ServiceWatch(session, "demo")
        try:
            assert not watch.wait_for({"refine"}, 10.0), "refine never came alive"
        finally:
            watch.close()
        yield service


def clouds():
    obj, scene = synthetic.box_on_table(seed=3, size_m=(0.06, 0.05, 0.05))
    return PointCloud(frame=FRAME_BASE, points_m=obj), PointCloud(frame=FRAME_BASE, points_m=scene)


def test_an_off_centre_shallow_grasp_is_refined(refine, session):
    obj, scene = clouds()
    T = synthetic.top_down((0.515, 0.0, 0.05 + 0.03))  # off centre along x and too shallow
    initial = Grasp(pose=Pose.from_matrix(T, FRAME_BASE, FRAME_GRIPPER), width_m=0.085, score=0.5, category="top")
    reply = call(session, KEY, RefineRequest(grasp=initial, object=obj, scene=scene), RefineReply, 30)
    assert [s.stage for s in reply.stages] == ["initial", "direction", "coarse", "depth", "finetune", "final"]
    refined = np.array(reply.refined.pose.position_m)
    assert abs(refined[0] - 0.5) < abs(0.515 - 0.5)  # moved towards the centre
    assert refined[2] < 0.08  # deeper
    assert reply.quality_after is not None and reply.quality_after.score >= 0.9
    assert len(reply.boxes_refined) == 4 and reply.boxes_refined[0].corners_base.shape == (8, 3)


def test_no_grasp_refines_the_default_top_down_one(refine, session):
    obj, scene = clouds()
    reply = call(session, KEY, RefineRequest(object=obj, scene=scene), RefineReply, 30)
    approach = reply.refined.pose.matrix()[:3, 2]
    assert approach[2] < -0.9  # top-down
    assert reply.initial.category == "top-down (default)"


def test_a_fragment_of_an_object_is_answered_with_the_initial_grasp_and_the_reason(refine, session):
    """Issue 13, defect 5: too little object data is no reason to move a grasp; the reply says why."""
    obj, scene = clouds()
    fragment = PointCloud(frame=FRAME_BASE, points_m=obj.points_m[::40][:54])
    T = synthetic.top_down((0.505, 0.0, 0.05 - 0.02 + G.fingertip_z_m))
    initial = Grasp(pose=Pose.from_matrix(T, FRAME_BASE, FRAME_GRIPPER), width_m=0.085, score=0.5, category="top")
    reply = call(session, KEY, RefineRequest(grasp=initial, object=fragment, scene=scene), RefineReply, 30)
    assert reply.kept_initial == "too_few_object_points"
    np.testing.assert_allclose(reply.refined.pose.matrix(), T, atol=1e-6)
    whole = call(session, KEY, RefineRequest(grasp=initial, object=obj, scene=scene), RefineReply, 30)
    assert whole.kept_initial is None


def test_bad_clouds_get_bad_request(refine, session):
    obj, scene = clouds()
    with pytest.raises(RemoteError) as err:
        call(session, KEY, RefineRequest(object=PointCloud(frame=FRAME_BASE, points_m=np.zeros((3, 3))), scene=scene),
             RefineReply, 30)
    assert err.value.code == ErrorCode.BAD_REQUEST
    with pytest.raises(RemoteError) as err:
        call(session, KEY, RefineRequest(object=PointCloud(frame="camera_optical", points_m=obj.points_m)), RefineReply, 30)
    assert err.value.code == ErrorCode.BAD_REQUEST and "base" in err.value.message


def test_the_quality_settings_reach_the_query(router, session):
    """A service started with ``--set refinement.quality.min_score_weight=0.5`` scores with it."""
    silhouette = np.zeros((240, 320), np.uint8)
    silhouette[100:140, 140:180] = 1
    request = QualityRequest(silhouette=silhouette, poses_px=np.array([[165.0, 120.0, 0.3]]), open_width_px=120,
                             finger_width_px=20, n_lines=10)
    scores = {}
    for weight in (0.9, 0.5):
        with refine_with(router, session, f"refinement.quality.min_score_weight={weight}"):
            reply = call(session, keys.QUALITY.key("demo"), request, QualityReply, 30)
        features = reply.feature_scores[0]
        expected = weight * features.min() + (1 - weight) * (features.sum() - features.min()) / 3
        assert reply.score[0] == pytest.approx(expected)
        scores[weight] = float(reply.score[0])
    assert scores[0.9] != pytest.approx(scores[0.5])


def test_the_arm_setting_sets_the_approach_the_collision_check_sweeps(router, session):
    """With the arm's pre-grasp distance (deploy/arm.toml) the refine service counts what the
    gripper passes on its straight approach, as the detector does; with 0 only the final pose."""
    obj, scene = clouds()
    T = synthetic.top_down((0.5, 0.0, 0.05 - 0.02 + G.fingertip_z_m))
    # A neighbour's overhang 4-7 cm behind the palm, over the fingers' paths at either roll (beside
    # the housing): inside the boxes swept back along the approach, not inside them at the pose.
    out, across, z = np.meshgrid(G.stroke_m / 2 + np.linspace(0.0035, G.finger_thickness_m - 0.002, 4),
                                 np.linspace(-0.01, 0.01, 5), -G.palm_z_m - np.linspace(0.04, 0.07, 4))
    ledge = np.column_stack([out.ravel(), across.ravel(), z.ravel()])
    behind_G = np.concatenate([ledge * (sx, 1.0, 1.0) for sx in (1.0, -1.0)])
    behind_G = np.concatenate([behind_G, behind_G[:, [1, 0, 2]]])
    overhang = (behind_G @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
    scene = PointCloud(frame=FRAME_BASE, points_m=np.concatenate([scene.points_m, overhang]))
    initial = Grasp(pose=Pose.from_matrix(T, FRAME_BASE, FRAME_GRIPPER), width_m=0.085, score=0.5, category="top")
    counts = {}
    for distance in (0.1, 0.0):
        with refine_with(router, session, f"arm.pregrasp_distance_m={distance}"):
            reply = call(session, KEY, RefineRequest(grasp=initial, object=obj, scene=scene), RefineReply, 30)
        counts[distance] = (reply.collision_points, "collision" in reply.warnings)
    assert counts[0.0] == (0, False)
    assert counts[0.1][0] > 0 and counts[0.1][1]


def test_a_given_support_plane_is_the_one_the_refinement_uses(refine, session):
    """``RefineRequest.support`` (the vision service's plane, fitted while the arm moved) stands for
    the fit: the table at z = 0 gives the pose the refinement's own fit gives; a plane 2 cm up the
    box holds the fingertips above it; one above the object, tilted like a box side, or in another
    frame, is refused."""
    obj, scene = clouds()
    T = synthetic.top_down((0.505, 0.0, 0.05 + 0.03))
    initial = Grasp(pose=Pose.from_matrix(T, FRAME_BASE, FRAME_GRIPPER), width_m=0.085, score=0.5, category="top")

    def refined(support):
        request = RefineRequest(grasp=initial, object=obj, scene=scene, support=support)
        return call(session, KEY, request, RefineReply, 30).refined.pose.matrix()

    fitted = refined(None)
    np.testing.assert_allclose(refined(Plane(frame=FRAME_BASE, normal=(0, 0, 1), offset_m=0.0)), fitted, atol=1e-3)
    raised = refined(Plane(frame=FRAME_BASE, normal=(0, 0, 1), offset_m=-0.02))
    assert raised[2, 3] > fitted[2, 3] + 0.01
    for bad, field in ((Plane(frame=FRAME_BASE, normal=(0, 0, 1), offset_m=-0.2), "support"),
                       (Plane(frame=FRAME_BASE, normal=(0, 0.6, 0.8), offset_m=0.0), "support"),   # 37 deg: a box side
                       (Plane(frame="camera_optical", normal=(0, 0, 1), offset_m=0.0), "support.frame")):
        with pytest.raises(RemoteError) as err:
            refined(bad)
        assert err.value.code == ErrorCode.BAD_REQUEST and err.value.reply.detail.get("field") == field, err.value
