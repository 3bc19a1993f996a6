"""Every constant of the assisted velocity control (dissertation sec. 7.2).

Each value names the equation or passage it comes from. Where sec. 7.2 gives no number, the value
is marked [choice] and the comment says why it was chosen. SI units throughout. The rates, limits
and switching thresholds an operator may tune (how the control feels to its user) are the fields
of :class:`AssistParams` at the end: the motion service's ``[assist]`` settings.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

from services.core.gripper import GRIPPER

# --- the virtual sphere and the object frame {O} (eqs 7.3, 7.6, 7.7) ----------------------------
GAMMA_RAD = math.radians(30.0)
"""gamma of eq. (7.6): {O} is B translated to the object point, turned by alpha about z (eq. 7.7)
and then by gamma about the new y; "set to be 30 deg in this work" (sec. 7.2). It tilts the
sphere's poles out of the dexterous workspace (Figs 7.6, 7.7)."""

MIN_HORIZONTAL_DISTANCE_M = 0.01
"""[choice] Eq. (7.7) divides by sqrt(x_o^2 + y_o^2): alpha is undefined for an object point on
the base's z axis and ill-conditioned near it. Below 1 cm a millimetre of depth noise would swing
alpha by more than 5 deg, and such a point is inside the arm's own column anyway: refused."""

# --- pre-grasp mode ------------------------------------------------------------------------------
DEPTH_WINDOW_PX = 5
"""[choice] When the selected pixel has no depth reading (0 or NaN, common at object edges on a
D435), the median of the valid depths in the 5 x 5 window around it is used; none valid: refused."""

# --- "other object points above the selected point" -> side grasp (sec. 7.2) -----------------
ABOVE_RADIUS_M = GRIPPER.stroke_m / 2 + GRIPPER.finger_thickness_m
"""[choice] A point lies "above" the selected point when it is within this horizontal distance
of it (and higher by ABOVE_MARGIN_M): the vertical cylinder that an open 2F-85 sweeps when it
comes straight down on the point (the outer faces of its open fingers, 42.5 + 10 = 52.5 mm from
the centre). Anything in it would be hit by a top-down approach."""
ABOVE_MARGIN_M = 0.02
"""[choice] ... and more than 2 cm higher than it: well above D435 depth noise at arm's length
(a few mm) and a slightly uneven or sloped top face, and the height of the "thin flat" objects
(under 2 cm, DESIGN.md) that should be taken from the top."""
ABOVE_MIN_POINTS = 10
"""[choice] ... and at least 10 such points: a few flying pixels at a depth edge do not turn a
top-down grasp into a side grasp; a real obstacle of 1 cm^2 at 0.5 m covers ~150 pixels."""


# --- what an operator may tune (settings of the motion service) ------------------------------------


@dataclass(frozen=True)
class AssistParams:
    """The assisted velocity control's rates, limits, switches and loop timing; ``[assist]`` in the
    motion service's settings. Every field is a positive number."""

    direction_phi_rate_radps: float = 0.1
    """d(phi)/dt = c1 x 0.1 rad/s (eq. 7.2)."""
    direction_theta_rate_radps: float = 0.1
    """d(theta)/dt = c2 x 0.1 rad/s (eq. 7.2)."""
    direction_r_rate_mps: float = 0.015
    """dr/dt = c3 x 0.015 m/s (eq. 7.2); c3 = -1 shrinks r, i.e. moves the gripper towards the object."""
    finetune_radius_m: float = 0.04
    """Grasp-direction -> finetuning when r < 0.04 m ("0.04m is used in this work", after eq. 7.18). r is
    measured from the origin of G, which is 0.04 m behind the fingertips (services/core/gripper.py,
    fingertip_z_m): the switch happens when the fingertips reach the selected point."""
    final_idle_s: float = 3.0
    """Finetuning -> final stage after 3 s without user input (after eq. 7.19)."""
    finetune_x_rate_mps: float = 0.01
    """v_x of G along its own x (closing direction) = c1 x 0.01 m/s (eq. 7.19)."""
    finetune_y_rate_mps: float = 0.01
    """v_y of G along its own y (finger width) = c2 x 0.01 m/s (eq. 7.19)."""
    finetune_roll_rate_radps: float = 0.07
    """w_z of G about its own z (approach) = c3 x 0.07 rad/s (eq. 7.19)."""
    final_depth_rate_mps: float = 0.01
    """[choice] The third channel "finetunes the grasp depth" in the final stage; the text gives no rate. 0.01
    m/s is the finetuning mode's planar rate (eq. 7.19): depth is also a finetuning motion, and it keeps the
    same feel. Sign as in eq. (7.2): c3 = -1 goes deeper (towards the object)."""
    max_linear_speed_mps: float = 0.05
    """[choice] |v| of G is never above this. The largest eq. (7.2) speed at the pre-grasp radius is 0.021 m/s
    and eq. (7.19)'s is 0.014 m/s, so the limit only acts when the user backs far out (the direction mode's
    tangential speed grows with r) and in the pre-grasp move. 5 cm/s is a tenth of the arm's Cartesian limit
    (services/sim/world.py, 0.5 m/s) and slow enough to stop within a deadman period near a person. The
    twist is scaled as a whole, so its direction (a rotation about the object point in the direction mode)
    is kept."""
    max_angular_speed_radps: float = 0.2
    """[choice] |w| of G is never above this. Eq. (7.2) gives at most 0.14 rad/s (both channels at once) and
    eq. (7.19) 0.07 rad/s, so only the pre-grasp move reaches it."""
    pregrasp_gain_per_s: float = 1.0
    """[choice] The pre-grasp move is a proportional servo, twist = gain x (pose error), capped by the speed
    limits above: far away it moves at the cap in a straight line, near the pose it slows down with a 1 s
    time constant so it settles without overshoot on a velocity-controlled arm."""
    pregrasp_position_tol_m: float = 0.005
    """[choice] The pre-grasp pose counts as reached within 5 mm (the text says only that the mode switches
    "right after the robot gripper moves close to the object with the pre-grasp pose"): a 5 % change of the
    sphere's 0.1 m radius, far from the 0.04 m switch."""
    pregrasp_angle_tol_rad: float = math.radians(3.0)
    """[choice] ... and within 3 deg of its orientation (the gripper then points within 3 deg of the object
    point; the direction mode keeps whatever offset is left)."""
    cursor_rate_px_s: float = 150.0
    """[choice] Before a point is selected, c1 and c2 move a cursor over the image ("two degrees of freedom for
    moving to the point of interest in the GUI display and one input for confirmation", sec. 7.2). 150 px/s
    crosses a 640 px image in about 4 s and moves 1.5 px per 10 ms step."""
    cursor_max_step_s: float = 0.1
    """[choice] The cursor integrates at most this much time per step, so a late step (a stalled input stream)
    does not make the cursor jump."""
    control_hz: float = 20.0
    """[choice] Rate of the control loop of the motion service: the operator's device sends inputs at
    10 Hz or more, and a step is cheap."""
    velocity_deadman_s: float = 0.25
    """[choice] Deadman of each velocity command: a few control periods, so one late step does not
    brake, short enough that a dead link stops the arm within a quarter second."""
    input_timeout_s: float = 0.3
    """[choice] Inputs older than this count as released: the operator's device sends them at 10 Hz or
    more, so three missed samples mean the device or its link is gone."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{f.name} must be a finite number > 0, got {value}")
        if self.velocity_deadman_s < 1.0 / self.control_hz:
            raise ValueError(f"velocity_deadman_s ({self.velocity_deadman_s}) must be at least one control period "
                             f"(1 / control_hz = {1.0 / self.control_hz:g} s), or the arm brakes between steps")


DEFAULT_ASSIST = AssistParams()
