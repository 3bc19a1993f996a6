"""The simulated gripper is built from services/core/gripper.py: its bodies are where the geometry says."""
from __future__ import annotations

import numpy as np
import pytest

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from services.core.gripper import GRIPPER
from services.sim.world import SimWorld


def test_dissertation_values():
    g = GRIPPER
    assert (g.grasp_region_width_m, g.grasp_region_height_m) == (0.085, 0.022)
    assert (g.grasp_region_z_min_m, g.grasp_region_z_max_m) == (-0.032, 0.04)
    assert g.contact_center_z_m == 0.03 and g.desired_grasp_depth_m == 0.03
    assert (g.pitch_yaw_roi_width_m, g.pitch_yaw_roi_z_max_m) == (0.1, 0.06)
    assert g.stroke_m == 0.085
    assert g.finger_length_m == pytest.approx(g.palm_z_m + g.fingertip_z_m)
    region = g.grasp_region()
    assert region.contains(np.array([[0, 0, 0], [0.04, 0.01, 0.039]])).all()
    assert not region.contains(np.array([[0.05, 0, 0]])).any()


@pytest.mark.parametrize("width_m", [0.085, 0.05, 0.02])
def test_sim_fingers_match_the_geometry(width_m):
    with SimWorld() as world:
        world.gripper(width_m)
        world.run_until_idle()
        state = world.arm_state()
        assert state.gripper_width_m == pytest.approx(width_m, abs=5e-4)
        T_gripper_base = np.linalg.inv(state.T_base_gripper.matrix())
        m, d = world.model, world.data
        for side, name in ((+1, "finger_pos_x"), (-1, "finger_neg_x")):
            g = m.geom(name).id
            center_G = T_gripper_base[:3, :3] @ d.geom_xpos[g] + T_gripper_base[:3, 3]
            box = GRIPPER.finger_box(side, width_m)
            np.testing.assert_allclose(center_G, box.center, atol=1e-3)
            np.testing.assert_allclose(m.geom_size[g], box.half_size, atol=1e-9)
        for name, box in (("housing", GRIPPER.housing_box()), ("forearm", GRIPPER.forearm_box())):
            g = m.geom(name).id
            np.testing.assert_allclose(m.geom_size[g], box.half_size, atol=1e-9)
            np.testing.assert_allclose(m.geom_pos[g], box.center, atol=1e-9)
