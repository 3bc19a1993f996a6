"""The assisted velocity control state machine (sec. 7.2, Fig. 7.4): switches, rates, limits, input
checks, and a closed loop with a kinematic arm. All timing uses the controller's own clock argument."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from services.core.arm import PREGRASP_DISTANCE_M
from services.motion.assisted import (AssistedController, AssistedInputError, Mode, ObjectFrame, PregraspTarget,
                                      gripper_pose, pregrasp_pose)
from services.motion.assisted import controller as controller_module
from services.motion.assisted.params import DEFAULT_ASSIST as P, GAMMA_RAD, AssistParams
from services.motion.assisted.sphere import angular_jacobian_printed, linear_jacobian

POINT = np.array([0.5, 0.2, 0.05])
FRAME = ObjectFrame.at(POINT)
ZERO = (0, 0, 0)


def target(approach="top-down", point=POINT) -> PregraspTarget:
    return PregraspTarget(np.asarray(point, float), pregrasp_pose(point, approach), approach, 0)


def on_sphere(phi=math.pi, theta=GAMMA_RAD + 0.3, r=PREGRASP_DISTANCE_M) -> np.ndarray:
    return gripper_pose(FRAME, phi, theta, r)


def move(T: np.ndarray, twist, dt: float) -> np.ndarray:
    """The kinematic arm: G follows the twist (v, w in B) for dt."""
    T = T.copy()
    T[:3, 3] += np.asarray(twist[:3]) * dt
    T[:3, :3] = Rotation.from_rotvec(np.asarray(twist[3:]) * dt).as_matrix() @ T[:3, :3]
    return T


class Loop:
    """A controller closing the loop over the kinematic arm, on its own clock (steps of dt)."""

    def __init__(self, ctl: AssistedController, T: np.ndarray, dt: float = 0.005, gripper_open: bool = True):
        self.ctl, self.T, self.dt, self.gripper_open, self.k = ctl, T, dt, gripper_open, 0
        self.commands = []

    @property
    def t(self) -> float:
        return self.k * self.dt

    def run(self, inputs, seconds: float | None = None, until: Mode | None = None, max_s: float = 60.0):
        """Hold ``inputs`` for ``seconds``, or until the mode is ``until``; returns those commands."""
        out = []
        for _ in range(round((seconds if seconds is not None else max_s) / self.dt)):
            cmd = self.ctl.step(self.t, inputs, self.T, self.gripper_open)
            self.T = move(self.T, cmd.twist_base, self.dt)
            if cmd.gripper:
                self.gripper_open = cmd.gripper == "open"
            self.k += 1
            out.append(cmd)
            if until is not None and cmd.mode is until:
                break
        assert until is None or out[-1].mode is until, f"still in {out[-1].mode} after {max_s} s"
        self.commands += out
        return out

    def sphere(self):
        return FRAME.coordinates(self.T[:3, 3])

    def pointing_error_rad(self) -> float:
        to_centre = POINT - self.T[:3, 3]
        return math.acos(np.clip(self.T[:3, 2] @ to_centre / np.linalg.norm(to_centre), -1, 1))


def in_direction(t=0.0, T=None) -> AssistedController:
    ctl = AssistedController()
    ctl.select(target())
    cmd = ctl.step(t, ZERO, target().T_base_pregrasp, True)
    assert cmd.mode is Mode.DIRECTION and "pre-grasp pose" in cmd.switches[-1].reason
    if T is not None:
        ctl.step(t, ZERO, T, True)
    return ctl


def in_finetune(t=0.0) -> AssistedController:
    ctl = in_direction(t)
    assert ctl.step(t, ZERO, on_sphere(r=0.039), True).mode is Mode.FINETUNE
    return ctl


def in_final(t=0.0) -> AssistedController:
    ctl = in_finetune(t)
    assert ctl.step(t + P.final_idle_s, ZERO, on_sphere(r=0.039), True).mode is Mode.FINAL
    return ctl


def norms(cmd):
    return np.linalg.norm(cmd.twist_base[:3]), np.linalg.norm(cmd.twist_base[3:])


# --- the closed loop ---------------------------------------------------------------------------------
def test_closed_loop_reaches_the_expected_sphere_points():
    ctl = AssistedController()
    T_view = np.eye(4)
    T_view[:3, :3] = Rotation.from_euler("xyz", [170, 10, 30], degrees=True).as_matrix()
    T_view[:3, 3] = POINT + [-0.15, 0.05, 0.25]
    loop = Loop(ctl, T_view)
    ctl.select(target("top-down"))

    # pre-grasp: hold c3 + until the pose is reached; then direction mode at (180 deg, gamma, 0.1 m)
    loop.run((0, 0, 1), until=Mode.DIRECTION)
    assert "reached the pre-grasp pose" in loop.commands[-1].switches[0].reason
    assert np.linalg.norm(loop.T[:3, 3] - target().T_base_pregrasp[:3, 3]) < 0.005
    assert loop.sphere()[2] == pytest.approx(PREGRASP_DISTANCE_M, abs=0.005)
    assert all(c.twist_base == (0.0,) * 6 for c in loop.run((0, 0, 1), 0.2))  # held key ignored after the switch
    loop.run(ZERO, 0.05)
    phi0, theta0, r0 = loop.sphere()
    pointing0 = loop.pointing_error_rad()  # what the pre-grasp move left (within its 3 deg tolerance)

    # c2 + for 2 s: theta grows by 0.2 rad (eq. 7.2); phi and r stay; the gripper keeps pointing at the point
    loop.run((0, 1, 0), 2.0)
    phi, theta, r = loop.sphere()
    assert theta == pytest.approx(theta0 + 0.2, abs=1e-3) and r == pytest.approx(r0, abs=1e-4)
    assert abs(math.remainder(phi - phi0, 2 * math.pi)) < 1e-3
    assert loop.pointing_error_rad() == pytest.approx(pointing0, abs=1e-3)  # turned about the point

    # c1 + for 1 s: phi grows by 0.1 rad
    loop.run((1, 0, 0), 1.0)
    phi, theta, r = loop.sphere()
    assert math.remainder(phi - phi0 - 0.1, 2 * math.pi) == pytest.approx(0.0, abs=1e-3)
    assert theta == pytest.approx(theta0 + 0.2, abs=1e-3) and r == pytest.approx(r0, abs=1e-4)
    assert loop.pointing_error_rad() == pytest.approx(pointing0, abs=1e-3)  # turned about the point

    # c3 - : approach at 0.015 m/s; finetuning starts when r < 0.04 m, after (r0 - 0.04) / 0.015 s
    t_start = loop.t
    loop.run((0, 0, -1), until=Mode.FINETUNE)
    switch = loop.commands[-1].switches[0]
    assert (switch.from_mode, switch.to_mode) == (Mode.DIRECTION, Mode.FINETUNE)
    assert switch.t_s - t_start == pytest.approx((r0 - P.finetune_radius_m) / P.direction_r_rate_mps, abs=2 * loop.dt)
    assert P.finetune_radius_m - 2 * P.direction_r_rate_mps * loop.dt < loop.sphere()[2] < P.finetune_radius_m
    # holding c3 on does nothing now: it is the roll channel of finetuning, and must be pressed anew
    assert all(c.twist_base == (0.0,) * 6 and c.mode is Mode.FINETUNE for c in loop.run((0, 0, -1), 1.0))

    # finetuning (eq. 7.19): c1 moves along x_G, c3 rolls about z_G
    loop.run(ZERO, 0.1)
    T0 = loop.T.copy()
    loop.run((1, 0, 0), 1.0)
    np.testing.assert_allclose(loop.T[:3, 3] - T0[:3, 3], P.finetune_x_rate_mps * 1.0 * T0[:3, 0], atol=1e-9)
    np.testing.assert_allclose(loop.T[:3, :3], T0[:3, :3], atol=1e-12)
    T0 = loop.T.copy()
    loop.run((0, 0, 1), 0.5)
    roll = Rotation.from_matrix(T0[:3, :3].T @ loop.T[:3, :3]).as_rotvec()
    np.testing.assert_allclose(roll, [0, 0, P.finetune_roll_rate_radps * 0.5], atol=1e-9)
    np.testing.assert_allclose(loop.T[:3, 3], T0[:3, 3], atol=1e-12)

    # 3 s without input -> final stage, exactly 3 s after the last input
    t_last_input = loop.t - loop.dt
    loop.run(ZERO, until=Mode.FINAL)
    assert loop.commands[-1].switches[0].t_s == pytest.approx(t_last_input + P.final_idle_s, abs=loop.dt)

    # final: c3 - goes deeper along z_G, c1 + closes once, c2 goes back to finetuning
    T0 = loop.T.copy()
    loop.run((0, 0, -1), 1.0)
    np.testing.assert_allclose(loop.T[:3, 3] - T0[:3, 3], P.final_depth_rate_mps * 1.0 * T0[:3, 2], atol=1e-9)
    requests = [c.gripper for c in loop.run((1, 0, 0), 0.5)]
    assert requests[0] == "close" and requests[1:] == [None] * (len(requests) - 1) and not loop.gripper_open
    loop.run(ZERO, 0.05)
    back = loop.run((0, 1, 0), 0.05)
    assert back[0].mode is Mode.FINETUNE and back[0].switches[0].from_mode is Mode.FINAL


def test_the_pointing_check_fails_with_the_printed_angular_jacobian(monkeypatch):
    """The closed-loop pointing check can fail: with eqs (7.13)-(7.17) as printed, the gripper stops
    pointing at the object point after 2 s of c1 (it yaws 1/sin(theta) too fast)."""
    def printed(frame, phi, theta, r):
        return np.concatenate([linear_jacobian(frame, phi, theta, r), angular_jacobian_printed(frame, phi, theta)])
    monkeypatch.setattr(controller_module, "jacobian", printed)
    loop = Loop(in_direction(), on_sphere(theta=GAMMA_RAD + 0.5))
    loop.run((1, 0, 0), 2.0)
    assert loop.pointing_error_rad() > 0.02


# --- switches ------------------------------------------------------------------------------------------
def test_direction_switches_to_finetune_below_0_04_m():
    ctl = in_direction()
    assert ctl.step(1.0, ZERO, on_sphere(r=P.finetune_radius_m + 1e-6), True).mode is Mode.DIRECTION
    cmd = ctl.step(1.1, ZERO, on_sphere(r=P.finetune_radius_m - 1e-6), True)
    assert cmd.mode is Mode.FINETUNE and "< 0.04 m" in cmd.switches[0].reason
    assert cmd.switches[0].t_s == 1.1


def test_finetune_switches_to_final_after_3_s_without_input():
    ctl = in_finetune(t=10.0)
    T = on_sphere(r=0.039)
    assert ctl.step(10.0 + P.final_idle_s - 1e-3, ZERO, T, True).mode is Mode.FINETUNE
    cmd = ctl.step(10.0 + P.final_idle_s, ZERO, T, True)
    assert cmd.mode is Mode.FINAL and "no input for 3 s" in cmd.switches[0].reason
    # an input restarts the 3 s
    ctl = in_finetune(t=10.0)
    ctl.step(11.0, (0, 1, 0), T, True)
    assert ctl.step(13.9, ZERO, T, True).mode is Mode.FINETUNE
    assert ctl.step(14.0, ZERO, T, True).mode is Mode.FINAL


def test_a_held_key_keeps_finetuning_even_while_it_is_ignored():
    ctl = in_direction()
    ctl.step(0.0, (0, 0, -1), on_sphere(r=0.041), True)
    cmd = ctl.step(0.1, (0, 0, -1), on_sphere(r=0.039), True)    # crosses 0.04 m while c3 is held
    assert cmd.mode is Mode.FINETUNE and cmd.twist_base == (0.0,) * 6
    for t in (1.0, 5.0, 10.0):                                    # still held: ignored, but it is input
        cmd = ctl.step(t, (0, 0, -1), on_sphere(r=0.039), True)
        assert cmd.mode is Mode.FINETUNE and cmd.twist_base == (0.0,) * 6
    ctl.step(10.5, ZERO, on_sphere(r=0.039), True)                # released
    cmd = ctl.step(10.6, (0, 0, -1), on_sphere(r=0.039), True)    # pressed anew: roll
    assert cmd.twist_base[3:] == pytest.approx(tuple(-P.finetune_roll_rate_radps * on_sphere(r=0.039)[:3, 2]))


def test_final_stage_channels():
    T = on_sphere(r=0.039)
    ctl = in_final()
    assert ctl.step(4.0, (1, 0, 0), T, True).gripper == "close"
    assert ctl.step(4.1, (1, 0, 0), T, False).gripper is None           # already closed: no repeat
    assert ctl.step(4.2, (-1, 0, 0), T, False).gripper == "open"
    assert ctl.step(4.3, (-1, 0, 0), T, True).gripper is None
    cmd = ctl.step(4.4, (1, 0, -1), T, True)                             # gripper first, no motion meanwhile
    assert cmd.gripper == "close" and cmd.twist_base == (0.0,) * 6
    ctl.step(4.5, ZERO, T, True)
    deeper = ctl.step(4.6, (0, 0, -1), T, True).twist_base
    back = ctl.step(4.7, (0, 0, 1), T, True).twist_base
    np.testing.assert_allclose(deeper[:3], P.final_depth_rate_mps * T[:3, 2], atol=1e-15)
    np.testing.assert_allclose(back[:3], -P.final_depth_rate_mps * T[:3, 2], atol=1e-15)
    assert deeper[3:] == (0.0, 0.0, 0.0)
    for c2 in (1, -1):
        ctl = in_final()
        cmd = ctl.step(4.0, (0, c2, 0), T, True)
        assert cmd.mode is Mode.FINETUNE and cmd.switches[0].reason.startswith("c2")
        assert cmd.twist_base == (0.0,) * 6                              # c2 is not also a y move
        assert ctl.step(4.1, (0, c2, 0), T, True).twist_base == (0.0,) * 6


def test_finetune_rates_are_eq_7_19_in_the_gripper_frame():
    T = on_sphere(phi=2.0, theta=1.2, r=0.039)
    ctl = in_finetune()
    twist = np.array(ctl.step(1.0, (1, -1, 1), T, True).twist_base)
    np.testing.assert_allclose(T[:3, :3].T @ twist[:3], [P.finetune_x_rate_mps, -P.finetune_y_rate_mps, 0], atol=1e-15)
    np.testing.assert_allclose(T[:3, :3].T @ twist[3:], [0, 0, P.finetune_roll_rate_radps], atol=1e-15)


def test_direction_rates_are_eq_7_2_through_the_jacobian():
    phi, theta, r = 2.5, 1.3, 0.08
    ctl = in_direction()
    twist = np.array(ctl.step(1.0, (1, -1, 1), on_sphere(phi, theta, r), True).twist_base)
    J = controller_module.jacobian(FRAME, phi, theta, r)
    np.testing.assert_allclose(twist, J @ [0.1, -0.1, 0.015], atol=1e-15)


def test_select_cancel_and_reset():
    ctl = in_final()
    ctl.select(target("side"))
    cmd = ctl.step(5.0, ZERO, on_sphere(), True)
    assert cmd.mode is Mode.PREGRASP and "side pre-grasp" in cmd.switches[0].reason
    cmd = ctl.step(5.1, (0, 0, -1), on_sphere(), True)
    assert ctl.target is None and "cancelled" in cmd.switches[0].reason and cmd.twist_base == (0.0,) * 6
    ctl.select(target())
    ctl.reset()
    cmd = ctl.step(5.2, ZERO, on_sphere(), True)
    assert ctl.target is None and [s.reason for s in cmd.switches][-1].startswith("reset")


def test_cursor_and_confirmation():
    ctl = AssistedController(image_size_px=(640, 480))
    T = on_sphere()
    cmd = ctl.step(0.0, ZERO, T, True)
    assert cmd.cursor_px == (319.5, 239.5) and cmd.select_px is None and "select" in cmd.note.lower()
    for k in range(1, 101):
        cmd = ctl.step(k * 0.01, (1, -1, 0), T, True)
    assert cmd.cursor_px == pytest.approx((319.5 + P.cursor_rate_px_s, 239.5 - P.cursor_rate_px_s))
    for k in range(101, 1101):
        cmd = ctl.step(k * 0.01, (1, 1, 0), T, True)
    assert cmd.cursor_px == (639.0, 479.0)                                 # clamped to the image
    assert ctl.step(11.1, (0, 0, 1), T, True).select_px == (639.0, 479.0)
    assert ctl.step(11.2, (0, 0, 1), T, True).select_px is None            # one confirmation per press
    ctl.step(11.3, ZERO, T, True)
    assert ctl.step(11.4, (0, 0, 1), T, True).select_px == (639.0, 479.0)


def test_pregrasp_move_is_hold_to_run_and_capped():
    ctl = AssistedController()
    ctl.select(target())
    T_far = np.eye(4)
    T_far[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T_far[:3, 3] = [0.2, -0.3, 0.6]
    assert ctl.step(0.0, ZERO, T_far, True).twist_base == (0.0,) * 6
    cmd = ctl.step(0.1, (0, 0, 1), T_far, True)
    v, w = norms(cmd)
    assert cmd.limited and max(v / P.max_linear_speed_mps, w / P.max_angular_speed_radps) == pytest.approx(1.0)
    to_goal = target().T_base_pregrasp[:3, 3] - T_far[:3, 3]
    np.testing.assert_allclose(np.cross(cmd.twist_base[:3], to_goal), 0, atol=1e-15)   # straight line


# --- invariants -----------------------------------------------------------------------------------------
def waiting_for_a_point():
    return AssistedController()


def with_a_target():
    ctl = AssistedController()
    ctl.select(target())
    return ctl


@pytest.mark.parametrize("make, mode", [(waiting_for_a_point, Mode.PREGRASP), (with_a_target, Mode.PREGRASP),
                                        (in_direction, Mode.DIRECTION), (in_finetune, Mode.FINETUNE),
                                        (in_final, Mode.FINAL)], ids=lambda x: getattr(x, "__name__", str(x)))
def test_zero_input_gives_zero_twist(make, mode):
    ctl = make()
    poses = [on_sphere(r=0.3), on_sphere(phi=1.0, theta=2.0, r=0.05), on_sphere(phi=3.5, theta=0.2, r=0.2)]
    for k, T in enumerate(poses):
        cmd = ctl.step(5.0 + 0.5 * k if mode is Mode.FINAL else 0.5 + 0.5 * k, ZERO, T, bool(k % 2))
        assert cmd.mode is mode and cmd.twist_base == (0.0,) * 6 and cmd.gripper is None and not cmd.limited


BAD_STEPS = [
    dict(inputs=(2, 0, 0)), dict(inputs=(0, 0.5, 0)), dict(inputs=(0, 0, math.nan)), dict(inputs=(0, "1", 0)),
    dict(inputs=(True, 0, 0)), dict(inputs=(0, 0)), dict(inputs=(0, 0, 0, 0)), dict(inputs="000"), dict(inputs=None),
    dict(T=np.full((4, 4), np.nan)), dict(T=np.eye(3)), dict(T=np.diag([1.0, 1.0, 1.0, 2.0])),
    dict(T=np.diag([2.0, 1.0, 1.0, 1.0])), dict(T=np.diag([-1.0, 1.0, 1.0, 1.0])), dict(T="eye"),
    dict(T=np.where(np.eye(4) > 0, np.eye(4), np.inf)), dict(t=math.nan), dict(t=math.inf), dict(t=0.5),
    dict(t="1"), dict(gripper_open=1), dict(gripper_open=None),
]


@pytest.mark.parametrize("bad", BAD_STEPS, ids=[repr(b)[:40] for b in BAD_STEPS])
def test_bad_input_raises_one_value_error_and_changes_nothing(bad):
    ctl = in_direction(t=1.0)
    T_ok = on_sphere()
    step = dict(t=2.0, inputs=(1, 0, 0), T=T_ok, gripper_open=True) | bad
    with pytest.raises(AssistedInputError) as info:
        ctl.step(step["t"], step["inputs"], step["T"], step["gripper_open"])
    assert isinstance(info.value, ValueError)
    assert info.value.field in str(info.value) and "got" in str(info.value)
    reference = in_direction(t=1.0)
    assert ctl.step(2.0, (1, 0, 0), T_ok, True) == reference.step(2.0, (1, 0, 0), T_ok, True)


def test_twist_at_large_radius_is_capped_keeping_its_direction():
    ctl = in_direction()
    phi, theta, r = math.pi + 0.3, 1.2, 2.0
    cmd = ctl.step(1.0, (1, 1, 1), on_sphere(phi, theta, r), True)
    unbounded = controller_module.jacobian(FRAME, phi, theta, r) @ [0.1, 0.1, 0.015]
    assert cmd.limited and norms(cmd)[0] == pytest.approx(P.max_linear_speed_mps)
    np.testing.assert_allclose(np.array(cmd.twist_base) / np.linalg.norm(cmd.twist_base),
                               unbounded / np.linalg.norm(unbounded), atol=1e-12)


segments = st.lists(st.tuples(st.tuples(*[st.sampled_from((-1, 0, 1))] * 3), st.integers(1, 80)),
                    min_size=1, max_size=10)


@settings(max_examples=40, deadline=None)
@given(segments, st.floats(0.002, 0.05), st.floats(0.01, 0.2), st.sampled_from(["top-down", "side", "far"]))
def test_twists_never_exceed_the_limits(segments, max_linear, max_angular, start):
    """Random input sequences in closed loop from random starts, with limits small enough to bind."""
    ctl = AssistedController(params=AssistParams(max_linear_speed_mps=max_linear, max_angular_speed_radps=max_angular))
    approach = "side" if start == "side" else "top-down"
    ctl.select(target(approach))
    T = target(approach).T_base_pregrasp if start != "far" else on_sphere(phi=2.0, theta=1.0, r=0.5)
    loop = Loop(ctl, T, dt=0.05)
    for inputs, n in segments:
        for cmd in loop.run(inputs, n * loop.dt):
            v, w = norms(cmd)
            assert v <= max_linear * (1 + 1e-12) and w <= max_angular * (1 + 1e-12)
            if inputs == ZERO:
                assert cmd.twist_base == (0.0,) * 6


def test_the_switches_and_rates_are_parameters():
    params = AssistParams(final_idle_s=1.0, finetune_radius_m=0.06, finetune_x_rate_mps=0.02)
    ctl = AssistedController(params=params)
    ctl.select(target())
    assert ctl.step(0.0, ZERO, target().T_base_pregrasp, True).mode is Mode.DIRECTION
    assert ctl.step(0.1, ZERO, on_sphere(r=0.05), True).mode is Mode.FINETUNE  # 0.05 < 0.06
    T = on_sphere(r=0.05)
    twist = ctl.step(0.2, (1, 0, 0), T, True).twist_base
    np.testing.assert_allclose(T[:3, :3].T @ twist[:3], [0.02, 0, 0], atol=1e-15)
    assert ctl.step(1.2, ZERO, T, True).mode is Mode.FINAL  # 1 s after the last input


@pytest.mark.parametrize("field, value", [("final_idle_s", 0.0), ("max_linear_speed_mps", float("nan")),
                                          ("velocity_deadman_s", 0.01)])
def test_bad_assist_parameters_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        AssistParams(**{field: value})
