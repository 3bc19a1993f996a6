"""Assisted velocity control (dissertation sec. 7.2): grasp with three inputs.

When autonomy fails (path b2 of Fig. 7.1), or whenever you prefer, you drive the gripper with three
input channels c1, c2, c3, each -1, 0 or +1 (three pairs of keys, a 3-axis joystick, ...). The control
has four modes and switches between them by itself; what each channel does depends on the mode.
The current mode and a one-line hint are always shown.

| mode | c1 | c2 | c3 | leaves the mode when |
|---|---|---|---|---|
| **pregrasp**, no point yet | move the cursor left (-) / right (+) | move the cursor up (-) / down (+) | + confirms the point under the cursor (or click / touch it) | a point is confirmed: the pre-grasp pose is computed |
| **pregrasp**, point selected | (nothing) | (nothing) | hold + to move to the pre-grasp pose; - cancels the point | the pre-grasp pose is reached -> **direction** |
| **direction** (virtual sphere) | go around the object (phi, 0.1 rad/s): + counterclockwise seen from above | tilt over the object (theta, 0.1 rad/s): + from top-down towards a side grasp | - approach / + back off (r, 0.015 m/s) | r < 0.04 m -> **finetune** |
| **finetune** | slide along the closing direction x (0.01 m/s) | slide along the finger width y (0.01 m/s) | roll about the approach axis (0.07 rad/s) | 3 s without any input -> **final** |
| **final** | + close / - open the gripper | back to **finetune** | - deeper / + back out along the approach (0.01 m/s) | c2 |

* **Pre-grasp.** The selected pixel is de-projected with the camera's depth to the object point. The
  gripper goes 0.1 m away from it, top-down, or from the side (horizontally, from the arm's side)
  when other points lie above the selected one: more than 2 cm higher and within 52.5 mm
  horizontally, where an open gripper coming straight down would hit them.
* **Direction.** The gripper stays on a virtual sphere around the object point and keeps pointing
  at it; you only choose the direction and the distance. c1 and c2 turn the gripper about the
  object point, c3 changes the sphere's radius. The sphere's poles, where c1 would do nothing, are
  tilted 30 deg out of reach, beyond the object. The gripper turns exactly about the object point
  and does not roll; its angular rates are derived from eq. 7.10 rather than taken from
  eqs 7.13-7.17 as printed, which would let it drift off the point (see ``sphere.py``).
* **Finetune.** Small moves in the plane across the approach direction, in the gripper's own axes.
* **Final.** Set the depth and close the gripper; c2 if you want to finetune again.

Safety rules, in every mode: no input means no motion (also the pre-grasp move runs only while you
hold c3 +); after any mode switch a key that is still held does nothing until you release it, so a
held key never takes on the next mode's meaning; speed never exceeds 0.05 m/s and 0.2 rad/s.

Code: ``controller.AssistedController.step(t_s, (c1, c2, c3), T_base_gripper, gripper_open)``
returns a ``Command`` (twist of G in B, or a gripper request, the mode, the switches and why);
``pregrasp.pregrasp_target`` turns a selected pixel into the pre-grasp target; ``sphere`` holds
the object frame and the Jacobians of eqs 7.6-7.18; ``params`` every constant. No Zenoh here.
"""
from .checks import AssistedInputError
from .params import DEFAULT_ASSIST, AssistParams
from .controller import NOTES, AssistedController, Command, Mode, SphereCoordinates, Switch, bound_twist
from .pregrasp import PregraspTarget, deproject_image, deproject_pixel, points_above, pregrasp_pose, pregrasp_target
from .sphere import ObjectFrame, angular_jacobian, angular_jacobian_printed, gripper_pose, jacobian, linear_jacobian

__all__ = [
    "DEFAULT_ASSIST",
    "AssistParams",
    "AssistedController", "AssistedInputError", "Command", "Mode", "NOTES", "ObjectFrame", "PregraspTarget",
    "SphereCoordinates", "Switch", "angular_jacobian", "angular_jacobian_printed", "bound_twist",
    "deproject_image", "deproject_pixel", "gripper_pose", "jacobian", "linear_jacobian", "points_above",
    "pregrasp_pose", "pregrasp_target",
]
