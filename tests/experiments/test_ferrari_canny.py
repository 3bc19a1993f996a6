"""The Ferrari-Canny epsilon on the quality measure's own contacts (sec. 8.2's comparison scorer)."""
from __future__ import annotations

import numpy as np
import pytest

from experiments.ferrari_canny import FerrariCannyParams, epsilon, object_centre_px
from services.refine.quality import evaluate_batch


@pytest.fixture
def bar():
    mask = np.zeros((200, 300), bool)
    mask[80:120, 60:240] = True          # a 180 x 40 px bar, its centre at (149.5, 99.5)
    return mask


def test_a_centred_grasp_across_a_bar_is_force_closure_and_off_centre_grasps_are_worse(bar):
    poses = np.array([[149.5, 99.5, np.pi / 2],     # across the narrow side at the centre
                      [215.0, 99.5, np.pi / 2],     # across it, far along the bar: more torque arm
                      [149.5, 99.5, 0.0],           # along the bar: the fingers land on it
                      [20.0, 99.5, np.pi / 2]])     # beyond the bar's end: nothing between the fingers
    q = evaluate_batch(bar, poses, open_width_px=120, finger_width_px=20, n_lines=5)
    assert q.collision[2] and q.missing[3]
    eps = epsilon(q, bar)
    assert eps[0] > 0.1
    assert 0 < eps[1] < eps[0]
    assert eps[2] == 0 and eps[3] == 0


def test_a_wedge_is_held_with_the_dissertations_friction_and_not_with_little():
    # Sides sloped atan(0.4) = 21.8 deg off the closing direction: inside a friction cone of
    # atan(0.8) = 38.7 deg, outside one of atan(0.2) = 11.3 deg.
    yy, xx = np.mgrid[:200, :300]
    wedge = (yy >= 60) & (yy < 140) & (xx >= 100 + 0.4 * (yy - 60)) & (xx <= 200 - 0.4 * (yy - 60))
    q = evaluate_batch(wedge, np.array([[150.0, 100.0, 0.0]]), open_width_px=160, finger_width_px=20, n_lines=5)
    assert not q.collision[0] and not q.missing[0]
    assert epsilon(q, wedge, FerrariCannyParams(friction=0.8))[0] > 0
    assert epsilon(q, wedge, FerrariCannyParams(friction=0.2))[0] == 0


def test_bad_input_is_refused(bar):
    with pytest.raises(ValueError, match="friction"):
        FerrariCannyParams(friction=0.0)
    with pytest.raises(ValueError, match="empty"):
        object_centre_px(np.zeros_like(bar))
