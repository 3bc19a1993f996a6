"""The strongest check of the detector: its best grasp, run through the sec. 8.3 trial in the simulated world."""
from __future__ import annotations

import pytest

from services.detect.antipodal import AntipodalDetector
from services.detect.filtering import filter_grasps
from services.sim.trial import run_trial
from services.sim.world import SimWorld
from tests.detect.detect_scenes import capture, click_center, click_nearest


@pytest.fixture(scope="module")
def world():
    with SimWorld() as w:
        yield w


@pytest.mark.parametrize("name, seed, click", [("box_long", 0, click_center), ("box_long", 3, click_center),
                                               ("bottle", 1, click_center), ("bottle", 2, click_center),
                                               ("cup", 1, click_nearest)])
def test_the_best_detected_grasp_lifts_the_object(world, name, seed, click):
    _, frame, ids = capture(world, seed, [name])
    grasps = AntipodalDetector().detect(frame, click(frame, ids, 1))
    best = filter_grasps(grasps, frame.T_base_cam).best
    assert best, f"no grasp for a {name}"
    world.reset(seed, [name], placement="center")        # the same scene, untouched
    result = run_trial(world, best[0].T_frame_gripper, best[0].width_m)
    assert not result.collision, f"{name}: the {best[0].category} grasp hit something"
    assert result.success and result.observed_success, (
        f"{name}: the {best[0].category} grasp (score {best[0].score:.2f}) did not hold the object "
        f"(slip {result.slip_m * 1e3:.1f} mm, turn {result.turn_rad:.2f} rad)")
    assert result.translation_m < 0.01                  # closing barely pushed it (ch. 3's movement)
