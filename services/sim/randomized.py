"""Domain-randomized tabletop scenes with perfect labels, for training and evaluating segmenters.

``python -m services.sim generate --out DIR --scenes N --seed S [--size WxH]`` writes one
``scene_NNNNNN.npz`` per scene and ``manifest.json`` (written last). Scene i is a deterministic
function of (S, i): every random draw comes from ``SeedSequence([S, i])``.

What varies (the ranges are :class:`SceneRanges`): the table (size, edges in view or filling the
frame, round or square, wood / flat / checker / gradient / noise / scanned textures, sometimes a
mat), flat distractors on it (papers, cards, napkins), the floor (carpet-, wood-, tile-like) and
walls, furniture-like structures (chairs, other tables, shelves) around the table, robot-like
structures (a dark base column with links, an aluminium profile frame) on and beside the table and
at the image border, lights, the camera (height, tilt, yaw, roll, focal length, principal point),
1-15 objects from the library and the scanned YCB meshes in sparse or touching, stacked and
leaning clutter, their colours and textures, the depth sensor (RealSense-D435-like or
Kinect-like noise) and colour-image effects (exposure, white balance, gamma, noise, blur).

Labels. ``instance_ids``: 0 = not an object, k = object k (1-based). What counts as an object is
what a user may click to grasp: a body that stands out of the support. The flat distractors and
mats (3 mm or less) are part of the support, not objects: depth cannot tell them from the table,
and a user clicking a sheet of paper should get "nothing to grasp" rather than the table
[choice]. Everything else that is not an object (table sides and legs, floor, walls, furniture,
robot-like structures) is 0 as well; ``support_mask`` marks the top surface of the table, mats and
sheets (where the objects stand).

Frames: B has z up with the table top at z = 0; C is the optical frame (z forward, x right, y down).
"""
from __future__ import annotations

import concurrent.futures
import json
import logging
import math
import multiprocessing
import time
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import cv2
import mujoco
import numpy as np

from services.sim import SCANNED_ASSET_DIR
from services.sim import textures as tx
from services.sim.camera import R_MJCAM_OPTICAL, DepthNoise, KinectNoise
from services.sim.objects import LIBRARY, MeshObject, ObjectSpec
from services.sim.world import mjcf_numbers as _n, object_geom_xml

log = logging.getLogger(__name__)

GENERATOR_VERSION = 3                # 1: train-v1 (300 scenes); 2: /work/data/gen/train, heldback; 3: blob holes,
                                     # the D435's left border band, far range
SCENE_FILE = "scene_{:06d}.npz"
MANIFEST_FILE = "manifest.json"
TIMESTEP_S = 0.002                   # DESIGN.md: the world's physics step
LUMA = np.array([0.2126, 0.7152, 0.0722])


@dataclass(frozen=True)
class SceneRanges:
    """What the generator randomizes and over which ranges. Every field is a [choice]: the aim is to
    cover what real RGB-D frames of tabletops show (issue 12), widely enough that a network trained
    on it does not learn one look."""

    # --- the support
    table_half_m: tuple[float, float] = (0.3, 0.8)          # half side of an ordinary table: edges in view
    big_table_p: float = 0.3                                # tables large enough to fill the frame
    big_table_half_m: tuple[float, float] = (1.2, 2.5)      # ... their half sides
    round_table_p: float = 0.15                             # round tables (one of the real frames shows one)
    table_height_m: tuple[float, float] = (0.6, 0.8)        # floor below the table top
    mat_p: float = 0.25                                     # a cloth or mat under the objects
    sheets: tuple[int, int] = (0, 3)                        # flat papers / cards / napkins on the table
    # --- the room
    wall_p: float = 0.7                                     # walls behind the table
    furniture: tuple[int, int] = (0, 4)                     # chairs, other tables, shelves on the floor
    robot_p: float = 0.5                                    # a robot-like base column with links
    frame_p: float = 0.4                                    # an aluminium profile frame
    border_structure_p: float = 0.6                         # a robot-like structure placed at the image border
    # --- lighting
    lights: tuple[int, int] = (1, 4)                        # ceiling lamps, windows, desk lamps
    light_diffuse: tuple[float, float] = (0.2, 0.8)         # per light, before the colour tint
    ambient: tuple[float, float] = (0.12, 0.5)              # headlight ambient: rooms are lit from everywhere
    shadow_p: float = 0.3                                   # shadows cost about 0.1 s a frame
    # --- the camera
    height_m: tuple[float, float] = (0.3, 1.2)              # above the table top (issue 12)
    tilt_deg: tuple[float, float] = (0.0, 70.0)             # from looking straight down (issue 12)
    roll_deg: float = 8.0                                   # +- roll about the optical axis (hand-held, mounts)
    fovy_deg: tuple[float, float] = (40.0, 70.0)            # vertical field of view (issue 12)
    principal_jitter: float = 0.03                          # +- principal point offset, fraction of the size
    look_jitter_m: float = 0.04                             # +- look-at point around the objects' centre
    max_view_m: float = 1.4                                 # camera to look-at point at most this far (objects
                                                            # span few pixels beyond)
    # --- objects
    objects: tuple[int, int] = (1, 15)                      # per scene (issue 12)
    mesh_p: float = 0.25                                    # share of the scanned meshes among the objects
    clutter_p: float = 0.5                                  # scenes packed tight (touching) rather than sparse
    cluster_m: tuple[float, float] = (0.08, 0.35)           # radius of the region the objects stand in
    stack_p: float = 0.1                                    # an object put on top of another
    lean_p: float = 0.1                                     # an object tilted against another
    lying_p: float = 0.2                                    # an object dropped in a random orientation
    hue_jitter: float = 0.08                                # hue move of an object's palette colour
    object_texture_p: float = 0.35                          # library objects with a printed texture
    two_tone_p: float = 0.25                                # objects of several parts in two colours
    table_colored_p: float = 0.08                           # objects the colour of the table (depth must tell)
    shiny_p: float = 0.15                                   # objects with a specular finish (besides metal ones)
    settle_s: float = 0.35                                  # physics after placing: contacts and leaning settle
    # --- the sensors
    kinect_p: float = 0.35                                  # share of Kinect-like depth (else D435-like)
    kinect_min_view_m: float = 0.65                         # a Kinect sees nothing nearer than 0.5 m
    # --- the colour image
    brightness: tuple[float, float] = (0.22, 0.6)           # mean level auto-exposure brings a frame to
    white_balance: float = 0.12                             # +- gain per channel
    gamma: tuple[float, float] = (0.8, 1.25)                # tone curve of the camera's processing
    pixel_noise: tuple[float, float] = (0.0, 0.03)          # Gaussian, fraction of full scale
    blur_p: float = 0.3                                     # frames a little out of focus or in motion
    blur_sigma_px: tuple[float, float] = (0.3, 1.2)         # ... by this much

    def __post_init__(self):
        for name, value in asdict(self).items():
            if name.endswith("_p") and not 0.0 <= value <= 1.0:
                raise ValueError(f"SceneRanges.{name} must be in [0, 1], got {value}")
            if isinstance(value, tuple) and value[0] > value[1]:
                raise ValueError(f"SceneRanges.{name} must be (low, high) with low <= high, got {value}")
        if self.objects[0] < 1:
            raise ValueError(f"SceneRanges.objects must start at 1 or more, got {self.objects}")
        if not (0 <= self.tilt_deg[0] and self.tilt_deg[1] < 89):
            raise ValueError(f"SceneRanges.tilt_deg must lie in [0, 89), got {self.tilt_deg}")


#: What each pixel of ``Scene.roles`` shows (for tests and looking at scenes; not saved).
ROLE_NONE, ROLE_SUPPORT, ROLE_TABLE, ROLE_ROOM, ROLE_ROBOT, ROLE_OBJECT = range(6)
_ROLE_OF_PREFIX = {"sup": ROLE_SUPPORT, "tab": ROLE_TABLE, "bg": ROLE_ROOM, "rob": ROLE_ROBOT}
CONTRACT_ARRAYS = ("color_rgb", "depth_m", "instance_ids", "class_names", "object_names", "T_base_obj",
                   "support_mask", "K", "T_base_cam", "sensor")


@dataclass(frozen=True)
class Scene:
    """One generated scene: the arrays of the data contract (see the module docstring), and beside
    them what each pixel shows (``roles``, ROLE_*), which is not saved."""

    color_rgb: np.ndarray
    depth_m: np.ndarray
    instance_ids: np.ndarray
    class_names: np.ndarray
    object_names: np.ndarray
    T_base_obj: np.ndarray
    support_mask: np.ndarray
    K: np.ndarray
    T_base_cam: np.ndarray
    sensor: np.ndarray
    roles: np.ndarray

    def save(self, path: Path) -> None:
        np.savez_compressed(path, **{k: getattr(self, k) for k in CONTRACT_ARRAYS})


# ------------------------------------------------------------------------------------------------
# The scanned meshes


@lru_cache(maxsize=None)
def ycb_objects() -> tuple[tuple[ObjectSpec, Path | None], ...]:
    """The scanned YCB objects shipped in services/sim/assets/ycb: (spec, its texture map or None).
    An object whose mesh cannot be loaded is skipped with a warning."""
    out = []
    for folder in sorted(p for p in SCANNED_ASSET_DIR.iterdir() if p.is_dir()):
        try:
            spec = MeshObject(mesh=folder / "collision_vhacd.obj", name=folder.name).spec()
        except (ValueError, OSError) as exc:
            log.warning("scanned object %s skipped: %s", folder.name, exc)
            continue
        tex = folder / "texture_map.png"
        out.append((spec, tex if tex.exists() else None))
    return tuple(out)


def scanned_textures() -> list[Path]:
    return sorted(SCANNED_ASSET_DIR.glob("*/texture_map.png"))


# ------------------------------------------------------------------------------------------------
# The scene description, built up as MJCF


@dataclass
class _Builder:
    """Textures, materials, static geoms, lights and objects of one scene, turned into MJCF."""

    width: int
    height: int
    textures: list[tuple[str, bool, np.ndarray]] = field(default_factory=list)   # name, cube, image
    materials: list[str] = field(default_factory=list)
    geoms: list[str] = field(default_factory=list)
    lights: list[str] = field(default_factory=list)
    bodies: list[str] = field(default_factory=list)
    mesh_assets: list[str] = field(default_factory=list)
    camera: str = ""
    ambient: float = 0.3
    headlight: float = 0.1
    n_geoms: int = 0

    def texture(self, image: np.ndarray, cube: bool = False) -> str:
        name = f"tex{len(self.textures)}"
        self.textures.append((name, cube, image))
        return name

    def material(self, rgba=(1, 1, 1, 1), texture: str | None = None, repeat=(1, 1), specular: float = 0.2,
                 shininess: float = 0.2, uniform: bool = False) -> str:
        name = f"mat{len(self.materials)}"
        tex = f' texture="{texture}" texrepeat="{_n(repeat)}"' if texture else ""
        uni = ' texuniform="true"' if uniform else ""
        self.materials.append(f'<material name="{name}" rgba="{_n(rgba)}" specular="{specular:.3g}" '
                              f'shininess="{shininess:.3g}"{tex}{uni}/>')
        return name

    def geom(self, role: str, gtype: str, size, pos, material: str, quat=(1, 0, 0, 0), fromto=None,
             collide: bool = True) -> None:
        """A static geom; its name says its role: sup (support top), tab (the rest of the table),
        bg (room and furniture), rob (robot-like structures)."""
        name = f"{role}_{self.n_geoms}"
        self.n_geoms += 1
        where = f'fromto="{_n(fromto)}"' if fromto is not None else f'pos="{_n(pos)}" quat="{_n(quat)}"'
        contact = "" if collide else ' contype="0" conaffinity="0"'
        self.geoms.append(f'<geom name="{name}" type="{gtype}" size="{_n(size)}" {where} material="{material}"{contact}/>')

    def mjcf(self) -> str:
        tex = []
        for name, cube, img in self.textures:
            n = img.shape[1]
            tex.append(f'<texture name="{name}" type="{"cube" if cube else "2d"}" builtin="flat" '
                       f'width="{n}" height="{n}" rgb1="1 1 1"/>')
        return f"""<mujoco model="randomized">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP_S}" cone="elliptic" impratio="10" integrator="implicitfast"/>
  <statistic extent="1" center="0 0 0"/>
  <visual>
    <global offwidth="{self.width}" offheight="{self.height}"/>
    <map znear="0.01" zfar="30" shadowclip="3"/>
    <quality shadowsize="1024"/>
    <headlight ambient="{self.ambient:.3g} {self.ambient:.3g} {self.ambient:.3g}"
               diffuse="{self.headlight:.3g} {self.headlight:.3g} {self.headlight:.3g}" specular="0.05 0.05 0.05"/>
  </visual>
  <default><geom condim="4" friction="0.6 0.005 0.0001" solref="0.004 1" solimp="0.95 0.99 0.001"/></default>
  <asset>
    {chr(10).join(tex)}
    {chr(10).join(self.materials)}
    {chr(10).join(self.mesh_assets)}
  </asset>
  <worldbody>
    {chr(10).join(self.lights)}
    {self.camera}
    {chr(10).join(self.geoms)}
    {chr(10).join(self.bodies)}
  </worldbody>
</mujoco>
"""

    def upload_textures(self, model: mujoco.MjModel) -> None:
        """Write the images into the compiled model (before a render context uploads them)."""
        for name, cube, img in self.textures:
            t = model.texture(name).id
            h, w, adr = model.tex_height[t], model.tex_width[t], model.tex_adr[t]
            data = np.concatenate([img] * 6, axis=0) if cube else img
            assert data.shape == (h, w, 3), (name, data.shape, (h, w))
            model.tex_data[adr:adr + h * w * 3] = data.reshape(-1)


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])


def _u(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return float(rng.uniform(r[0], r[1]))


# ------------------------------------------------------------------------------------------------
# Sampling the scene


@dataclass(frozen=True)
class _Table:
    half_m: np.ndarray          # (2,) half sides; for a round table both are the radius
    round: bool
    height_m: float
    texture: np.ndarray         # its image, for objects of the same colour


@dataclass(frozen=True)
class _View:
    T_base_cam: np.ndarray
    K: np.ndarray
    look_at: np.ndarray


def _surface_texture(rng: np.random.Generator, n: int, kinds: dict[str, float], scans: list[Path]) -> np.ndarray:
    names, weights = list(kinds), np.array(list(kinds.values()))
    kind = names[rng.choice(len(names), p=weights / weights.sum())]
    if kind == "scanned" and scans:
        return tx.scanned(rng, n, scans)
    return {"wood": tx.wood, "carpet": tx.carpet, "checker": tx.checker, "gradient": tx.gradient,
            "flat": tx.flat, "noise": tx.noise, "stripes": tx.stripes, "two_tone": tx.two_tone,
            "scanned": tx.noise}[kind](rng, n)


TABLE_TEXTURES = {"wood": 4, "flat": 2, "noise": 1, "checker": 0.5, "gradient": 0.5, "scanned": 0.7, "stripes": 0.3}
FLOOR_TEXTURES = {"carpet": 4, "wood": 2, "checker": 1, "flat": 1, "noise": 1}
WALL_TEXTURES = {"flat": 4, "gradient": 1, "noise": 1, "stripes": 0.3}
CLOTH_TEXTURES = {"flat": 2, "checker": 1, "stripes": 1, "noise": 1, "carpet": 1, "scanned": 0.5}
OBJECT_TEXTURES = {"stripes": 2, "noise": 1, "checker": 0.5, "gradient": 1, "scanned": 1.5, "two_tone": 1.5}


def _table(b: _Builder, rng: np.random.Generator, r: SceneRanges, scans: list[Path]) -> _Table:
    big = rng.random() < r.big_table_p
    half = np.array([_u(rng, r.big_table_half_m if big else r.table_half_m) for _ in range(2)])
    rnd = rng.random() < r.round_table_p
    if rnd:
        half[:] = half.min()
    height = _u(rng, r.table_height_m)
    thick = float(rng.uniform(0.02, 0.05))
    img = _surface_texture(rng, 256, TABLE_TEXTURES, scans)
    tile = rng.uniform(0.4, 1.5)                                    # metres one texture image spans
    mat = b.material(texture=b.texture(img), repeat=(2 * half.max() / tile,) * 2,
                     specular=rng.uniform(0, 0.5), shininess=rng.uniform(0, 0.6))
    if rnd:
        b.geom("sup", "cylinder", (half[0], 0.001), (0, 0, -0.001), mat)
        b.geom("tab", "cylinder", (half[0], thick / 2), (0, 0, -0.002 - thick / 2), mat)
    else:
        b.geom("sup", "box", (half[0], half[1], 0.001), (0, 0, -0.001), mat)
        b.geom("tab", "box", (half[0], half[1], thick / 2), (0, 0, -0.002 - thick / 2), mat)
    if not big:                                                     # legs, seen in oblique views
        leg_mat = mat if rng.random() < 0.6 else b.material(rgba=(*tx.random_color(rng), 1))
        leg = float(rng.uniform(0.02, 0.045))
        inset = 0.7 if rnd else 0.9
        for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            x, y = sx * half[0] * inset, sy * half[1] * inset
            if rnd:
                x, y = x * 0.7, y * 0.7
            b.geom("tab", "box", (leg, leg, (height - thick) / 2), (x, y, -thick - (height - thick) / 2), leg_mat)
    return _Table(half, rnd, height, img)


def _on_table(t: _Table, xy: np.ndarray, margin: float) -> bool:
    if t.round:
        return float(np.linalg.norm(xy)) <= t.half_m[0] - margin
    return bool(np.all(np.abs(xy) <= t.half_m - margin))


def _cloth(b: _Builder, rng: np.random.Generator, r: SceneRanges, t: _Table, center: np.ndarray,
           scans: list[Path]) -> None:
    """A mat under the cluster and flat sheets around it: support, not objects."""
    if rng.random() < r.mat_p:
        half = rng.uniform(0.15, 0.45, 2)
        c = center + rng.uniform(-0.1, 0.1, 2)
        c = np.clip(c, -t.half_m + half, t.half_m - half) if not t.round else c
        th = float(rng.uniform(0.0005, 0.0015))
        mat = b.material(texture=b.texture(_surface_texture(rng, 128, CLOTH_TEXTURES, scans)),
                         repeat=(rng.uniform(1, 4),) * 2, specular=0.05)
        b.geom("sup", "box", (half[0], half[1], th), (c[0], c[1], th), mat, quat=_yaw_quat(rng.uniform(-0.3, 0.3)))
    for _ in range(int(rng.integers(r.sheets[0], r.sheets[1] + 1))):
        kind = rng.integers(3)                  # paper (A4, A5) or a napkin
        half = [(0.105, 0.148), (0.074, 0.105), (0.1, 0.1)][kind]
        half = np.asarray(half) * rng.uniform(0.7, 1.2)
        c = center + rng.uniform(-0.4, 0.4, 2)
        if not _on_table(t, c, float(np.max(half))):
            continue
        img = tx.flat(rng, 64, (0.95, 0.95, 0.93)) if rng.random() < 0.5 else \
            _surface_texture(rng, 64, {"flat": 1, "stripes": 1, "checker": 0.5, "scanned": 0.5}, scans)
        mat = b.material(texture=b.texture(img), specular=0.05)
        th = float(rng.uniform(0.0002, 0.0008))
        # Above any mat (3 mm at most) so that the two never cut through each other; objects rest on it.
        b.geom("sup", "box", (half[0], half[1], th), (c[0], c[1], 0.0032 + th), mat,
               quat=_yaw_quat(rng.uniform(-np.pi, np.pi)))


def _room(b: _Builder, rng: np.random.Generator, r: SceneRanges, t: _Table, scans: list[Path]) -> None:
    """Floor, walls and furniture-like structures around the table."""
    z_floor = -t.height_m
    floor = b.material(texture=b.texture(_surface_texture(rng, 256, FLOOR_TEXTURES, scans)),
                       repeat=(rng.uniform(4, 20),) * 2, specular=0.05)
    b.geom("bg", "plane", (20, 20, 0.1), (0, 0, z_floor), floor)
    if rng.random() < r.wall_p:
        wall = b.material(texture=b.texture(_surface_texture(rng, 128, WALL_TEXTURES, scans)),
                          repeat=(rng.uniform(1, 6),) * 2, specular=0.05)
        for _ in range(int(rng.integers(1, 3))):
            a = rng.uniform(-np.pi, np.pi)
            d = float(np.linalg.norm(t.half_m)) + rng.uniform(0.3, 2.5)
            b.geom("bg", "box", (0.05, 6, 1.5), (d * math.cos(a), d * math.sin(a), z_floor + 1.5), wall,
                   quat=_yaw_quat(a))
    for _ in range(int(rng.integers(r.furniture[0], r.furniture[1] + 1))):
        a = rng.uniform(-np.pi, np.pi)
        d = float(np.max(t.half_m)) + rng.uniform(0.35, 1.8)
        p = np.array([d * math.cos(a), d * math.sin(a)])
        _furniture(b, rng, p, z_floor, scans)


def _furniture(b: _Builder, rng: np.random.Generator, p: np.ndarray, z_floor: float, scans: list[Path]) -> None:
    img = _surface_texture(rng, 128, {"wood": 2, "flat": 2, "carpet": 1, "noise": 1}, scans)
    mat = b.material(texture=b.texture(img), repeat=(1, 1), specular=0.1)
    leg_mat = b.material(rgba=(*tx.random_color(rng), 1), specular=rng.uniform(0, 0.6))
    yaw = rng.uniform(-np.pi, np.pi)
    R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    q = _yaw_quat(yaw)

    def box(local_xy, z, half, m):
        xy = p + R @ np.asarray(local_xy)
        b.geom("bg", "box", half, (xy[0], xy[1], z_floor + z), m, quat=q, collide=False)

    kind = rng.integers(3)
    if kind == 0:                                               # chair: seat, back, legs (or a column)
        s, h = rng.uniform(0.2, 0.28), rng.uniform(0.42, 0.5)
        box((0, 0), h, (s, s, 0.03), mat)
        box((-s, 0), h + 0.25, (0.03, s, rng.uniform(0.15, 0.3)), mat)
        if rng.random() < 0.5:
            box((0, 0), h / 2, (0.025, 0.025, h / 2), leg_mat)
        else:
            for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                box((sx * s * 0.85, sy * s * 0.85), h / 2, (0.015, 0.015, h / 2), leg_mat)
    elif kind == 1:                                             # another table
        hx, hy, h = rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.6), rng.uniform(0.6, 0.8)
        box((0, 0), h, (hx, hy, 0.02), mat)
        for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            box((sx * hx * 0.9, sy * hy * 0.9), h / 2, (0.025, 0.025, h / 2), leg_mat)
    else:                                                       # shelf: sides and boards
        w, dpt, h = rng.uniform(0.3, 0.6), rng.uniform(0.15, 0.3), rng.uniform(0.8, 1.8)
        for sy in (1, -1):
            box((0, sy * w), h / 2, (dpt, 0.015, h / 2), mat)
        for z in np.linspace(0.05, h, int(rng.integers(3, 6))):
            box((0, 0), z, (dpt, w, 0.012), mat)


def _robot(b: _Builder, rng: np.random.Generator, base_xy: np.ndarray, z0: float, on_table: bool) -> None:
    """A dark robot base column with two or three links (capsules) and a gripper-like box."""
    dark = rng.uniform(0.02, 0.25)
    mat = b.material(rgba=(*tx.jitter_color(rng, (dark, dark, dark * 1.05), 0.1, 0.1, 0.05), 1),
                     specular=rng.uniform(0.1, 0.7), shininess=rng.uniform(0.2, 0.8))
    radius = rng.uniform(0.05, 0.09)
    top = rng.uniform(0.15, 0.5)                        # above the table top
    b.geom("rob", "cylinder", (radius, (top - z0) / 2), (base_xy[0], base_xy[1], (top + z0) / 2), mat)
    if on_table:                                        # a mounting plate
        b.geom("rob", "box", (radius * 1.5, radius * 1.5, 0.006), (base_xy[0], base_xy[1], 0.006), mat)
    p = np.array([base_xy[0], base_xy[1], top])
    for _ in range(int(rng.integers(2, 4))):
        d = rng.normal(size=3)
        d[2] = abs(d[2]) * 0.5 if p[2] < 0.25 else d[2]
        d /= np.linalg.norm(d)
        q = p + d * rng.uniform(0.12, 0.3)
        q[2] = max(q[2], 0.12)
        b.geom("rob", "capsule", (rng.uniform(0.03, 0.05),), None, mat, fromto=(*p, *q), collide=False)
        p = q
    if rng.random() < 0.6:
        b.geom("rob", "box", (0.04, 0.06, 0.05), p, mat, collide=False)


def _profile_frame(b: _Builder, rng: np.random.Generator, xy: np.ndarray, z0: float) -> None:
    """An aluminium profile frame: two or more uprights and cross bars of square section."""
    grey = rng.uniform(0.55, 0.85)
    mat = b.material(rgba=(grey, grey, grey * 1.02, 1), specular=rng.uniform(0.4, 0.9), shininess=rng.uniform(0.4, 0.9))
    s = rng.uniform(0.01, 0.022)                        # half section (20 to 45 mm profiles)
    h = rng.uniform(0.3, 1.0)
    yaw = rng.uniform(-np.pi, np.pi)
    span = rng.uniform(0.3, 0.9)
    a = xy
    e = xy + span * np.array([math.cos(yaw), math.sin(yaw)])
    for p in (a, e):
        b.geom("rob", "box", (s, s, (h - z0) / 2), (p[0], p[1], (h + z0) / 2), mat, quat=_yaw_quat(yaw))
    for z in rng.uniform(max(z0, 0) + 0.1, h, int(rng.integers(1, 3))).tolist() + [h]:
        mid = (a + e) / 2
        b.geom("rob", "box", (span / 2, s, s), (mid[0], mid[1], z), mat, quat=_yaw_quat(yaw), collide=False)


def _camera(rng: np.random.Generator, r: SceneRanges, look_at: np.ndarray, width: int, height: int,
            min_view_m: float) -> _View:
    fovy = math.radians(_u(rng, r.fovy_deg))
    fpx = height / 2 / math.tan(fovy / 2)
    cx = width / 2 + rng.uniform(-1, 1) * r.principal_jitter * width
    cy = height / 2 + rng.uniform(-1, 1) * r.principal_jitter * height
    K = np.array([[fpx, 0, cx], [0, fpx, cy], [0, 0, 1.0]])
    return _View(_camera_pose(rng, r, look_at, min_view_m), K, look_at)


def _camera_pose(rng: np.random.Generator, r: SceneRanges, look_at: np.ndarray, min_view_m: float) -> np.ndarray:
    """T_base_cam looking at ``look_at`` from the sampled height, tilt, yaw and roll."""
    tilt = math.radians(_u(rng, r.tilt_deg))
    yaw = rng.uniform(-np.pi, np.pi)
    h = _u(rng, r.height_m)
    dist = float(np.clip(h / math.cos(tilt), min_view_m, r.max_view_m))
    f = np.array([math.cos(yaw), math.sin(yaw), 0.0])               # forward, horizontal
    z_c = math.sin(tilt) * f + math.cos(tilt) * np.array([0, 0, -1.0])
    x_c = np.array([math.sin(yaw), -math.cos(yaw), 0.0])           # image right
    y_c = np.cross(z_c, x_c)
    R = np.column_stack([x_c, y_c, z_c])
    roll = math.radians(rng.uniform(-r.roll_deg, r.roll_deg))
    c, s = math.cos(roll), math.sin(roll)
    R = R @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, look_at - dist * R[:, 2]
    return T


def _view_blocked(m: mujoco.MjModel, d: mujoco.MjData, T_base_cam: np.ndarray, targets: np.ndarray) -> bool:
    """Whether a static geom (a wall, furniture, a structure) lies between the camera and any target
    point, or holds the camera inside it: rays are cast from the targets towards the camera."""
    geom = np.zeros(1, np.int32)
    cam = T_base_cam[:3, 3]
    for p in targets:
        v = cam - p
        dist = float(np.linalg.norm(v))
        hit = mujoco.mj_ray(m, d, p, v / dist, None, 1, -1, geom)
        if 0 <= hit < dist:
            return True
    return False


def _camera_xml(v: _View, width: int, height: int) -> str:
    """The camera with intrinsics K: MuJoCo takes the focal length and the principal point's offset
    from the image centre in pixels (``focalpixel``, ``principalpixel``: centre minus principal point in
    both axes, as measured by tests/sim/test_generate.py), ``sensorsize`` enables them."""
    fx, cx, cy = v.K[0, 0], v.K[0, 2], v.K[1, 2]
    q = _quat(v.T_base_cam[:3, :3] @ R_MJCAM_OPTICAL)
    return (f'<camera name="gen" pos="{_n(v.T_base_cam[:3, 3])}" quat="{_n(q)}" resolution="{width} {height}" '
            f'focalpixel="{fx:.6g} {fx:.6g}" principalpixel="{width / 2 - cx:.6g} {height / 2 - cy:.6g}" '
            f'sensorsize="{width * 1e-5:.6g} {height * 1e-5:.6g}"/>')


def _pixel_ray_on_plane(v: _View, u: float, w: float, z: float) -> np.ndarray | None:
    """Where the ray through pixel (u, w) meets the horizontal plane at height z (None: it does not)."""
    d_c = np.linalg.solve(v.K, [u, w, 1.0])
    d = v.T_base_cam[:3, :3] @ d_c
    o = v.T_base_cam[:3, 3]
    if d[2] > -1e-6:
        return None
    s = (z - o[2]) / d[2]
    return o + s * d


def _structures(b: _Builder, rng: np.random.Generator, r: SceneRanges, t: _Table, v: _View,
                center: np.ndarray, clear_m: float, width: int, height: int) -> None:
    """Robot-like structures: one at the image border (often), others on or beside the table."""
    def place(xy: np.ndarray) -> None:
        on_table = _on_table(t, xy, 0.05)
        z0 = 0.0 if on_table else -t.height_m
        if rng.random() < 0.6:
            _robot(b, rng, xy, z0, on_table)
        else:
            _profile_frame(b, rng, xy, z0)

    if rng.random() < r.border_structure_p:
        for _ in range(10):
            side = rng.integers(4)
            u = [rng.uniform(0, 0.12), rng.uniform(0.88, 1.0), rng.uniform(0, 1), rng.uniform(0, 1)][side] * width
            w = [rng.uniform(0.2, 1), rng.uniform(0.2, 1), rng.uniform(0, 0.1), rng.uniform(0.9, 1.0)][side] * height
            p = _pixel_ray_on_plane(v, u, w, 0.0)
            if p is not None and np.linalg.norm(p[:2] - center) > clear_m + 0.12 and \
                    np.linalg.norm(p[:2] - v.T_base_cam[:2, 3]) > 0.2:
                place(p[:2])
                break
    for p_kind in (r.robot_p, r.frame_p):
        if rng.random() < p_kind:
            # Anywhere from inside the objects' region (they are then placed around it: a robot base
            # right beside a can is what merged them in the real frames) to well behind it.
            a = rng.uniform(-np.pi, np.pi)
            d = clear_m * rng.uniform(0.3, 1.0) + rng.uniform(0.05, 0.6)
            xy = center + d * np.array([math.cos(a), math.sin(a)])
            if np.linalg.norm(xy - v.T_base_cam[:2, 3]) > 0.25:
                place(xy)


def _lights(b: _Builder, rng: np.random.Generator, r: SceneRanges, center: np.ndarray, shadows: bool) -> None:
    b.ambient = _u(rng, r.ambient)
    b.headlight = float(rng.uniform(0, 0.25))
    for i in range(int(rng.integers(r.lights[0], r.lights[1] + 1))):
        pos = np.array([*(center + rng.uniform(-2, 2, 2)), rng.uniform(1.0, 3.0)])
        d = np.array([*center, 0.0]) + np.r_[rng.uniform(-0.5, 0.5, 2), 0] - pos
        tint = np.asarray(tx.jitter_color(rng, (1.0, 0.95, 0.9), 0.08, 0.25, 0.0))
        diffuse = _u(rng, r.light_diffuse) * tint
        directional = rng.random() < 0.5
        kind = 'directional="true"' if directional else f'cutoff="{rng.uniform(40, 80):.3g}" attenuation="1 0 0"'
        shadow = "true" if shadows and i == 0 else "false"
        b.lights.append(f'<light pos="{_n(pos)}" dir="{_n(d / np.linalg.norm(d))}" diffuse="{_n(diffuse)}" '
                        f'specular="0.1 0.1 0.1" castshadow="{shadow}" {kind}/>')


# ------------------------------------------------------------------------------------------------
# Objects


@dataclass(frozen=True)
class _Object:
    spec: ObjectSpec
    material: str
    rgba: tuple
    shiny: bool
    second: tuple[str, tuple, frozenset] | None = None    # a second material, its rgba and the geoms wearing it


def _objects(b: _Builder, rng: np.random.Generator, r: SceneRanges, t: _Table, scans: list[Path]) -> list[_Object]:
    n = int(rng.integers(r.objects[0], r.objects[1] + 1))
    library = sorted(LIBRARY)
    meshes = ycb_objects()
    out = []
    for k in range(n):
        texture = None
        if meshes and rng.random() < r.mesh_p:
            spec, scan = meshes[rng.integers(len(meshes))]
            if scan is not None and rng.random() < 0.8:
                texture = tx.scanned(rng, 128, [scan])
            else:
                texture = _surface_texture(rng, 128, OBJECT_TEXTURES, scans)
            rgb = tx.jitter_color(rng, (0.9, 0.9, 0.9), 0.0, 0.1, 0.1)
        else:
            spec = LIBRARY[library[rng.integers(len(library))]](rng)
            rgb = tx.jitter_color(rng, spec.rgba[:3], r.hue_jitter, 0.15, 0.15)
            if rng.random() < r.object_texture_p:
                texture = _surface_texture(rng, 128, OBJECT_TEXTURES, scans)
                rgb = tx.jitter_color(rng, (0.9, 0.9, 0.9), 0.0, 0.1, 0.1)
        if rng.random() < r.table_colored_p:                 # the colour of the table: only depth tells
            rgb, texture = tx.mean_color(t.texture), (t.texture[::2, ::2].copy() if rng.random() < 0.5 else None)
        metal = spec.category == "bottle" and spec.class_name == "can"
        shiny = metal or rng.random() < r.shiny_p
        alpha = spec.rgba[3]
        mat = b.material(rgba=(*rgb, alpha), texture=b.texture(texture, cube=True) if texture is not None else None,
                         specular=rng.uniform(0.5, 1.0) if shiny else rng.uniform(0.0, 0.3),
                         shininess=rng.uniform(0.5, 1.0) if shiny else rng.uniform(0.0, 0.4))
        second = None
        n_geoms = len(spec.geoms)
        if n_geoms > 1 and rng.random() < r.two_tone_p:
            # Two-coloured objects (a drill with a black grip, a bottle with its cap): a run of the
            # geoms in a second colour, often a dark one.
            rgb2 = (tx.jitter_color(rng, (0.08, 0.08, 0.08), 0.5, 0.2, 0.08) if rng.random() < 0.5
                    else tx.random_color(rng))
            start, length = int(rng.integers(n_geoms)), int(rng.integers(1, n_geoms))
            geoms = frozenset((start + j) % n_geoms for j in range(length))
            second = (b.material(rgba=(*rgb2, alpha), specular=rng.uniform(0, 0.5)), (*rgb2, alpha), geoms)
        out.append(_Object(spec, mat, (*rgb, alpha), shiny, second))
    for k, o in enumerate(out):
        for key, mesh in o.spec.meshes.items():
            b.mesh_assets.append(f'<mesh name="obj{k}_{key}" {_mesh_data_xml(o.spec.name, key, mesh)}/>')
        def look(i: int, o: _Object = o) -> tuple:
            return (o.second[1], o.second[0]) if o.second and i in o.second[2] else (o.rgba, o.material)

        geoms = "\n      ".join(object_geom_xml(g, f"obj{k}_g{i}", look(i)[0], o.spec.friction, f"obj{k}_", look(i)[1])
                                for i, g in enumerate(o.spec.geoms))
        park = (100.0 + 3 * k, 0.0, 5.0)                  # out of the way until placed
        b.bodies.append(f'<body name="obj{k}" pos="{_n(park)}"><freejoint name="obj{k}"/>\n      {geoms}\n    </body>')
    return out


_MESH_XML: dict[tuple[str, str], str] = {}


def _mesh_data_xml(name: str, key: str, mesh) -> str:
    """The vertex (and face) attributes of a mesh asset, formatted once per scanned mesh: library
    objects are primitives, and the scanned meshes never change."""
    if (name, key) not in _MESH_XML:
        face = f' face="{_n(mesh.faces.astype(int))}"' if mesh.faces is not None else ""
        _MESH_XML[(name, key)] = f'vertex="{_n(mesh.vertices_m)}"{face}'
    return _MESH_XML[(name, key)]


class _Placer:
    """Puts the objects on the support, one by one, free of penetration with what is there already:
    upright, lying, stacked on or leaning against an object placed before, tight (touching) in
    cluttered scenes."""

    PENETRATION_M = 0.0005          # [choice] deeper contacts than this at placement are overlaps
    DROP_M = 0.006                  # [choice] above the support: clears mats and sheets, settles in 35 ms

    def __init__(self, m: mujoco.MjModel, d: mujoco.MjData, n: int):
        self.m, self.d = m, d
        self.body = [m.body(f"obj{k}").id for k in range(n)]
        self.adr = [m.jnt_qposadr[m.body_jntadr[b]] for b in self.body]
        self.geoms = [np.flatnonzero((m.geom_bodyid == b) & (m.geom_contype > 0)) for b in self.body]
        self.placed: list[int] = []

    def _set(self, k: int, pos, quat) -> None:
        self.d.qpos[self.adr[k]:self.adr[k] + 3] = pos
        self.d.qpos[self.adr[k] + 3:self.adr[k] + 7] = quat
        mujoco.mj_kinematics(self.m, self.d)

    def _bounds(self, k: int) -> np.ndarray:
        """(2, 3) world bounds of object k from its geoms' boxes (exact for an upright object, a
        little loose for a tilted one, which then drops a few millimetres more)."""
        g = self.geoms[k]
        R = self.d.geom_xmat[g].reshape(-1, 3, 3)
        c = self.d.geom_xpos[g] + np.einsum("nij,nj->ni", R, self.m.geom_aabb[g, :3])
        e = np.einsum("nij,nj->ni", np.abs(R), self.m.geom_aabb[g, 3:])
        return np.stack([(c - e).min(0), (c + e).max(0)])

    def _free(self, k: int) -> bool:
        mujoco.mj_collision(self.m, self.d)
        c = self.d.contact
        n = self.d.ncon
        if n == 0:
            return True
        b1 = self.m.geom_bodyid[c.geom1[:n]]
        b2 = self.m.geom_bodyid[c.geom2[:n]]
        mine = (b1 == self.body[k]) | (b2 == self.body[k])
        return not np.any(mine & (c.dist[:n] < -self.PENETRATION_M))

    def place(self, k: int, rng: np.random.Generator, r: SceneRanges, t: _Table, center: np.ndarray,
              radius: float, tight: bool) -> bool:
        m = rng.random()
        others = list(self.placed)
        if others and m < r.stack_p:
            mode = "stack"
        elif others and m < r.stack_p + r.lean_p:
            mode = "lean"
        elif m < r.stack_p + r.lean_p + r.lying_p:
            mode = "lying"
        else:
            mode = "upright"
        for _ in range(12):
            yaw = rng.uniform(-np.pi, np.pi)
            quat = _yaw_quat(yaw)
            if mode == "lying":
                q = rng.normal(size=4)
                quat = q / np.linalg.norm(q)
            elif mode == "lean":
                axis = rng.normal(size=2)
                tilt = rng.uniform(0.25, 0.6)
                qt = np.array([math.cos(tilt / 2), *(math.sin(tilt / 2) * axis / np.linalg.norm(axis)), 0])
                res = np.zeros(4)
                mujoco.mju_mulQuat(res, qt, quat)
                quat = res
            if mode in ("stack", "lean"):
                j = others[rng.integers(len(others))]
                xy = self.d.xpos[self.body[j]][:2] + rng.normal(0, 0.01 if mode == "stack" else 0.03, 2)
            else:
                xy = center + radius * math.sqrt(rng.random()) * np.array(
                    [math.cos(a := rng.uniform(-np.pi, np.pi)), math.sin(a)])
            self._set(k, (*xy, 0.0), quat)
            lo, hi = self._bounds(k)
            base = 0.0
            if mode == "stack":
                base = max(self._bounds(j)[1, 2], 0.0)
            self._set(k, (*xy, base - lo[2] + self.DROP_M), quat)
            if mode != "stack" and (tight or mode == "lean"):
                # Slide towards the centre (or the object leant on) until the next step would overlap:
                # touching neighbours, as in real clutter.
                target = self.d.xpos[self.body[j]][:2] if mode == "lean" else center
                if not self._free(k):
                    continue
                pos = self.d.qpos[self.adr[k]:self.adr[k] + 3].copy()
                for _ in range(20):
                    step = target - pos[:2]
                    dist = np.linalg.norm(step)
                    if dist < 0.005:
                        break
                    trial = pos.copy()
                    trial[:2] += step / dist * min(0.01, dist)
                    self._set(k, trial, quat)
                    if not self._free(k):
                        self._set(k, pos, quat)
                        break
                    pos = trial
            lo, hi = self._bounds(k)
            footprint = max(hi[0] - lo[0], hi[1] - lo[1]) / 2
            xy_now = self.d.qpos[self.adr[k]:self.adr[k] + 2]
            if _on_table(t, xy_now, min(footprint, 0.1)) and self._free(k):
                self.placed.append(k)
                return True
        self._set(k, (100.0 + 3 * k, 0.0, 5.0), (1, 0, 0, 0))
        return False


# ------------------------------------------------------------------------------------------------
# Rendering


class _GL:
    """One headless GL context for many models: a render context per scene (its textures), reused GL."""

    def __init__(self, width: int, height: int):
        try:
            self._ctx = mujoco.GLContext(width, height)
        except Exception as exc:  # noqa: BLE001 - mujoco raises plain Exceptions for missing GL
            raise RuntimeError(f"no OpenGL context ({exc}): import services.sim before mujoco, or set "
                               f"MUJOCO_GL=egl") from exc
        self._ctx.make_current()
        self.width, self.height = width, height

    def render(self, m: mujoco.MjModel, d: mujoco.MjData, shadows: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb uint8, z-depth float32 metres, geom id int32 with -1 for none) of camera "gen"."""
        self._ctx.make_current()
        con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_50)
        try:
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
            con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
            scn = mujoco.MjvScene(m, maxgeom=m.ngeom + 100)
            cam = mujoco.MjvCamera()
            cam.type, cam.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, m.camera("gen").id
            opt = mujoco.MjvOption()
            opt.geomgroup[:] = [1, 1, 1, 0, 0, 0]           # group 3: hidden collision parts
            mujoco.mjv_updateScene(m, d, opt, mujoco.MjvPerturb(), cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
            for flag in ("mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_FOG", "mjRND_HAZE"):
                scn.flags[getattr(mujoco.mjtRndFlag, flag)] = False
            scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
            rect = mujoco.MjrRect(0, 0, self.width, self.height)
            rgb = np.empty((self.height, self.width, 3), np.uint8)
            zbuf = np.empty((self.height, self.width), np.float32)
            mujoco.mjr_render(rect, scn, con)
            mujoco.mjr_readPixels(rgb, zbuf, rect, con)     # colour and depth of one pass
            scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
            scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
            seg = np.empty((self.height, self.width, 3), np.uint8)
            mujoco.mjr_render(rect, scn, con)
            mujoco.mjr_readPixels(seg, None, rect, con)
        finally:
            con.free()
        extent = m.stat.extent
        near, far = m.vis.map.znear * extent, m.vis.map.zfar * extent
        # The depth buffer (mjDEPTH_ZEROFAR: 1 at the near plane, 0 at the far one) to z-depth, as mujoco.Renderer does.
        c_coef = 0.5 * (far + near) / (far - near) - 0.5
        d_coef = far * near / (far - near)
        depth = d_coef / (zbuf.astype(np.float64) + c_coef)
        segid = seg.astype(np.int64) @ np.array([1, 256, 65536]) - 1            # -1 = nothing
        geom_of_seg = np.full(scn.ngeom + 1, -1, np.int32)
        for i in range(scn.ngeom):
            g = scn.geoms[i]
            if g.segid >= 0 and g.objtype == int(mujoco.mjtObj.mjOBJ_GEOM):
                geom_of_seg[g.segid] = g.objid
        geom_ids = np.where((segid >= 0) & (segid < scn.ngeom), geom_of_seg[np.clip(segid, 0, scn.ngeom)], -1)
        return np.flipud(rgb).copy(), np.flipud(depth).astype(np.float32), np.flipud(geom_ids).astype(np.int32)

    def close(self) -> None:
        self._ctx.free()


# ------------------------------------------------------------------------------------------------
# Sensor and image effects


def _sensor(rng: np.random.Generator, r: SceneRanges) -> tuple[str, DepthNoise | KinectNoise]:
    """A depth model with its parameters drawn around the defaults: no two sensors are alike."""
    if rng.random() < r.kinect_p:
        k = KinectNoise()
        return "kinect", replace(k, sigma_k_per_m=k.sigma_k_per_m * rng.uniform(0.7, 1.5),
                                 edge_hole_p=rng.uniform(0.2, 0.6), flying_pixel_p=rng.uniform(0.2, 0.8),
                                 dark_hole_p=rng.uniform(0.3, 0.9), shiny_hole_p=rng.uniform(0.2, 0.8),
                                 blob_px=rng.uniform(0.5, 2.5))
    d = DepthNoise()
    # Real D435 frames (../shared/realframes) read the far background to 5 m and more, and their holes
    # come in blobs beside edges rather than as single pixels.
    return "d435", replace(d, subpixel_px=d.subpixel_px * rng.uniform(0.7, 2.0), edge_hole_p=rng.uniform(0.3, 0.8),
                           dark_hole_p=rng.uniform(0.3, 0.9), shiny_hole_p=rng.uniform(0.1, 0.6),
                           flying_pixel_p=rng.uniform(0.0, 0.5), stereo_shadow=rng.random() < 0.8,
                           planar_edges=True, max_depth_m=rng.uniform(3.0, 6.0), blob_px=rng.uniform(0.0, 2.5))


def _camera_effects(rng: np.random.Generator, r: SceneRanges, rgb: np.ndarray) -> np.ndarray:
    """Auto-exposure, white balance and gamma (one lookup table per channel), blur, then pixel noise."""
    mean = max(float(rgb.mean()) / 255.0, 0.01)
    gain = float(np.clip(_u(rng, r.brightness) / mean, 0.5, 5.0)) * (1 + rng.uniform(-r.white_balance, r.white_balance, 3))
    gamma = _u(rng, r.gamma)
    levels = np.arange(256, dtype=np.float64) / 255.0
    lut = np.stack([np.clip(levels * g, 0, 1) ** gamma for g in gain], axis=1)     # (256, 3)
    img = cv2.LUT(rgb, (lut * 255 + 0.5).astype(np.uint8).reshape(256, 1, 3))
    if rng.random() < r.blur_p:
        img = cv2.GaussianBlur(img, (0, 0), _u(rng, r.blur_sigma_px))
    sigma = _u(rng, r.pixel_noise) * 255
    noise = rng.standard_normal(img.shape, dtype=np.float32) * sigma
    return np.clip(img + noise, 0, 255).astype(np.uint8)


# ------------------------------------------------------------------------------------------------
# The generator


class SceneGenerator:
    """Renders scenes one after another; holds one GL context. Use as a context manager."""

    def __init__(self, width: int = 640, height: int = 480, ranges: SceneRanges = SceneRanges()):
        if not (16 <= width <= 4096 and 16 <= height <= 4096):
            raise ValueError(f"size must be between 16 and 4096 pixels a side, got {width}x{height}")
        self.width, self.height, self.ranges = width, height, ranges
        self._scans = scanned_textures()
        self._gl = _GL(width, height)

    def scene(self, seed: int, index: int) -> Scene:
        if seed < 0 or index < 0:
            raise ValueError(f"seed and index must be >= 0, got {seed}, {index}")
        r, W, H = self.ranges, self.width, self.height
        rng_layout, rng_obj, rng_cam, rng_light, rng_place, rng_sensor, rng_image = (
            np.random.default_rng(s) for s in np.random.SeedSequence([seed, index]).spawn(7))
        b = _Builder(W, H)
        table = _table(b, rng_layout, r, self._scans)
        tight = rng_layout.random() < r.clutter_p
        radius = _u(rng_layout, (r.cluster_m[0], r.cluster_m[0] + 0.07) if tight else r.cluster_m)
        half_room = table.half_m - radius - 0.03
        center = rng_layout.uniform(-1, 1, 2) * np.maximum(half_room, 0) * (0.7 if table.round else 1)
        _cloth(b, rng_layout, r, table, center, self._scans)
        _room(b, rng_layout, r, table, self._scans)
        sensor_name, noise = _sensor(rng_sensor, r)
        min_view = r.kinect_min_view_m if sensor_name == "kinect" else 0.2
        view = _camera(rng_cam, r, np.r_[center + rng_cam.uniform(-1, 1, 2) * r.look_jitter_m, 0.03], W, H, min_view)
        b.camera = _camera_xml(view, W, H)
        _structures(b, rng_layout, r, table, view, center, radius, W, H)
        shadows = rng_light.random() < r.shadow_p
        _lights(b, rng_light, r, center, shadows)
        objects = _objects(b, rng_obj, r, table, self._scans)

        m = mujoco.MjModel.from_xml_string(b.mjcf())
        b.upload_textures(m)
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        targets = np.array([[*(center + radius * np.array(o)), 0.03] for o in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))])
        for _ in range(20):                          # a new pose where a structure hides the objects
            if not _view_blocked(m, d, view.T_base_cam, targets):
                break
            view = replace(view, T_base_cam=_camera_pose(rng_cam, r, view.look_at, min_view))
            cam = m.camera("gen").id
            m.cam_pos[cam] = view.T_base_cam[:3, 3]
            m.cam_quat[cam] = _quat(view.T_base_cam[:3, :3] @ R_MJCAM_OPTICAL)
        placer = _Placer(m, d, len(objects))
        for k in range(len(objects)):
            placer.place(k, rng_place, r, table, center, radius, tight)
        mujoco.mj_forward(m, d)
        for _ in range(int(round(r.settle_s / TIMESTEP_S))):
            mujoco.mj_step(m, d)
        kept = sorted(placer.placed)
        rgb, depth, geom_ids = self._gl.render(m, d, shadows)
        return self._labels(m, d, b, objects, placer, kept, rgb, depth, geom_ids, view, noise, sensor_name,
                            rng_sensor, rng_image)

    def _labels(self, m, d, b, objects, placer, kept, rgb, depth, geom_ids, view, noise, sensor_name,
                rng_sensor, rng_image) -> Scene:
        r = self.ranges
        new_id = {k: i + 1 for i, k in enumerate(kept)}
        body_instance = np.zeros(m.nbody, np.int32)
        for k, i in new_id.items():
            body_instance[placer.body[k]] = i
        geom_instance = np.r_[body_instance[m.geom_bodyid], 0]
        instance = geom_instance[geom_ids]
        role = np.array([_ROLE_OF_PREFIX.get(m.geom(g).name.split("_")[0], ROLE_NONE) for g in range(m.ngeom)] +
                        [ROLE_NONE], np.uint8)
        role[:-1][geom_instance[:-1] > 0] = ROLE_OBJECT
        is_support = role == ROLE_SUPPORT
        # Support: the top surface of table, mats and sheets (not the table's sides, below its top).
        support = is_support[geom_ids] & (_height_in_base(depth, view) > -0.003) & (instance == 0)
        luma = np.r_[m.geom_rgba[:, :3] @ LUMA, 1.0]
        shiny_geom = np.r_[m.mat_specular[np.maximum(m.geom_matid, 0)] > 0.5, False]
        shiny_geom[:-1] &= m.geom_matid >= 0
        # The depth image is registered to the colour camera: a shadow is fx * baseline * (1/z1 - 1/z2) of its pixels.
        depth_noisy = noise.apply(rng_sensor, depth, instance, luma[geom_ids], shiny=shiny_geom[geom_ids],
                                  fx_px=float(view.K[0, 0]))
        no_geom = geom_ids < 0
        depth_noisy[no_geom] = 0.0
        T_base_obj = np.stack([_T(d, placer.body[k]) for k in kept]) if kept else np.zeros((0, 4, 4))
        return Scene(
            color_rgb=_camera_effects(rng_image, r, rgb),
            depth_m=depth_noisy.astype(np.float32),
            instance_ids=instance.astype(np.uint16),
            class_names=np.array([objects[k].spec.class_name for k in kept], dtype=str),
            object_names=np.array([objects[k].spec.name for k in kept], dtype=str),
            T_base_obj=T_base_obj.astype(np.float64),
            support_mask=support,
            K=view.K.astype(np.float64),
            T_base_cam=view.T_base_cam.astype(np.float64),
            sensor=np.array(sensor_name),
            roles=role[geom_ids],
        )

    def close(self) -> None:
        self._gl.close()

    def __enter__(self) -> "SceneGenerator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _T(d: mujoco.MjData, body: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = d.xmat[body].reshape(3, 3)
    T[:3, 3] = d.xpos[body]
    return T


def _height_in_base(depth: np.ndarray, v: _View) -> np.ndarray:
    """(H, W) z in B of the points of a z-depth image, through K and T_base_cam."""
    h, w = depth.shape
    K, T = v.K, v.T_base_cam
    rx = (np.arange(w) + 0.5 - K[0, 2]) / K[0, 0]
    ry = (np.arange(h) + 0.5 - K[1, 2]) / K[1, 1]
    ray_z = T[2, 0] * rx[None, :] + T[2, 1] * ry[:, None] + T[2, 2]     # z in B of the ray with unit z_C
    return depth * ray_z + T[2, 3]


# ------------------------------------------------------------------------------------------------
# A data set on disk


def manifest(seed: int, count: int, width: int, height: int, ranges: SceneRanges) -> dict:
    return {"generator": "services.sim.randomized", "generator_version": GENERATOR_VERSION, "seed": seed,
            "count": count, "size": [width, height], "ranges": asdict(ranges),
            "scene_file": SCENE_FILE.replace("{:06d}", "NNNNNN"),
            "objects": sorted(LIBRARY) + [s.name for s, _ in ycb_objects()]}


def _write_scenes(out: Path, seed: int, indices: list[int], width: int, height: int, ranges: SceneRanges,
                  progress=None, total: int = 0) -> list[float]:
    """Write the scenes ``indices`` of a set; seconds per scene (one worker process runs one call)."""
    times: list[float] = []
    with SceneGenerator(width, height, ranges) as gen:
        for n, i in enumerate(indices, 1):
            t0 = time.perf_counter()
            gen.scene(seed, i).save(out / SCENE_FILE.format(i))
            times.append(time.perf_counter() - t0)
            if progress and (n == len(indices) or n % max(1, min(50, len(indices) // 10 or 1)) == 0):
                progress(f"{n}/{len(indices)} scenes of this worker ({total} in all), {np.mean(times):.3f} s per "
                         f"scene (last {times[-1]:.3f} s)")
    return times


def generate(out: Path, scenes: int, seed: int, width: int, height: int, *, overwrite: bool = False,
             ranges: SceneRanges = SceneRanges(), progress=print, workers: int = 1) -> dict:
    """Write ``scenes`` scenes and then the manifest (last, so that a reader seeing it sees a whole set).
    ``workers`` processes share the scenes (scene i is the same whichever writes it)."""
    out = Path(out)
    if scenes < 1:
        raise ValueError(f"--scenes must be >= 1, got {scenes}")
    if seed < 0:
        raise ValueError(f"--seed must be >= 0, got {seed}")
    if (out / MANIFEST_FILE).exists() or any(out.glob("scene_*.npz")):
        if not overwrite:
            raise FileExistsError(f"{out}: a data set exists already (--overwrite replaces it)")
        (out / MANIFEST_FILE).unlink(missing_ok=True)
        for f in out.glob("scene_*.npz"):
            f.unlink()
    out.mkdir(parents=True, exist_ok=True)
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    workers = min(workers, scenes)
    if workers == 1:
        times = _write_scenes(out, seed, list(range(scenes)), width, height, ranges, progress, scenes)
    else:
        # Separate processes (spawned: a fresh MuJoCo and GL context each), scenes dealt round-robin.
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
            jobs = [pool.submit(_write_scenes, out, seed, list(range(w, scenes, workers)), width, height, ranges,
                                progress if w == 0 else None, scenes) for w in range(workers)]
            times = [t for job in jobs for t in job.result()]
    doc = manifest(seed, scenes, width, height, ranges)
    doc["seconds_per_scene"] = round(float(np.mean(times)), 4)
    tmp = out / (MANIFEST_FILE + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    tmp.rename(out / MANIFEST_FILE)
    return doc
