"""The simulated world: a table, objects, a floating 2F-85 gripper on a mocap weld, an eye-in-hand camera.

``SimWorld`` is the driver API the Zenoh wiring calls; it knows nothing of Zenoh. Commands are
validated before anything changes: a bad one raises :class:`CommandError` and nothing moves.
The wrist is a free body welded to a mocap target whose pose this module drives in Cartesian space
under the speed and acceleration limits of the arm description (``services/core/arm.py``), so a
7-DoF arm can later replace it behind the same calls. The arm state is the wire's
``schemas.driver.ArmState``, built once here.

Frames: base B = MuJoCo world (z up, the table top at z = TABLE_TOP_Z_M); gripper G (z approach,
x closing, y along the finger width) = the frame of the ``hand`` body; camera optical frame C.
"""
from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field, replace
from typing import Sequence

import mujoco
import numpy as np

from schemas.driver import ArmState
from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Pose
from services.core.arm import TABLE_TOP_Z_M, ArmDescription, pose_problem
from services.core.gripper import GRIPPER, Gripper2F85
from schemas.sensing import Intrinsics
from services.core.frames import RGBD
from services.sim.camera import (BACKGROUND_ID, D435_COLOR_640x480, R_MJCAM_OPTICAL, ROBOT_ID, DepthNoise,
                                 Renderer, T_gripper_cam_default, check_renderable)
from services.sim.objects import Geom, MeshObject, ObjectSpec, make_object

TABLE_CENTER_XY_M = (0.5, 0.0)
TABLE_HALF_SIZE_M = (0.35, 0.5)       # [choice] a 0.7 x 1.0 m table in front of the arm
CAMERA_NAME = "hand"
#: The frames' source: the simulated world stands in for the camera driver (schemas.sensing.RGBDFrame).
CAMERA_SOURCE = "camera"
CAMERA_FPS = 30.0                     # [data sheet] D435 frame rate: the spacing of a capture burst
TIMESTEP_S = 0.002                    # DESIGN.md: outcomes stable at 1 or 2 ms
FINGER_KP = 1000.0                    # DESIGN.md: position actuator gain that grasped well
SETTLE_SPEED_MPS = 2e-3               # objects slower than this (and ...)
SETTLE_ANGULAR_RPS = 2e-2             # ... turning slower than this are at rest
SETTLE_HOLD_S = 0.1                   # for this long
SETTLE_MAX_S = 3.0
DROP_HEIGHT_M = 0.003                 # objects are spawned this far above their rest height
MAX_OBJECTS = 12                      # [choice] objects per scene
MAX_BURST_FRAMES = 30                 # [choice] one second of frames at most per capture
PLACE_CLEARANCE_M = 0.01             # [choice] gap between objects in a random scene
PROTECTIVE_STOP_N = 30.0              # [choice] external force on the wrist that stops a motion, as a
                                      # collision-detecting arm does (a held 0.6 kg bottle weighs 6 N)
PROTECTIVE_STOP_S = 0.006             # [choice] ... for this long (3 steps): an arm's collision detection filters
                                      # its torque estimate; a 2 ms spike as a held object leaves the table is no hit


class CommandError(ValueError):
    """A command the world refuses (non-finite, out of the workspace, out of the stroke, ...).
    Raised before anything changes: nothing moves."""


@dataclass(frozen=True)
class ObjectState:
    """Ground truth of one object, for evaluation only (no service may plan with it)."""

    instance_id: int
    name: str
    class_name: str
    category: str
    T_base_obj: np.ndarray              # body frame O in B (4x4)
    card_corners_base: np.ndarray       # (4, 3) corners of the virtual localization card (sec. 8.3.1)
    bounds_base: np.ndarray             # (2, 3) axis-aligned bounds lo, hi in B
    twist_base: np.ndarray              # (6,) linear and angular velocity in B


# ------------------------------------------------------------------------------------------------
# MJCF


def mjcf_numbers(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in np.ravel(values))


def scene_specs(seed: int, objects: Sequence[str | ObjectSpec],
                user_objects: dict[str, MeshObject] | None = None) -> list[ObjectSpec]:
    """The objects of ``SimWorld.reset(seed, objects)``, their parameters drawn from ``seed`` as there
    (so that a known-object database can hold the very objects of a seeded scene)."""
    ss_objects = np.random.SeedSequence(int(seed)).spawn(3)[0]
    try:
        return [o if isinstance(o, ObjectSpec) else make_object(o, np.random.default_rng(ss), user_objects)
                for o, ss in zip(objects, ss_objects.spawn(len(objects)))]
    except (KeyError, ValueError) as exc:        # unknown name, unreadable mesh
        raise CommandError(exc.args[0]) from exc


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


def object_geom_xml(g: Geom, name: str, rgba, friction: float, mesh_prefix: str, material: str | None = None) -> str:
    """One geom of an object body; ``material`` (a name in the MJCF's assets) adds a texture or shine."""
    # priority="1": the object's friction, not the table's or the pads', governs all its contacts.
    attrs = [f'name="{name}"', f'type="{g.type}"', f'rgba="{mjcf_numbers(rgba)}"',
             f'friction="{friction:.4g} 0.005 0.0001"', 'priority="1"']
    if material is not None:
        attrs.append(f'material="{material}"')
    if g.fromto is not None:
        attrs += [f'fromto="{mjcf_numbers(g.fromto)}"', f'size="{mjcf_numbers(g.size)}"']
    elif g.type == "mesh":
        attrs.append(f'mesh="{mesh_prefix}{g.mesh}"')
    else:
        attrs += [f'size="{mjcf_numbers(g.size)}"', f'pos="{mjcf_numbers(g.pos)}"', f'quat="{mjcf_numbers(g.quat_wxyz)}"']
    if g.role == "visual":
        attrs += ['group="1"', 'contype="0"', 'conaffinity="0"', 'density="0"']
    elif g.role == "collision":
        attrs.append('group="3"')
    return f"<geom {' '.join(attrs)}/>"


def _box_xml(name: str, box, rgba: str, extra: str = "") -> str:
    return f'<geom name="{name}" type="box" size="{mjcf_numbers(box.half_size)}" pos="{mjcf_numbers(box.center)}" rgba="{rgba}" {extra}/>'


def geom_maps(m: mujoco.MjModel, n_objects: int) -> tuple[np.ndarray, np.ndarray]:
    """Per geom of a :func:`build_mjcf` model, and at index -1 (no geom: the background): its
    instance id (0 background, ROBOT_ID, k + 1 for object k) and its surface albedo luma."""
    robot_bodies = {m.body(n).id for n in ("hand", "finger_pos_x", "finger_neg_x")}
    obj_body = [m.body(f"obj{k}").id for k in range(n_objects)]
    instance = np.full(m.ngeom, BACKGROUND_ID, dtype=np.int32)
    for g in range(m.ngeom):
        b = m.geom_bodyid[g]
        if b in robot_bodies:
            instance[g] = ROBOT_ID
        elif b in obj_body:
            instance[g] = obj_body.index(b) + 1
    luma = m.geom_rgba[:, :3] @ np.array([0.2126, 0.7152, 0.0722])
    return np.r_[instance, BACKGROUND_ID], np.r_[luma, 1.0]


def build_mjcf(objects: Sequence[ObjectSpec], T_base_gripper: np.ndarray, gripper: Gripper2F85 = GRIPPER,
               T_gripper_cam: np.ndarray | None = None, intrinsics: Intrinsics = D435_COLOR_640x480,
               timestep_s: float = TIMESTEP_S) -> str:
    """The whole scene as MJCF. Objects are spawned at the origin; ``SimWorld`` places them."""
    T_gc = T_gripper_cam_default() if T_gripper_cam is None else T_gripper_cam
    p_home, q_home = T_base_gripper[:3, 3], _quat_wxyz(T_base_gripper[:3, :3])
    travel, force = gripper.finger_travel_m, gripper.grip_force_max_n
    assets, bodies = [], []
    for k, spec in enumerate(objects):
        for key, mesh in spec.meshes.items():
            # A visual mesh (faces, density 0) needs no volume: "shell" lets a flat or open one compile.
            face = (f' face="{mjcf_numbers(mesh.faces.astype(int))}" inertia="shell"' if mesh.faces is not None
                    else "")
            assets.append(f'<mesh name="obj{k}_{key}" vertex="{mjcf_numbers(mesh.vertices_m)}"{face}/>')
        geoms = "\n      ".join(object_geom_xml(g, f"obj{k}_g{i}", spec.rgba, spec.friction, f"obj{k}_")
                                for i, g in enumerate(spec.geoms))
        bodies.append(f'<body name="obj{k}" pos="0 0 {-1 - k}"><freejoint name="obj{k}"/>\n      {geoms}\n    </body>')

    fingers = []
    for side, name in ((+1, "finger_pos_x"), (-1, "finger_neg_x")):
        box = gripper.finger_box(side)
        fingers.append(f"""
      <body name="{name}" pos="0 0 0" gravcomp="1">
        <joint name="{name}" type="slide" axis="{-side} 0 0" range="0 {travel:.6g}" armature="0.01" damping="1"/>
        <inertial pos="{mjcf_numbers(box.center)}" mass="0.05" diaginertia="2e-5 2e-5 1e-5"/>
        {_box_xml(name, box, "0.15 0.15 0.15 1", 'friction="1 0.005 0.0001"')}
      </body>""")
    cam_pos, cam_quat = T_gc[:3, 3], _quat_wxyz(T_gc[:3, :3] @ R_MJCAM_OPTICAL)
    cam_box_center = cam_pos - np.array([0, 0, 0.0125])
    tx, ty = TABLE_CENTER_XY_M
    hx, hy = TABLE_HALF_SIZE_M
    return f"""<mujoco model="hitl_sim">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep_s:.6g}" cone="elliptic" impratio="10" integrator="implicitfast">
    <flag multiccd="enable"/>
  </option>
  <statistic extent="1" center="0.5 0 0.1"/>
  <visual>
    <global offwidth="{intrinsics.width_px}" offheight="{intrinsics.height_px}"/>
    <map znear="0.01" zfar="20"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.05 0.05 0.05"/>
  </visual>
  <default><geom condim="4" friction="0.6 0.005 0.0001" solref="0.004 1" solimp="0.95 0.99 0.001"/></default>
  <asset>
    {chr(10).join(assets)}
  </asset>
  <worldbody>
    <light directional="true" pos="0.5 0 2" dir="0.2 0.1 -1" diffuse="0.45 0.45 0.45" castshadow="false"/>
    <geom name="floor" type="plane" size="3 3 0.1" pos="0 0 {TABLE_TOP_Z_M - 0.75}" rgba="0.45 0.45 0.45 1"/>
    <geom name="table" type="box" size="{hx} {hy} 0.02" pos="{tx} {ty} {TABLE_TOP_Z_M - 0.02}" rgba="0.62 0.5 0.38 1"/>
    <body name="wrist_target" mocap="true" pos="{mjcf_numbers(p_home)}" quat="{mjcf_numbers(q_home)}"/>
    <body name="hand" pos="{mjcf_numbers(p_home)}" quat="{mjcf_numbers(q_home)}" gravcomp="1">
      <freejoint name="hand"/>
      <inertial pos="0 0 -0.1" mass="1.0" diaginertia="0.004 0.004 0.002"/>
      {_box_xml("housing", gripper.housing_box(), "0.2 0.2 0.22 1")}
      {_box_xml("forearm", gripper.forearm_box(), "0.3 0.3 0.32 1")}
      <geom name="camera_body" type="box" size="0.045 0.0125 0.0125" pos="{mjcf_numbers(cam_box_center)}" rgba="0.1 0.1 0.1 1"
            contype="0" conaffinity="0"/>
      <camera name="{CAMERA_NAME}" pos="{mjcf_numbers(cam_pos)}" quat="{mjcf_numbers(cam_quat)}" fovy="{intrinsics.fovy_deg:.6g}"/>
      {"".join(fingers)}
    </body>
    {chr(10).join(bodies)}
  </worldbody>
  <contact><exclude body1="finger_pos_x" body2="finger_neg_x"/></contact>
  <equality>
    <weld body1="wrist_target" body2="hand" relpose="0 0 0 1 0 0 0" solref="0.01 1"/>
    <joint joint1="finger_neg_x" joint2="finger_pos_x" polycoef="0 1 0 0 0"/>
  </equality>
  <actuator>
    <position name="finger_pos_x" joint="finger_pos_x" kp="{FINGER_KP:.6g}" dampratio="1"
              ctrlrange="0 {travel + 2 * force / FINGER_KP:.6g}" forcerange="-{force:.6g} {force:.6g}"/>
    <position name="finger_neg_x" joint="finger_neg_x" kp="{FINGER_KP:.6g}" dampratio="1"
              ctrlrange="0 {travel + 2 * force / FINGER_KP:.6g}" forcerange="-{force:.6g} {force:.6g}"/>
  </actuator>
</mujoco>
"""


def T_home() -> np.ndarray:
    """Top-down over the table centre, 0.35 m up, closing along y of B (so the camera looks at the table)."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1.0]])  # z_G down, x_G along y_B
    T[:3, 3] = (*TABLE_CENTER_XY_M, TABLE_TOP_Z_M + 0.35)
    return T


# ------------------------------------------------------------------------------------------------
# The driver


@dataclass
class _Motion:
    mode: str = "idle"
    p_target: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q_target: np.ndarray = field(default_factory=lambda: np.array([1.0, 0, 0, 0]))
    speed_mps: float = 0.0
    twist: np.ndarray = field(default_factory=lambda: np.zeros(6))
    deadline_s: float = 0.0
    v: np.ndarray = field(default_factory=lambda: _ZERO3)      # commanded linear velocity, B
    w: np.ndarray = field(default_factory=lambda: _ZERO3)      # commanded angular velocity, B
    at_limit: bool = False
    protective_stop: bool = False
    over_force_s: float = 0.0      # how long the wrist force has been over PROTECTIVE_STOP_N


@dataclass
class _Fingers:
    target_m: float = 0.0          # per-finger travel of the commanded width (0 = open)
    ramp_m: float = 0.0            # the actuator target now: ramps to target_m at the closing speed
    squeeze: bool = False          # after the ramp, push past closed so the force reaches the cap
    force_n: float = GRIPPER.grip_force_default_n


class SimWorld:
    """The simulated camera + arm + gripper, driven through plain method calls.

    Typical use::

        world = SimWorld()
        world.reset(seed=3, objects=["mug", "banana"])
        frames = world.capture(5)
        world.move_to(T_base_gripper, speed_mps=0.2); world.run_until_idle()
        world.gripper("close"); world.run_until_idle()
    """

    def __init__(self, *, gripper: Gripper2F85 = GRIPPER, arm: ArmDescription = ArmDescription(),
                 intrinsics: Intrinsics = D435_COLOR_640x480, noise: DepthNoise = DepthNoise(),
                 T_gripper_cam: np.ndarray | None = None, timestep_s: float = TIMESTEP_S,
                 user_objects: dict[str, MeshObject] | None = None):
        check_renderable(intrinsics)
        self.gripper_geometry = gripper
        self.arm = arm
        self.intrinsics = intrinsics
        self.noise = noise
        self.T_gripper_cam = T_gripper_cam_default() if T_gripper_cam is None else np.asarray(T_gripper_cam)
        self.timestep_s = timestep_s
        self.user_objects = dict(user_objects or {})
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self.objects: list[ObjectSpec] = []
        self.mjcf = ""
        self.at_rest = False                # whether the last reset's objects came to rest
        self._camera = SnapshotCamera(intrinsics, noise)
        self.scene_count = 0                # scenes built so far: names the model a snapshot belongs to
        self.reset(0, [])                   # an empty table until the first reset

    # --- scene --------------------------------------------------------------------------------
    def reset(self, seed: int, objects: Sequence[str | ObjectSpec], *,
              placement: str = "random", region_half_m: tuple[float, float] = (0.12, 0.15),
              drop_height_m: float = DROP_HEIGHT_M) -> list[ObjectState]:
        """A new scene: objects with parameters drawn from ``seed``, placed without overlap, at rest.

        ``placement``: ``random`` (positions in the region around the table centre, random yaw) or
        ``center`` (one object at the table centre with its frame aligned to B, for trials).
        """
        if placement not in ("random", "center"):
            raise CommandError(f"placement must be 'random' or 'center', got {placement!r}")
        if placement == "center" and len(objects) != 1:
            raise CommandError("placement 'center' takes exactly one object")
        if len(objects) > MAX_OBJECTS:
            raise CommandError(f"at most {MAX_OBJECTS} objects per scene, got {len(objects)}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise CommandError(f"seed must be an integer >= 0, got {seed!r}")
        _, ss_place, ss_sensor = np.random.SeedSequence(int(seed)).spawn(3)
        specs = scene_specs(int(seed), objects, self.user_objects)
        previous = dict(self.__dict__)
        try:
            self._build(specs)
            self._place(np.random.default_rng(ss_place), placement, region_half_m, drop_height_m)
        except CommandError:
            self.__dict__.update(previous)         # the old scene stays as it was
            raise
        self._camera.close()                       # its renderer belonged to the old model
        self.sensor_seed = ss_sensor                # the sensor noise's stream, for a renderer elsewhere
        self._sensor_rng = np.random.default_rng(ss_sensor)
        self.at_rest = self.settle()
        self._card_O = [self._card_in_object_frame(k) for k in range(len(specs))]
        return self.ground_truth()

    def _build(self, specs: list[ObjectSpec]) -> None:
        self.objects = specs
        self.mjcf = build_mjcf(specs, T_home(), self.gripper_geometry, self.T_gripper_cam, self.intrinsics,
                               self.timestep_s)
        m = mujoco.MjModel.from_xml_string(self.mjcf)
        self._obj_body = [m.body(f"obj{k}").id for k in range(len(specs))]
        for b, spec in zip(self._obj_body, specs):
            # Geoms were given shapes, not masses: scale the body to the spec's mass.
            scale = spec.mass_kg / m.body_mass[b]
            m.body_mass[b] = spec.mass_kg
            m.body_inertia[b] *= scale
        self.model, self.data = m, mujoco.MjData(m)
        mujoco.mj_setConst(m, self.data)
        self._hand_body = m.body("hand").id
        self._mocap = m.body("wrist_target").mocapid[0]
        self._weld = 0                                   # the first equality in the MJCF
        self._hand_dof = m.jnt_dofadr[m.joint("hand").id]
        self._finger_qpos = [m.jnt_qposadr[m.joint(n).id] for n in ("finger_pos_x", "finger_neg_x")]
        self._finger_dof = [m.jnt_dofadr[m.joint(n).id] for n in ("finger_pos_x", "finger_neg_x")]
        self._finger_act = [m.actuator(n).id for n in ("finger_pos_x", "finger_neg_x")]
        self._finger_geoms = {m.geom(n).id for n in ("finger_pos_x", "finger_neg_x")}
        self._geom_instance, self._geom_luma = geom_maps(m, len(specs))
        self.scene_count += 1
        self._collision_geoms = [np.flatnonzero((m.geom_bodyid == b) & (m.geom_contype > 0))
                                 for b in self._obj_body]
        self._card_O: list[np.ndarray] = []
        self._motion = _Motion(p_target=T_home()[:3, 3].copy(), q_target=_quat_wxyz(T_home()[:3, :3]))
        self._fingers = _Fingers()
        mujoco.mj_forward(m, self.data)

    def _place(self, rng: np.random.Generator, placement: str, region_half_m, drop_height_m: float) -> None:
        """Random poses in the region, each object at least PLACE_CLEARANCE_M from those placed before it."""
        m, d = self.model, self.data
        center = np.array(TABLE_CENTER_XY_M)
        for k, b in enumerate(self._obj_body):
            z = TABLE_TOP_Z_M - self._bounds(k, world=False)[0, 2] + drop_height_m
            adr = m.jnt_qposadr[m.body_jntadr[b]]
            for _ in range(500):
                if placement == "center":
                    xy, yaw = center, 0.0
                else:
                    xy = center + rng.uniform(-1, 1, 2) * region_half_m
                    yaw = float(rng.uniform(-np.pi, np.pi))
                d.qpos[adr:adr + 3] = (*xy, z)
                d.qpos[adr + 3:adr + 7] = (np.cos(yaw / 2), 0, 0, np.sin(yaw / 2))
                mujoco.mj_kinematics(m, d)
                if self._clear_of_placed(k):
                    break
            else:
                raise CommandError(f"could not place object {k} ({self.objects[k].name}) clear of the others; "
                                   f"use fewer objects or a larger region")
        mujoco.mj_forward(m, d)

    def _clear_of_placed(self, k: int) -> bool:
        m, d = self.model, self.data
        for j in range(k):
            for g1 in self._collision_geoms[k]:
                for g2 in self._collision_geoms[j]:
                    if mujoco.mj_geomDistance(m, d, g1, g2, PLACE_CLEARANCE_M, None) < PLACE_CLEARANCE_M:
                        return False
        return True

    def _bounds(self, k: int, axes: np.ndarray = np.eye(3), world: bool = True) -> np.ndarray:
        """(2, 3) lo, hi of object k's collision geoms along the columns of ``axes``, in B or in its frame O."""
        m, d = self.model, self.data
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for g in self._collision_geoms[k]:
            R, p = (d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g]) if world else (_mat(m.geom_quat[g]), m.geom_pos[g])
            for i in range(3):
                a, b = _geom_interval(m, g, R, p, axes[:, i])
                lo[i], hi[i] = min(lo[i], a), max(hi[i], b)
        return np.stack([lo, hi])

    def _T_base_obj(self, k: int) -> np.ndarray:
        b = self._obj_body[k]
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[b].reshape(3, 3)
        T[:3, 3] = self.data.xpos[b]
        return T

    def _card_in_object_frame(self, k: int) -> np.ndarray:
        """The localization card (sec. 8.3.1): the object's footprint at rest, on the table, fixed to the object.

        Its axes follow the object's x axis projected on the table; its size is the footprint of the
        object's bounds in those axes. Returned as 4 corners in the object frame O.
        """
        T = self._T_base_obj(k)
        x = T[:3, 0] * [1, 1, 0]
        x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-6 else np.array([1.0, 0, 0])
        R_card = np.column_stack([x, np.cross([0, 0, 1.0], x), [0, 0, 1.0]])
        lo, hi = self._bounds(k, R_card)
        corners_card = np.array([[lo[0], lo[1], 0], [hi[0], lo[1], 0], [hi[0], hi[1], 0], [lo[0], hi[1], 0]])
        corners_base = corners_card @ R_card.T + [0, 0, TABLE_TOP_Z_M]
        return (corners_base - T[:3, 3]) @ T[:3, :3]

    def settle(self, max_s: float = SETTLE_MAX_S) -> bool:
        """Step until every object has been at rest for SETTLE_HOLD_S; False if max_s ran out first."""
        chunk = 5                                          # check every 10 ms: the check costs more than a step
        still, need = 0, int(round(SETTLE_HOLD_S / self.timestep_s / chunk))
        for _ in range(int(round(max_s / self.timestep_s / chunk))):
            self._advance(chunk)
            still = still + 1 if self._objects_at_rest() else 0
            if still >= need:
                return True
        return False

    def _objects_at_rest(self) -> bool:
        for b in self._obj_body:
            v = self.data.cvel[b]  # (angular, linear) at the body's subtree COM frame
            if np.linalg.norm(v[3:]) > SETTLE_SPEED_MPS or np.linalg.norm(v[:3]) > SETTLE_ANGULAR_RPS:
                return False
        return True

    def ground_truth(self) -> list[ObjectState]:
        """Object poses, cards and bounds, for evaluation only."""
        out = []
        for k, spec in enumerate(self.objects):
            T = self._T_base_obj(k)
            vel = np.zeros(6)
            mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_BODY, self._obj_body[k], vel, 0)
            card = self._card_O[k] if k < len(self._card_O) else np.zeros((4, 3))   # set once at rest
            out.append(ObjectState(k + 1, spec.name, spec.class_name, spec.category, T,
                                   card @ T[:3, :3].T + T[:3, 3], self._bounds(k),
                                   np.r_[vel[3:], vel[:3]]))
        return out

    # --- time ---------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return float(self.data.time)

    def step(self, dt_s: float) -> None:
        """Advance the simulation by dt_s (rounded to whole physics steps)."""
        if not np.isfinite(dt_s) or dt_s < 0:
            raise CommandError(f"dt_s must be a finite number >= 0, got {dt_s!r}")
        self._advance(int(round(dt_s / self.timestep_s)))

    def run_until_idle(self, timeout_s: float = 10.0) -> bool:
        """Step until the arm and the gripper have stopped; False if timeout_s (sim time) ran out."""
        steps_left = int(round(timeout_s / self.timestep_s))
        while steps_left > 0:
            if self._control_needed():
                self._advance(1)
                steps_left -= 1
            elif self._fingers_moving():
                self._advance(min(5, steps_left))          # coasting to a stop: nothing to command
                steps_left -= 5
            else:
                return True
        return not (self._control_needed() or self._fingers_moving())

    def _advance(self, n_steps: int) -> None:
        m, d = self.model, self.data
        for i in range(n_steps):
            if not self._control_needed():
                mujoco.mj_step(m, d, n_steps - i)          # nothing commanded changes: let MuJoCo run
                return
            self._control(self.timestep_s)
            mujoco.mj_step(m, d)

    def _control_needed(self) -> bool:
        mo, f = self._motion, self._fingers
        return mo.mode != "idle" or any(mo.v) or any(mo.w) or f.ramp_m != self._ramp_goal()

    def _fingers_moving(self) -> bool:
        return bool(np.abs(self.data.qvel[self._finger_dof]).max() > 2e-3)

    # --- arm commands -------------------------------------------------------------------------
    def move_to(self, T_base_gripper: np.ndarray, speed_mps: float | None = None) -> None:
        """Move the gripper frame G in a straight line to T_base_gripper (4x4), at most speed_mps."""
        T = self.check_pose(T_base_gripper)
        lim = self.arm
        speed = lim.max_speed_mps if speed_mps is None else speed_mps
        if not np.isfinite(speed) or not 0 < speed <= lim.max_speed_mps:
            raise CommandError(f"speed_mps must be in (0, {lim.max_speed_mps}], got {speed_mps!r}")
        mo = self._motion
        mo.mode, mo.speed_mps, mo.at_limit, mo.protective_stop = "pose", float(speed), False, False
        mo.p_target, mo.q_target = T[:3, 3].copy(), _quat_wxyz(T[:3, :3])

    def set_velocity(self, twist_base: Sequence[float], deadman_s: float) -> None:
        """Cartesian velocity (vx, vy, vz, wx, wy, wz) of G in B, held for deadman_s unless renewed."""
        twist = np.asarray(twist_base, dtype=np.float64)
        lim = self.arm
        if twist.shape != (6,) or not np.isfinite(twist).all():
            raise CommandError(f"twist_base must be 6 finite numbers, got {twist_base!r}")
        if np.linalg.norm(twist[:3]) > lim.max_speed_mps or np.linalg.norm(twist[3:]) > lim.max_angular_speed_rps:
            raise CommandError(f"twist exceeds the limits ({lim.max_speed_mps} m/s, {lim.max_angular_speed_rps} rad/s)")
        if not np.isfinite(deadman_s) or not 0 < deadman_s <= lim.max_deadman_s:
            raise CommandError(f"deadman_s must be in (0, {lim.max_deadman_s}], got {deadman_s!r}")
        mo = self._motion
        mo.mode, mo.twist, mo.deadline_s = "velocity", twist, self.time_s + deadman_s
        mo.at_limit = mo.protective_stop = False

    def stop(self) -> None:
        """Brake the arm to a standstill at the acceleration limits (the gripper keeps its command)."""
        self._motion.mode = "idle"

    def check_pose(self, T_base_gripper: np.ndarray) -> np.ndarray:
        """The pose as a float 4x4 if the gripper may go there, else CommandError saying why."""
        problem = pose_problem(self.arm, T_base_gripper, self.gripper_geometry, TABLE_TOP_Z_M)
        if problem is not None:
            raise CommandError(problem)
        return np.asarray(T_base_gripper, dtype=np.float64)

    # --- gripper commands ---------------------------------------------------------------------
    def gripper(self, command: str | float, force_n: float | None = None) -> None:
        """``"open"``, ``"close"`` (squeeze with force_n) or an opening width in metres."""
        g = self.gripper_geometry
        force = g.grip_force_default_n if force_n is None else force_n
        if not isinstance(force, (int, float)) or not np.isfinite(force) or \
                not g.grip_force_min_n <= force <= g.grip_force_max_n:
            raise CommandError(f"force_n must be in [{g.grip_force_min_n}, {g.grip_force_max_n}] N, got {force_n!r}")
        if command == "open":
            width = g.stroke_m
        elif command == "close":
            width = 0.0
        elif isinstance(command, (int, float)) and not isinstance(command, bool):
            width = float(command)
            if not np.isfinite(width) or not 0 <= width <= g.stroke_m:
                raise CommandError(f"width must be in [0, {g.stroke_m}] m, got {command!r}")
        else:
            raise CommandError(f"gripper command must be 'open', 'close' or a width in metres, got {command!r}")
        f = self._fingers
        f.target_m, f.squeeze, f.force_n = (g.stroke_m - width) / 2, command == "close", float(force)
        f.ramp_m = float(self.data.qpos[self._finger_qpos].mean())  # the ramp starts where the fingers are
        self.model.actuator_forcerange[self._finger_act] = (-f.force_n, f.force_n)

    def _gripper_moving(self) -> bool:
        return self._fingers.ramp_m != self._ramp_goal() or self._fingers_moving()

    def _ramp_goal(self) -> float:
        f = self._fingers
        return f.target_m + (1.5 * f.force_n / FINGER_KP if f.squeeze else 0.0)

    # --- state --------------------------------------------------------------------------------
    def arm_state(self) -> ArmState:
        """The arm and gripper now, as the driver publishes it (built at 100 Hz: plain floats, no scipy)."""
        d, g, mo = self.data, self.gripper_geometry, self._motion
        b = self._hand_body
        qw, qx, qy, qz = d.xquat[b].tolist()
        cw, cx, cy, cz = d.mocap_quat[self._mocap].tolist()
        qv = d.qvel[self._hand_dof:self._hand_dof + 6]
        # free joint: linear velocity in B, angular in the body frame
        twist = (*qv[:3].tolist(), *(d.xmat[b].reshape(3, 3) @ qv[3:]).tolist())
        (q0, q1), (a0, a1) = self._finger_qpos, self._finger_act
        width = min(max(g.stroke_m - float(d.qpos[q0] + d.qpos[q1]), 0.0), g.stroke_m)
        force = (abs(float(d.actuator_force[a0])) + abs(float(d.actuator_force[a1]))) / 2
        gripper_moving = self._gripper_moving()
        return ArmState(
            stamp_s=self.time_s,
            T_base_gripper=Pose(parent=FRAME_BASE, child=FRAME_GRIPPER, position_m=tuple(d.xpos[b].tolist()),
                                orientation_xyzw=(qx, qy, qz, qw)),
            T_base_gripper_cmd=Pose(parent=FRAME_BASE, child=FRAME_GRIPPER,
                                    position_m=tuple(d.mocap_pos[self._mocap].tolist()), orientation_xyzw=(cx, cy, cz, cw)),
            twist_base=twist, mode=mo.mode, moving=mo.mode != "idle" or bool(mo.v.any() or mo.w.any()),
            at_limit=mo.at_limit, protective_stop=mo.protective_stop, gripper_width_m=width,
            gripper_width_cmd_m=max(0.0, float(g.stroke_m - 2 * self._fingers.target_m)),
            gripper_force_n=force, gripper_moving=gripper_moving,
            object_detected=not gripper_moving and self._fingers.squeeze and width > self.arm.holding_min_width_m)

    # --- the controller -----------------------------------------------------------------------
    def _control(self, dt: float) -> None:
        """One control tick: move the mocap target under the limits, ramp the finger targets.

        Runs every physics step while anything is commanded, so it sticks to math on 3-vectors.
        """
        d, mo, lim = self.data, self._motion, self.arm
        over = mo.mode != "idle" and self._wrist_force_n() > PROTECTIVE_STOP_N
        mo.over_force_s = mo.over_force_s + dt if over else 0.0
        if mo.over_force_s >= PROTECTIVE_STOP_S - 1e-9:
            # Hit something: hold where the wrist actually is, as a collision-detecting arm stops.
            mo.mode, mo.v, mo.w, mo.protective_stop, mo.over_force_s = "idle", _ZERO3, _ZERO3, True, 0.0
            d.mocap_pos[self._mocap], d.mocap_quat[self._mocap] = d.xpos[self._hand_body], d.xquat[self._hand_body]
        p, q = d.mocap_pos[self._mocap].copy(), d.mocap_quat[self._mocap].copy()
        R = _mat(q)
        if mo.mode == "velocity" and self.time_s >= mo.deadline_s:
            mo.mode = "idle"                      # deadman: brake when the command was not renewed
        v_des, w_des = _ZERO3, _ZERO3
        if mo.mode == "pose":
            # Head for the target at the largest speed that can still brake in time (trapezoid profile).
            err_p = mo.p_target - p
            dist = _norm(err_p)
            if dist > 0:
                v_des = err_p * (min(mo.speed_mps, math.sqrt(2 * lim.max_accel_mps2 * dist)) / dist)
            e_local = np.zeros(3)
            mujoco.mju_subQuat(e_local, mo.q_target, q)       # q * exp(e_local) = q_target
            err_r = R @ e_local
            ang = _norm(err_r)
            if ang > 0:
                w_des = err_r * (min(lim.max_angular_speed_rps, math.sqrt(2 * lim.max_angular_accel_rps2 * ang)) / ang)
        elif mo.mode == "velocity":
            v_des, w_des = mo.twist[:3], mo.twist[3:]
        mo.v = mo.v + _clip_norm(v_des - mo.v, lim.max_accel_mps2 * dt)
        mo.w = mo.w + _clip_norm(w_des - mo.w, lim.max_angular_accel_rps2 * dt)
        if mo.mode == "pose":
            # Land exactly on the target instead of overshooting it on the last step.
            arrived = dist <= _norm(mo.v) * dt + 1e-7
            if arrived:
                mo.v, p = _ZERO3, mo.p_target.copy()
            aligned = ang <= _norm(mo.w) * dt + 1e-7
            if aligned:
                mo.w, q = _ZERO3, mo.q_target.copy()
            if arrived and aligned:
                mo.mode = "idle"
        p_next = p + mo.v * dt
        if mo.mode == "velocity" and not self._pose_allowed(p_next, q):
            mo.v, mo.w, mo.at_limit, mo.mode = _ZERO3, _ZERO3, True, "idle"   # stop at the workspace boundary
            p_next = p
        if any(mo.w):
            mujoco.mju_quatIntegrate(q, R.T @ mo.w, dt)
        d.mocap_pos[self._mocap], d.mocap_quat[self._mocap] = p_next, q

        f = self._fingers
        goal = self._ramp_goal()
        if f.ramp_m != goal:
            force = d.actuator_force[self._finger_act]
            blocked = f.squeeze and abs(force[0]) >= 0.99 * f.force_n    # the pads hold the object at the cap
            if f.squeeze and (f.ramp_m >= f.target_m or blocked):
                f.ramp_m = goal                   # push past closed so the force stays at its cap
            else:
                step = self.gripper_geometry.closing_speed_mps / 2 * dt  # each finger moves half the width change
                f.ramp_m += min(max(f.target_m - f.ramp_m, -step), step)
            d.ctrl[self._finger_act] = f.ramp_m

    def _wrist_force_n(self) -> float:
        """Force the weld exerts on the wrist: what the arm would feel (grip forces cancel inside the hand)."""
        d = self.data
        rows = np.flatnonzero((d.efc_type == _EQUALITY) & (d.efc_id == self._weld))
        return _norm(d.efc_force[rows[:3]]) if len(rows) >= 3 else 0.0

    def _pose_allowed(self, p: np.ndarray, q: np.ndarray) -> bool:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = _mat(q), p
        try:
            self.check_pose(T)
        except CommandError:
            return False
        return True

    # --- camera -------------------------------------------------------------------------------
    def T_base_cam(self) -> np.ndarray:
        cam = self.model.camera(CAMERA_NAME).id
        T = np.eye(4)
        T[:3, :3] = self.data.cam_xmat[cam].reshape(3, 3) @ R_MJCAM_OPTICAL
        T[:3, 3] = self.data.cam_xpos[cam]
        return T

    def capture(self, n_frames: int = 1) -> list[RGBD]:
        """A burst of n_frames at the camera frame rate (the world runs on between frames)."""
        return self.capture_with_ids(n_frames)[0]

    def capture_with_ids(self, n_frames: int = 1) -> tuple[list[RGBD], list[np.ndarray]]:
        """A burst as :meth:`capture`, and beside each frame its ground-truth instance ids ((H, W) int32,
        see services/sim/camera.py): for evaluation, never for a service to plan with."""
        shots = [self._camera.frame(snap) for snap in self.snapshots(n_frames)]
        return [f for f, _ in shots], [ids for _, ids in shots]

    def snapshots(self, n_frames: int = 1) -> list["WorldSnapshot"]:
        """The world at the instants of a burst of n_frames at the camera frame rate (the world
        runs on between them), to render with a :class:`SnapshotCamera`."""
        if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or \
                not 1 <= n_frames <= MAX_BURST_FRAMES:
            raise CommandError(f"n_frames must be an integer in [1, {MAX_BURST_FRAMES}], got {n_frames!r}")
        snaps = []
        start_unix_s, start_sim_s = time.time(), self.time_s   # stamped as a camera's: 1/30 s apart
        for i in range(n_frames):
            if i:
                self.step(1 / CAMERA_FPS)
            snaps.append(replace(self.snapshot(), captured_unix_s=start_unix_s + self.time_s - start_sim_s))
        return snaps

    def render_clean(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(rgb, exact z-depth, instance ids, surface albedo luma) of the camera now, before sensor noise."""
        return self._camera.clean(self._now())

    def _now(self) -> "WorldSnapshot":
        """The world now, without a copy: for rendering on this thread."""
        return WorldSnapshot(self.model, self.data, self._geom_instance, self._geom_luma, self.T_base_cam(), self._sensor_rng,
                             time.time())

    def snapshot(self) -> "WorldSnapshot":
        """A copy of the world now (about 1 ms), to be rendered on another thread while this one steps on."""
        return replace(self._now(), data=copy.copy(self.data))

    def physics_state(self) -> np.ndarray:
        """The world's whole state now (positions, velocities, mocap, time): what a copy of the
        model needs to show the same instant (:func:`set_physics_state`)."""
        state = np.empty(mujoco.mj_stateSize(self.model, STATE_SPEC))
        mujoco.mj_getState(self.model, self.data, state, STATE_SPEC)
        return state

    def touches_fingers(self, obj_index: int) -> bool:
        """Whether object obj_index (0-based) is in contact with a finger pad."""
        d, m, body = self.data, self.model, self._obj_body[obj_index]
        for c in d.contact[:d.ncon]:
            if (c.geom1 in self._finger_geoms and m.geom_bodyid[c.geom2] == body) or \
                    (c.geom2 in self._finger_geoms and m.geom_bodyid[c.geom1] == body):
                return True
        return False

    def close(self) -> None:
        self._camera.close()

    def __enter__(self) -> "SimWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: The parts of a MuJoCo state that fix what the camera sees.
STATE_SPEC = int(mujoco.mjtState.mjSTATE_INTEGRATION)


def set_physics_state(m: mujoco.MjModel, d: mujoco.MjData, state: np.ndarray) -> None:
    """Put ``d`` at the instant of :meth:`SimWorld.physics_state` (the kinematics follow)."""
    mujoco.mj_setState(m, d, state, STATE_SPEC)
    mujoco.mj_forward(m, d)


@dataclass(frozen=True)
class WorldSnapshot:
    """The world at one instant, as the camera sees it: what a render needs, nothing more."""

    model: mujoco.MjModel
    data: mujoco.MjData
    geom_instance: np.ndarray
    """Instance id of each geom, and of index -1 (no geom): the background."""
    geom_luma: np.ndarray
    T_base_cam: np.ndarray
    sensor_rng: np.random.Generator
    """The scene's sensor-noise stream (drawn from by one renderer at a time)."""
    captured_unix_s: float
    """When it was taken, on the wall clock: the frame's stamp (consumers check its age, FrameTrust)."""

    @property
    def stamp_s(self) -> float:
        return float(self.data.time)


class SnapshotCamera:
    """Renders :class:`WorldSnapshot`s: clean images, and frames with the sensor's noise.

    Use one from one thread only: its EGL context belongs to the thread that renders first. The
    simulated world's service renders on a thread of its own, so that rendering (0.1 to 1 s a frame
    on a busy machine) never holds up the physics and its 100 Hz arm state.
    """

    def __init__(self, intrinsics: Intrinsics, noise: DepthNoise) -> None:
        self.intrinsics = intrinsics
        self.noise = noise
        self._renderer: Renderer | None = None
        self._model: mujoco.MjModel | None = None

    def clean(self, snap: WorldSnapshot) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(rgb, exact z-depth, instance ids, surface albedo luma), before sensor noise."""
        if self._model is not snap.model:                # a renderer is bound to its model
            self.close()
            self._renderer, self._model = Renderer(snap.model, CAMERA_NAME, self.intrinsics), snap.model
        rgb, depth, geom_ids = self._renderer.render(snap.data)
        return rgb, depth, snap.geom_instance[geom_ids], snap.geom_luma[geom_ids]

    def frame(self, snap: WorldSnapshot) -> tuple[RGBD, np.ndarray]:
        """The camera frame with sensor noise, and its ground-truth instance ids."""
        rgb, depth, ids, luma = self.clean(snap)
        noisy = self.noise.apply(snap.sensor_rng, depth, ids, luma)
        return RGBD(color_rgb=rgb, depth_m=noisy, intrinsics=self.intrinsics, T_base_cam=snap.T_base_cam,
                    stamp_s=snap.captured_unix_s, camera=CAMERA_NAME, source=CAMERA_SOURCE), ids

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = self._model = None


_EQUALITY = int(mujoco.mjtConstraint.mjCNSTR_EQUALITY)   # a plain int: numpy compares an enum per element in Python
_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)


def _geom_interval(m: mujoco.MjModel, g: int, R: np.ndarray, p: np.ndarray, u: np.ndarray) -> tuple[float, float]:
    """The interval geom g (rotation R, position p) covers along the unit direction u: its support function."""
    c, a, size, t = float(u @ p), R.T @ u, m.geom_size[g], m.geom_type[g]
    if t == mujoco.mjtGeom.mjGEOM_MESH:
        adr, n = m.mesh_vertadr[m.geom_dataid[g]], m.mesh_vertnum[m.geom_dataid[g]]
        proj = m.mesh_vert[adr:adr + n] @ a
        return c + float(proj.min()), c + float(proj.max())
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        e = size[0]
    elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        e = abs(a[2]) * size[1] + size[0]
    elif t == mujoco.mjtGeom.mjGEOM_CYLINDER:
        e = abs(a[2]) * size[1] + size[0] * math.sqrt(max(0.0, 1 - a[2] ** 2))
    elif t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        e = _norm(a * size)
    elif t == mujoco.mjtGeom.mjGEOM_BOX:
        e = float(np.abs(a) @ size)
    else:
        raise ValueError(f"geom {g}: type {t} has no bounds here")
    return c - e, c + e


def _mat(q: np.ndarray) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, q)
    return R.reshape(3, 3)


def _norm(v: np.ndarray) -> float:
    return math.hypot(v[0], v[1], v[2])   # a tenth of np.linalg.norm's cost on a 3-vector


def _clip_norm(v: np.ndarray, max_norm: float) -> np.ndarray:
    n = _norm(v)
    return v * (max_norm / n) if n > max_norm else v
