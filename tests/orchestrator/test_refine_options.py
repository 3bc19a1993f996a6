"""The workflow refines the next grasp option when the refinement doubts the first one
(services/orchestrator/workflow.refine_options), on inputs recorded from the simulated world.

``data/box_small_low_side_grasp.npz``: the fused object and scene clouds (B, float32; the scene
within 0.15 m of the object) and the detector's grasps of the workflow test's scene (box_small and
mug, seed 4), recorded with experiments.hitl's Pipeline with both view poses jittered by
N(0, 2 mm) and N(0, 0.5 deg) (numpy seed 0, the fifth jittered scan), as the simulated arm
settles a little differently each time. Its third option is a low side grasp of the small box:
refined, it scores 0 (shallow_grasp, no_silhouette) and, executed, closed on nothing; in the
failing picks (CI, and 1 of 12 picks of that scene) the detector ranked such a grasp first.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Pose
from schemas.grasp import Grasp
from schemas.quality import RefineReply, RefineRequest
from schemas.sensing import PointCloud
from services.orchestrator.workflow import REFINED_OPTIONS_MAX, options_message, refine_options
from services.refine import wiring as refine_wiring

DATA = Path(__file__).parent / "data" / "box_small_low_side_grasp.npz"
LOW_SIDE = 2   # the doubtful option's index in the recording


@pytest.fixture(scope="module")
def recorded():
    data = np.load(DATA)
    grasps = [Grasp(pose=Pose.from_matrix(T, FRAME_BASE, FRAME_GRIPPER), width_m=float(w), score=float(s), category=str(c))
              for T, w, s, c in zip(data["grasps_T"], data["widths_m"], data["scores"], data["categories"])]
    obj = PointCloud(frame=FRAME_BASE, points_m=data["object_m"])
    scene = PointCloud(frame=FRAME_BASE, points_m=data["scene_m"])
    config = refine_wiring.RefineConfig()
    calls: list[Grasp] = []

    def refine(grasp: Grasp) -> RefineReply:
        calls.append(grasp)
        return refine_wiring.grasp(RefineRequest(grasp=grasp, object=obj, scene=scene), config.refinement,
                                   config.arm.pregrasp_distance_m)

    return grasps, refine, calls


def test_a_doubtful_first_option_is_passed_over_for_the_next_one(recorded):
    grasps, refine, calls = recorded
    calls.clear()
    options = [grasps[LOW_SIDE]] + [g for i, g in enumerate(grasps) if i != LOW_SIDE]   # ranked first, as it was
    chosen, tried = refine_options(options, refine)
    assert len(tried) == 2 and calls == options[:2], "refinement stops at the first option without a warning"
    first = tried[0]
    assert {"shallow_grasp", "no_silhouette"} <= set(first.warnings) and first.refined.score == 0.0, \
        f"the recording no longer shows the doubtful refinement: {first.warnings}, {first.refined.score}"
    assert chosen == 1 and not tried[1].warnings and tried[1].refined.score > 0.9
    message = options_message(chosen, tried)
    assert message.startswith("option 2 of 2 refined: score") and "option 1: shallow_grasp, no_silhouette" in message


def test_a_confident_first_option_costs_one_refinement(recorded):
    grasps, refine, calls = recorded
    calls.clear()
    chosen, tried = refine_options(grasps, refine)
    assert chosen == 0 and len(tried) == 1 and not tried[0].warnings
    assert options_message(chosen, tried) == f"score {tried[0].refined.score:.2f}"   # as before options


def test_when_every_option_is_doubtful_the_best_score_is_taken_after_at_most_the_limit(recorded):
    grasps, refine, calls = recorded
    calls.clear()
    doubtful = [grasps[LOW_SIDE]] * (REFINED_OPTIONS_MAX + 2)
    chosen, tried = refine_options(doubtful, refine)
    assert len(tried) == REFINED_OPTIONS_MAX == len(calls)
    assert chosen == 0          # all score 0: the earliest
    with pytest.raises(ValueError):
        refine_options([], refine)
