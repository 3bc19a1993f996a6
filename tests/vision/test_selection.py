"""Sec. 4.2's filters and voting: the graspable-object list, the user's pixel, 5-frame batch voting."""
from __future__ import annotations

import numpy as np
import pytest

from services.vision.segmentation import Instance
from services.sim.evaluation import click_points
from services.vision.selection import (BASE_VOTES, UNKNOWN, USER_POINT_RADIUS_PX, VOTING_FRAMES, filter_graspable,
                                       select_and_vote, select_at_pixel, vote)
from tests.vision import segmentation_scenes as scenes

H, W = 100, 160


def _blob(u0, v0, u1, v1, name="cup", confidence=0.8) -> Instance:
    mask = np.zeros((H, W), bool)
    mask[v0:v1, u0:u1] = True
    return Instance.from_mask(mask, name, confidence)


def test_the_dissertations_voting_example():
    # Sec. 4.2: sports ball 87 %, 73 %, apple 65 %, nothing, sports ball 60 % -> "sports ball with 220/500 votes".
    ball = [_blob(10, 10, 30, 30, "sports ball", c) for c in (0.87, 0.73, 0.60)]
    result = vote([ball[0], ball[1], _blob(10, 10, 30, 30, "apple", 0.65), None, ball[2]])
    assert result.class_name == "sports ball"
    assert result.votes == pytest.approx({"sports ball": 220.0, "apple": 65.0, UNKNOWN: 100.0})
    assert result.total_votes == 500.0 and result.share == pytest.approx(0.44)
    assert result.found and result.frame_index == 0 and result.instance is ball[0]   # the most confident frame
    assert result.mask is ball[0].mask
    assert VOTING_FRAMES == 5 and BASE_VOTES == 100


def test_empty_frames_vote_unknown_and_unknown_can_win():
    result = vote([None, None, _blob(0, 0, 5, 5, "cup", 0.9), None, None])
    assert result.class_name == UNKNOWN and not result.found
    assert result.votes == pytest.approx({UNKNOWN: 400.0, "cup": 90.0})
    assert result.mask is None and result.frame_index is None
    with pytest.raises(ValueError):
        vote([])


def test_a_tie_goes_to_the_class_voted_first():
    a, b = _blob(0, 0, 5, 5, "cup", 0.5), _blob(0, 0, 5, 5, "bowl", 0.5)
    assert vote([a, b]).class_name == "cup"
    assert vote([b, a]).class_name == "bowl"


def test_the_graspable_list_filters_by_class():
    items = [_blob(0, 0, 5, 5, "cup"), _blob(10, 10, 20, 20, "dining table"), _blob(30, 30, 40, 40, "ball")]
    assert [i.class_name for i in filter_graspable(items, ["cup", "ball"])] == ["cup", "ball"]
    assert filter_graspable(items, []) == []


def test_the_user_pixel_picks_the_closest_instance_within_the_radius():
    left, right = _blob(10, 10, 40, 40, "box"), _blob(60, 10, 90, 40, "cup")
    assert select_at_pixel([left, right], (20, 20)) is left                        # on the object
    assert select_at_pixel([left, right], (55, 20)) is right                       # 5 px from right, 16 from left
    assert select_at_pixel([left, right], (45, 20)) is left
    assert select_at_pixel([left, right], (20, 40 + USER_POINT_RADIUS_PX - 1)) is left   # just inside the radius
    assert select_at_pixel([left, right], (20, 40 + USER_POINT_RADIUS_PX + 2)) is None   # just outside it
    assert select_at_pixel([left, right], (50, 90), radius_px=5) is None
    assert select_at_pixel([], (50, 50)) is None
    with pytest.raises(ValueError):
        select_at_pixel([left], (0, 0), radius_px=-1)


def test_equally_close_instances_go_to_the_more_confident():
    a, b = _blob(10, 10, 20, 20, "box", 0.4), _blob(30, 10, 40, 20, "cup", 0.9)
    assert select_at_pixel([a, b], (25, 15)) is b


def test_a_click_off_the_image_still_finds_an_object_at_the_edge():
    edge = _blob(0, 0, 10, 10, "box")
    assert select_at_pixel([edge], (-3, 5)) is edge


def test_select_and_vote_filters_each_frame_before_voting():
    cup, table = _blob(10, 10, 40, 40, "cup", 0.6), _blob(0, 0, W, H, "dining table", 0.99)
    per_frame = [[table, cup]] * 3 + [[table]] * 2
    result = select_and_vote(per_frame, (20, 20), graspable=["cup"])
    assert result.votes == pytest.approx({"cup": 180.0, UNKNOWN: 200.0})   # the table never votes
    assert result.class_name == UNKNOWN          # 2 empty frames (200) outvote 3 x 60 = 180, as the rule says
    assert select_and_vote(per_frame[:3], (20, 20), graspable=["cup"]).class_name == "cup"
    # Were the table graspable, the pixel would lie on both masks and the more confident, the table, win.
    assert select_and_vote(per_frame, (20, 20), graspable=["cup", "dining table"]).class_name == "dining table"


class _Flicker:
    """A segmenter's results made unstable as in Fig. 4.4: each frame, with some chance, the object is
    missed or named wrongly with a high confidence."""

    def __init__(self, rng: np.random.Generator, p_miss: float, p_wrong: float):
        self.rng, self.p_miss, self.p_wrong = rng, p_miss, p_wrong

    def __call__(self, instances: list[Instance]) -> list[Instance]:
        out = []
        for inst in instances:
            r = self.rng.random()
            if r < self.p_miss:
                continue
            if r < self.p_miss + self.p_wrong:
                inst = Instance.from_mask(inst.mask, "apple", 0.9)
            out.append(inst)
        return out


def test_voting_steadies_a_flickering_classification():
    view = scenes.mug_burst()
    per_frame = [list(scenes.segmented("mug", frame=i)) for i in range(VOTING_FRAMES)]
    (_, pixel), = click_points(view.instance_ids[0]).items()
    truth = select_and_vote(per_frame, pixel).class_name
    assert truth != UNKNOWN
    # The real burst already agrees frame to frame; now make every frame flicker (30 % missed or wrong).
    flicker = _Flicker(np.random.default_rng(7), p_miss=0.15, p_wrong=0.15)
    single_wrong = voted_wrong = 0
    trials = 200
    for _ in range(trials):
        frames = [flicker(f) for f in per_frame]
        one = select_at_pixel(frames[0], pixel)
        single_wrong += one is None or one.class_name != truth
        voted_wrong += select_and_vote(frames, pixel).class_name != truth
    assert single_wrong / trials > 0.2                 # one frame alone is wrong often ...
    assert voted_wrong / trials < 0.5 * single_wrong / trials   # ... the vote over 5 far less often
