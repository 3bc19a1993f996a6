"""The Robotiq 2F-85 geometry: the one place every service (sim, detect, refine, motion) reads it from.

All values are in the gripper frame G of Fig. 3.3/6.1 (DESIGN.md "Frames and units"):
z = approach direction, x = closing direction, y = along the finger width; SI units (m, N, kg).
The origin of G is where the dissertation puts it: between the fingers, ``palm_z_m`` in front of the
palm and ``fingertip_z_m`` behind the fingertips, so that the grasp region of eq. (6.8) spans
exactly the space between palm and fingertips (z from -0.032 to 0.04).

Sources are marked on each value:
  [diss. x.y]  the dissertation, section x.y;
  [data sheet] the Robotiq 2F-85 product data sheet;
  [choice]     not given by either; chosen to fit a 2F-85 and said why.

The fingers are modelled as two parallel slides (the real 2F-85 is a linkage whose fingertips
also move along z with the opening; the dissertation notes this in sec. 8.3.2 - the slide model
keeps the fingertip depth constant, which is what the refinement's g_fz assumes).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in frame G, by its lower and upper corners (metres)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    @property
    def center(self) -> np.ndarray:
        return (np.asarray(self.lo) + np.asarray(self.hi)) / 2

    @property
    def half_size(self) -> np.ndarray:
        return (np.asarray(self.hi) - np.asarray(self.lo)) / 2

    def corners(self) -> np.ndarray:
        """(8, 3) corner points in G; corner i takes hi where bit 2 (x), bit 1 (y), bit 0 (z) of i is set."""
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        idx = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)])
        return np.where(idx == 1, hi, lo)

    def contains(self, points_G: np.ndarray) -> np.ndarray:
        """Boolean mask of the (N, 3) points in G that lie inside the box."""
        p = np.asarray(points_G)
        return np.all((p >= self.lo) & (p <= self.hi), axis=-1)


#: The 12 edges of a box as pairs of indices into :meth:`Box.corners` (corners one bit apart).
BOX_EDGES = tuple((i, i | bit) for i in range(8) for bit in (1, 2, 4) if not i & bit)


@dataclass(frozen=True)
class Gripper2F85:
    # --- stroke and fingers -------------------------------------------------------------------
    stroke_m: float = 0.085
    """Largest opening between the finger pads [data sheet: 85 mm stroke]."""
    finger_width_m: float = 0.022
    """Finger (pad) width along y [data sheet: 22 mm pads; equals h_gr of diss. 6.1.1]."""
    finger_thickness_m: float = 0.010
    """g_fw: finger thickness along x, pad plus finger link [choice: ~10 mm as on a 2F-85 fingertip]."""
    palm_z_m: float = 0.032
    """g_pz: distance from the palm to the origin of G along z; the palm is the plane z = -g_pz
    [choice: = -z_gr1 of diss. 6.1.1, so the grasp region starts at the palm]."""
    fingertip_z_m: float = 0.040
    """g_fz: z of the fingertips in G [choice: = z_gr2 of diss. 6.1.1, so the grasp region ends at the tips]."""
    min_pinched_wall_m: float = 0.015
    """The narrowest the pads may close on a wall with one finger inside the object's opening (a cup's
    or a bowl's rim), the finger pad's reach on a wall [choice: 1.5 finger thicknesses g_fw]. The
    straight 22 mm pads meet a curved wall at the wall's thickness plus its sagitta over the pad
    (1.8 mm on a 35 mm cup): 3 mm cups and 5 mm mugs close at 8-12 mm between the pads as the
    refinement's silhouettes measure them, and such a pinch tilts and drags an object whose mass hangs
    off to one side (issue 13, defect 6: tilt 0.2 -> 5.1 mm); a bowl's flaring rim closes at 20 mm
    and more and may be pinched."""

    # --- grasp region and refinement ROIs (dissertation values) -------------------------------
    grasp_region_width_m: float = 0.085
    """w_gr, along x [diss. 6.1.1, eq. 6.8]."""
    grasp_region_height_m: float = 0.022
    """h_gr, along y [diss. 6.1.1, eq. 6.8]."""
    grasp_region_z_min_m: float = -0.032
    """z_gr1 [diss. 6.1.1, eq. 6.8]."""
    grasp_region_z_max_m: float = 0.040
    """z_gr2 [diss. 6.1.1, eq. 6.8]."""
    contact_center_z_m: float = 0.03
    """d_c: z of the contact-center frame in G, for Contact-GraspNet poses and the 2F-85 [diss. 6.1, eq. 6.7]."""
    desired_grasp_depth_m: float = 0.03
    """d_gd: how far the fingertips should reach past the object's nearest point [diss. 6.3, eq. 6.23]."""
    pitch_yaw_roi_width_m: float = 0.1
    """w_pyroi, the x extent of the pitch/yaw refinement ROI [diss. 6.1.1, eq. 6.9]."""
    pitch_yaw_roi_z_max_m: float = 0.06
    """z_pyroi, the upper z limit of the pitch/yaw refinement ROI [diss. 6.1.1, eq. 6.9]."""

    # --- bodies behind the fingers (collision boxes of Fig. 7.3) ------------------------------
    housing_size_m: tuple[float, float, float] = (0.090, 0.060, 0.100)
    """x, y, z size of the gripper housing behind the palm [choice: a 2F-85 body is about
    90 x 60 mm across and 100 mm from coupling to palm]."""
    forearm_size_m: tuple[float, float, float] = (0.090, 0.090, 0.200)
    """x, y, z size of the forearm collision box behind the housing [choice: the wrist and
    bracelet of a Kinova Gen3, about 90 mm across, the last 200 mm of the arm]."""

    # --- actuation ----------------------------------------------------------------------------
    grip_force_min_n: float = 20.0
    """Smallest settable grip force [data sheet: 20 to 235 N]."""
    grip_force_max_n: float = 235.0
    """Largest settable grip force [data sheet]."""
    grip_force_default_n: float = 20.0
    """Grip force used unless a command says otherwise [choice: the gentlest setting, as for
    household objects; DESIGN.md measured outcomes stable from 5 to 40 N]."""
    closing_speed_mps: float = 0.10
    """Closing speed of the opening width [choice inside the data sheet's 20 to 150 mm/s]."""
    mass_kg: float = 0.925
    """Gripper mass [data sheet]."""

    # --- derived values -----------------------------------------------------------------------
    @property
    def finger_length_m(self) -> float:
        """g_fl: from the palm to the fingertips along z."""
        return self.palm_z_m + self.fingertip_z_m

    @property
    def finger_travel_m(self) -> float:
        """Travel of each finger from open to closed (the two move symmetrically)."""
        return self.stroke_m / 2

    def grasp_region(self) -> Box:
        """V_gr of eq. (6.8)."""
        w, h = self.grasp_region_width_m / 2, self.grasp_region_height_m / 2
        return Box((-w, -h, self.grasp_region_z_min_m), (w, h, self.grasp_region_z_max_m))

    def pitch_yaw_roi(self) -> Box:
        """V_roi of eq. (6.9)."""
        w, h = self.pitch_yaw_roi_width_m / 2, self.grasp_region_height_m / 2
        return Box((-w, -h, self.grasp_region_z_min_m), (w, h, self.pitch_yaw_roi_z_max_m))

    def finger_box(self, side: int, width_m: float | None = None) -> Box:
        """The finger at ``side`` = +1 (+x) or -1 (-x) for an opening ``width_m`` (default: open)."""
        if side not in (1, -1):
            raise ValueError(f"side must be +1 or -1, got {side!r}")
        inner = (self.stroke_m if width_m is None else width_m) / 2
        x0, x1 = sorted((side * inner, side * (inner + self.finger_thickness_m)))
        h = self.finger_width_m / 2
        return Box((x0, -h, -self.palm_z_m), (x1, h, self.fingertip_z_m))

    def housing_box(self) -> Box:
        sx, sy, sz = self.housing_size_m
        return Box((-sx / 2, -sy / 2, -self.palm_z_m - sz), (sx / 2, sy / 2, -self.palm_z_m))

    def forearm_box(self) -> Box:
        sx, sy, sz = self.forearm_size_m
        z_top = -self.palm_z_m - self.housing_size_m[2]
        return Box((-sx / 2, -sy / 2, z_top - sz), (sx / 2, sy / 2, z_top))

    def collision_boxes(self, width_m: float | None = None) -> dict[str, Box]:
        """Every box the refinement checks for points (sec. 6.2) and the GUI draws (Fig. 7.3)."""
        return {
            "finger_pos_x": self.finger_box(+1, width_m),
            "finger_neg_x": self.finger_box(-1, width_m),
            "housing": self.housing_box(),
            "forearm": self.forearm_box(),
        }


#: The gripper every service uses.
GRIPPER = Gripper2F85()
