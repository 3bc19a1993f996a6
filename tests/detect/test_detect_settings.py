"""The detect service builds its detector and Algorithm 5.1's filter from its settings when it
starts (``[detector]``, ``[filter]``), not at import with defaults."""
from __future__ import annotations

import pytest

from schemas.vision import DetectRequest
from services.common.config import load_settings
from services.detect.wiring import Detect, DetectConfig
from services.sim.world import SimWorld
from tests.detect.detect_scenes import capture, click_center


@pytest.fixture(scope="module")
def request_box():
    with SimWorld() as world:
        _, frame, ids = capture(world, 3, ["box_long"])
        return DetectRequest(frame=frame.to_message(), pixel_uv=click_center(frame, ids, 1))


def detect_with(*overrides: str) -> Detect:
    return Detect.from_config(load_settings(DetectConfig, None, list(overrides)))


def test_the_detector_and_the_filter_come_from_the_settings(request_box):
    default = detect_with().grasps(request_box)
    assert default.grasps and default.candidates > 1
    assert detect_with("detector.max_grasps=1").grasps(request_box).candidates == 1
    strict = detect_with("filter.min_score=1.0").grasps(request_box)
    assert strict.grasps == [] and strict.reason == "no grasp passed the filters"


def test_a_per_category_workspace_keeps_that_category_out(request_box):
    default = detect_with().grasps(request_box)
    category = default.grasps[0].category
    nowhere = f'filter.per_category={{"{category}": {{"lo_m": [2.0, -1.0, -1.0], "hi_m": [2.1, 1.0, 1.0]}}}}'
    limited = detect_with(nowhere).grasps(request_box)
    assert category not in {g.category for g in limited.grasps}
    assert {g.category for g in limited.grasps} == {g.category for g in default.grasps} - {category}
