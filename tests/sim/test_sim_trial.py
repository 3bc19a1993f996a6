"""The grasp trial of sec. 8.3: outcomes follow the grasp geometry; the CLI runs trials and batches."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from services.sim.__main__ import main
from services.core.arm import ArmDescription
from services.sim.trial import (TrialConfig, card_motion, run_trial, side_grasp, top_down_grasp,
                                trial_on_object)
from services.sim.world import CommandError, SimWorld


@pytest.fixture(scope="module")
def world():
    with SimWorld() as w:
        yield w


def _shifted(T: np.ndarray, dx_G: float = 0.0, dy_G: float = 0.0, dz_G: float = 0.0) -> np.ndarray:
    out = T.copy()
    out[:3, 3] += T[:3, :3] @ np.array([dx_G, dy_G, dz_G])
    return out


def testcard_motion_measures_translation_rotation_tilt():
    card = np.array([[0, 0, 0], [0.1, 0, 0], [0.1, 0.05, 0], [0, 0.05, 0]], float)
    c, s = np.cos(0.1), np.sin(0.1)
    moved = card @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) + [0.003, -0.004, 0]
    moved[2, 2] = 0.006
    translation, rotation, tilt = card_motion(card, moved)
    center_shift = moved.mean(0)[:2] - card.mean(0)[:2]
    assert translation == pytest.approx(np.linalg.norm(center_shift))
    assert rotation == pytest.approx(0.1)
    assert tilt == pytest.approx(0.006)


def test_centered_top_down_grasp_on_a_box_succeeds_and_barely_moves_it(world):
    for seed in range(2):
        r = trial_on_object(world, "box_cube", seed)
        assert r.success and r.observed_success and not r.collision
        assert r.translation_m < 0.003
        assert r.rotation_rad < np.radians(1.0)
        assert r.tilt_m < 0.002
        assert 0.04 < r.width_after_close_m < 0.075             # closed on the box, not on air


def test_off_center_grasp_on_a_long_box_rotates_it(world):
    # Along the box (y_G) and a little across it (x_G): one finger meets the box first, away from its centre.
    seed = 1
    (box,) = world.reset(seed, ["box_long"], placement="center")
    centered = run_trial(world, top_down_grasp(box))
    (box,) = world.reset(seed, ["box_long"], placement="center")
    off = run_trial(world, _shifted(top_down_grasp(box), dx_G=0.01, dy_G=0.06))
    assert centered.success
    assert off.rotation_rad > np.radians(1.5)
    assert off.rotation_rad > 5 * centered.rotation_rad + np.radians(1.0)
    assert off.translation_m > centered.translation_m + 0.003


def test_too_shallow_grasp_fails_where_a_deep_one_holds(world):
    # A ball pinched above its equator squeezes out of the fingers; pinched below it, it is held.
    for seed in range(2):
        (ball,) = world.reset(seed, ["tennis_ball"], placement="center")
        top = ball.bounds_base[1, 2]
        radius = (ball.bounds_base[1, 2] - ball.bounds_base[0, 2]) / 2
        T = top_down_grasp(ball)
        shallow = T.copy()
        shallow[2, 3] = top - 0.005 + 0.04            # fingertips (0.04 ahead of G) 5 mm into the ball
        assert not run_trial(world, shallow).success
        (ball,) = world.reset(seed, ["tennis_ball"], placement="center")
        deep = T.copy()
        deep[2, 3] = top - 1.4 * radius + 0.04        # fingertips well past the equator
        assert run_trial(world, deep).success


def test_side_grasp_on_a_bottle_succeeds(world):
    for seed in range(2):
        (bottle,) = world.reset(seed, ["bottle"], placement="center")
        r = run_trial(world, side_grasp(bottle, height_m=0.08, approach_xy=(1.0, 0.0)))
        assert r.success and r.observed_success and not r.collision
        assert r.translation_m < 0.005 and r.tilt_m < 0.005


def test_grasp_onto_an_object_is_a_collision(world):
    (tape,) = world.reset(0, ["tape_roll"], placement="center")
    r = run_trial(world, top_down_grasp(tape))       # the roll is wider than the stroke: a finger lands on it
    assert r.collision and not r.success
    assert world.arm_state().protective_stop


def test_same_seed_same_trial_result(world):
    a = trial_on_object(world, "mug", 4)
    b = trial_on_object(world, "mug", 4)
    fields = [f for f in a.__dataclass_fields__ if f != "wall_s"]
    assert [getattr(a, f) for f in fields] == [getattr(b, f) for f in fields]


def test_unreachable_grasp_is_refused_before_anything_moves(world):
    (box,) = world.reset(0, ["box_cube"], placement="center")
    before = world.arm_state().T_base_gripper_cmd
    width_before = world.arm_state().gripper_width_cmd_m
    far = _shifted(top_down_grasp(box), dy_G=2.0)
    with pytest.raises(CommandError):
        run_trial(world, far)
    with pytest.raises(CommandError):
        run_trial(world, top_down_grasp(box), width_m=0.2)
    assert world.arm_state().T_base_gripper_cmd == before
    assert world.arm_state().gripper_width_cmd_m == width_before


def test_cli_trial_json_and_errors(capsys):
    assert main(["trial", "--object", "box_small", "--seed", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["object"] == "box_small" and out["success"] is True
    # A grasp in the base frame: top-down at the table centre where trials put the object.
    assert main(["trial", "--object", "box_small", "--grasp", "0.5 0 0.05 1 0 0 0", "--width", "0.06"]) == 0
    assert "success" in capsys.readouterr().out
    assert main(["trial", "--object", "box_small", "--grasp", "0.5 0 nan 1 0 0 0"]) == 2
    assert main(["trial", "--object", "no_such_thing"]) == 2
    assert main(["trial", "--object", "box_small", "--width", "0.3"]) == 2


def test_cli_batch_writes_csv_and_json(tmp_path, capsys):
    assert main(["trials", "--objects", "box_small,golf_ball", "--seeds", "2", "--out", str(tmp_path),
                 "--no-progress"]) == 0
    rows = list(csv.DictReader(open(tmp_path / "trials.csv")))
    assert len(rows) == 4 and {r["object"] for r in rows} == {"box_small", "golf_ball"}
    doc = json.loads((tmp_path / "trials.json").read_text())
    assert len(doc["trials"]) == 4 and set(doc["summary"]) == {"box_small", "golf_ball"}
    assert doc["config"]["lift_total_s"] == TrialConfig().lift_total_s
    assert doc["arm"]["approach_speed_mps"] == ArmDescription().approach_speed_mps


def test_failure_reason_names_the_cause_of_each_trial_outcome(world):
    from dataclasses import replace

    from services.sim.trial import (CLOSED_ON_NOTHING, COLLISION, DROPPED_IN_LIFT, SLIPPED_IN_HAND,
                                    TURNED_IN_HAND, failure_reason)

    (box,) = world.reset(0, ["box_cube"], placement="center")
    held = run_trial(world, top_down_grasp(box))
    assert held.observed_success and failure_reason(held) is None
    (box,) = world.reset(0, ["box_cube"], placement="center")
    beside = run_trial(world, _shifted(top_down_grasp(box), dy_G=0.12))      # 12 cm beside the box: air
    assert not beside.success and failure_reason(beside) == CLOSED_ON_NOTHING
    (box,) = world.reset(0, ["box_cube"], placement="center")
    pressed = run_trial(world, top_down_grasp(box), width_m=0.02)             # opened 2 cm: the fingers land on top
    assert pressed.collision and failure_reason(pressed) == COLLISION
    # The outcome fields alone decide, in the order collision, nothing, dropped, slipped, turned.
    cfg = TrialConfig()
    assert failure_reason(replace(held, success=False, observed_success=False)) == DROPPED_IN_LIFT
    assert failure_reason(replace(held, observed_success=False, observed_unstable=True,
                                  slip_m=2 * cfg.slip_limit_m)) == SLIPPED_IN_HAND
    assert failure_reason(replace(held, observed_success=False, observed_unstable=True, slip_m=0.0,
                                  turn_rad=2 * cfg.turn_limit_rad)) == TURNED_IN_HAND
