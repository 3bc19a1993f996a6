"""The arm description: its checks, and that each service's settings reach it."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from services.common.config import ConfigError, load_settings
from services.core.arm import PREGRASP_DISTANCE_M, ArmDescription, WorkspaceBox
from services.detect.wiring import DetectConfig
from services.motion.wiring import MotionConfig
from services.sim.serve import SimConfig
from services.sim.world import CommandError, SimWorld


def test_defaults_are_the_dissertation_and_data_sheet_values():
    arm = ArmDescription()
    assert arm.pregrasp_distance_m == PREGRASP_DISTANCE_M == 0.1        # diss. 7.2
    assert arm.reach_m == 0.902 and arm.max_speed_mps == 0.5            # Kinova Gen3 data sheet
    assert arm.approach_speed_mps < arm.transit_speed_mps <= arm.max_speed_mps


@pytest.mark.parametrize("change, field", [
    ({"reach_m": 0.0}, "reach_m"), ({"max_speed_mps": -1.0}, "max_speed_mps"),
    ({"approach_speed_mps": 0.9}, "approach_speed_mps"), ({"move_timeout_s": float("nan")}, "move_timeout_s"),
    ({"pregrasp_distance_m": -0.1}, "pregrasp_distance_m"), ({"transit_height_m": 2.0}, "transit_height_m"),
    ({"lift_height_m": float("inf")}, "lift_height_m"),
])
def test_bad_values_are_refused_naming_the_field(change, field):
    with pytest.raises(ValueError, match=field):
        ArmDescription(**change)


def test_workspace_box_checks_its_bounds():
    with pytest.raises(ValueError, match="below hi_m"):
        WorkspaceBox((0.5, 0.0, 0.0), (0.4, 1.0, 1.0))
    with pytest.raises(ValueError, match="3 finite"):
        WorkspaceBox((0.0, 0.0), (1.0, 1.0))
    box = WorkspaceBox((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    np.testing.assert_array_equal(box.contains([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [1.0, 1.0, 1.0]]), [True, False, True])


def test_reachable_is_box_and_reach():
    arm = ArmDescription()
    p = np.array([[0.5, 0.0, 0.2], [0.95, 0.0, 0.2], [0.85, 0.5, 0.1], [0.5, 0.0, -0.01]])
    np.testing.assert_array_equal(arm.reachable(p), [True, False, False, False])
    assert arm.position_problem(p[0]) is None
    assert "outside the workspace" in arm.position_problem(p[2])
    assert "finite" in arm.position_problem([np.nan, 0, 0])


@pytest.mark.parametrize("config_type", [MotionConfig, SimConfig, DetectConfig])
def test_every_service_that_reads_the_arm_takes_it_from_settings(config_type, tmp_path):
    config = load_settings(config_type, overrides=["arm.reach_m=0.8", "arm.workspace.hi_m=[0.8, 0.5, 0.6]"])
    assert config.arm.reach_m == 0.8 and config.arm.workspace.hi_m == (0.8, 0.5, 0.6)
    settings = tmp_path / "robot.toml"
    settings.write_text("[arm]\napproach_speed_mps = 0.04\n[arm.workspace]\nlo_m = [0.2, -0.4, 0.0]\nhi_m = [0.8, 0.4, 0.6]\n")
    config = load_settings(config_type, settings)
    assert config.arm.approach_speed_mps == 0.04 and config.arm.workspace.lo_m == (0.2, -0.4, 0.0)
    for bad, field in (("arm.approach_speed_mps=-1", "approach_speed_mps"), ("arm.no_such_thing=1", "no_such_thing"),
                       ("arm.workspace.lo_m=[1, 0, 0]", "below hi_m")):
        with pytest.raises(ConfigError, match=field):
            load_settings(config_type, overrides=[bad])


def test_motion_takes_the_state_silence_limit_from_settings():
    assert load_settings(MotionConfig, overrides=["state_silence_s=0.2"]).state_silence_s == 0.2
    with pytest.raises(ConfigError, match="state_silence_s"):
        load_settings(MotionConfig, overrides=["state_silence_s=0"])


def test_the_simulated_arm_enforces_its_description():
    arm = ArmDescription(reach_m=0.6, max_speed_mps=0.3, transit_speed_mps=0.25, lift_speed_mps=0.1)
    with SimWorld(arm=arm) as world:
        T = world.arm_state().T_base_gripper.matrix()
        T[:3, 3] = (0.55, 0.0, 0.3)                    # inside the box, beyond a 0.6 m reach
        with pytest.raises(CommandError, match="reach 0.6"):
            world.move_to(T)
        T[:3, 3] = (0.5, 0.0, 0.3)
        with pytest.raises(CommandError, match="speed_mps"):
            world.move_to(T, speed_mps=0.4)            # over this arm's 0.3 m/s, under the default 0.5
        world.move_to(T, speed_mps=0.3)
        with pytest.raises(CommandError, match="deadman"):
            world.set_velocity([0.0] * 6, deadman_s=arm.max_deadman_s + 0.5)
    assert dataclasses.replace(arm, reach_m=0.7).reach_m == 0.7
