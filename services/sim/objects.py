"""The object library (generated shapes with randomized size, colour, mass, friction) and user meshes.

Every object is an :class:`ObjectSpec`: a rigid body made of MuJoCo geoms in its own frame O,
whose origin lies at the bottom of the object (z = 0 touches the table when it rests as generated),
below the centre of its main body. Concave shapes (cups, mug, bowl, tape roll, banana) are compositions of convex
primitives, so they collide as they look. A user mesh (any file ``services/core/meshfile.py`` reads:
OBJ, STL, PLY, OFF, GLB/glTF, URDF) collides through its convex parts: given (V-HACD collision
files, a URDF's ``<collision>``), the mesh's own parts when each is a convex solid, or computed with
CoACD when it is installed, failing all of these the convex hull of the whole mesh (with a warning).

Class names follow COCO where COCO has one (the segmentation network's vocabulary).
"""
from __future__ import annotations

import dataclasses
import glob
import logging
import tomllib
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from services.core.meshfile import (MESH_SUFFIXES, MeshFileError, MeshPart, convex_parts, is_degenerate,
                                    read_mesh_file)

log = logging.getLogger(__name__)

#: Largest triangle count of a visual mesh; larger ones are decimated so rendering stays fast.
MAX_VISUAL_TRIANGLES = 20000


@dataclass(frozen=True)
class Geom:
    """One MuJoCo geom in the object frame. ``size`` follows MuJoCo (half sizes, radii)."""

    type: str                                        # box | sphere | capsule | cylinder | ellipsoid | mesh
    size: tuple[float, ...] = ()
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    fromto: tuple[float, ...] | None = None          # capsule/cylinder between two points
    mesh: str | None = None                          # key into ObjectSpec.meshes
    role: str = "both"                               # both | collision (hidden) | visual (no contact, no mass)


@dataclass(frozen=True)
class MeshData:
    vertices_m: np.ndarray    # (V, 3) float, in the object frame
    faces: np.ndarray | None  # (F, 3) int; None for a collision part (MuJoCo takes its convex hull)


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    class_name: str
    category: str                       # thin_flat | box | cup | bottle | bowl | tape | ball | curved | mesh
    geoms: tuple[Geom, ...]
    rgba: tuple[float, float, float, float]
    mass_kg: float
    friction: float                     # sliding friction; used for all the object's contacts
    meshes: dict[str, MeshData] = field(default_factory=dict)


# ------------------------------------------------------------------------------------------------
# Building blocks


def _quat(rot: Rotation) -> tuple[float, float, float, float]:
    x, y, z, w = rot.as_quat()
    return (float(w), float(x), float(y), float(z))


def _ring(r_in: float, r_out: float, z0: float, z1: float, n: int = 16) -> list[Geom]:
    """A tube wall as n boxes (a convex approximation of a concave ring)."""
    r_mid, half_t = (r_in + r_out) / 2, (r_out - r_in) / 2
    half_tangent = r_out * np.tan(np.pi / n) * 1.02  # a slight overlap closes the seams
    geoms = []
    for a in np.arange(n) * 2 * np.pi / n:
        geoms.append(Geom("box", (half_t, half_tangent, (z1 - z0) / 2),
                          (r_mid * np.cos(a), r_mid * np.sin(a), (z0 + z1) / 2),
                          _quat(Rotation.from_euler("z", a))))
    return geoms


def _cone_wall(r_bottom: float, r_top: float, z0: float, z1: float, thickness: float,
               n: int = 16) -> list[Geom]:
    """A flaring wall (bowl, tumbler) as n tilted boxes."""
    tilt = np.arctan2(r_top - r_bottom, z1 - z0)
    half_len = np.hypot(r_top - r_bottom, z1 - z0) / 2
    r_mid = (r_bottom + r_top) / 2 + thickness / 2
    half_tangent = (r_top + thickness) * np.tan(np.pi / n) * 1.02
    geoms = []
    for a in np.arange(n) * 2 * np.pi / n:
        rot = Rotation.from_euler("z", a) * Rotation.from_euler("y", tilt)
        geoms.append(Geom("box", (thickness / 2, half_tangent, half_len),
                          (r_mid * np.cos(a), r_mid * np.sin(a), (z0 + z1) / 2), _quat(rot)))
    return geoms


def _arc_capsules(center: np.ndarray, radius: float, a0: float, a1: float, radii: np.ndarray,
                  plane: str) -> list[Geom]:
    """Capsules along a circular arc (mug handle, banana); ``plane`` is 'xz' or 'xy'."""
    angles = np.linspace(a0, a1, len(radii) + 1)
    u, v = (0, 2) if plane == "xz" else (0, 1)
    pts = np.zeros((len(angles), 3)) + center
    pts[:, u] += radius * np.cos(angles)
    pts[:, v] += radius * np.sin(angles)
    return [Geom("capsule", (float(r),), fromto=tuple(np.r_[pts[i], pts[i + 1]]))
            for i, r in enumerate(radii)]


def _jitter_color(rng: np.random.Generator, palette: list[tuple[float, float, float]]) -> tuple:
    base = np.asarray(palette[rng.integers(len(palette))])
    rgb = np.clip(base + rng.uniform(-0.05, 0.05, 3), 0, 1)
    return (*map(float, rgb), 1.0)


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


# Palettes (RGB 0..1) and ranges are typical household values [choice].
_PLASTIC = [(0.85, 0.15, 0.15), (0.15, 0.45, 0.85), (0.2, 0.7, 0.3), (0.95, 0.8, 0.2), (0.9, 0.9, 0.9)]
_CARDBOARD = [(0.72, 0.55, 0.35), (0.85, 0.75, 0.55), (0.8, 0.2, 0.2), (0.3, 0.5, 0.8), (0.95, 0.95, 0.9)]
_CERAMIC = [(0.95, 0.95, 0.92), (0.2, 0.35, 0.6), (0.75, 0.2, 0.2), (0.5, 0.6, 0.45)]
_DARK = [(0.05, 0.05, 0.06), (0.15, 0.15, 0.17), (0.75, 0.75, 0.78)]
_METAL = [(0.7, 0.7, 0.72), (0.55, 0.55, 0.58)]


# ------------------------------------------------------------------------------------------------
# The generators: name -> (rng -> spec). Sizes in metres, masses in kg.


def _box(name: str, class_name: str, lx: tuple, ly: tuple, lz: tuple, mass: tuple, palette,
         friction=(0.4, 0.8), category="box") -> Callable[[np.random.Generator], ObjectSpec]:
    def make(rng: np.random.Generator) -> ObjectSpec:
        sx, sy, sz = _u(rng, *lx), _u(rng, *ly), _u(rng, *lz)
        return ObjectSpec(name, class_name, category, (Geom("box", (sx / 2, sy / 2, sz / 2), (0, 0, sz / 2)),),
                          _jitter_color(rng, palette), _u(rng, *mass), _u(rng, *friction))
    return make


def _spoon(rng):
    length, w, t = _u(rng, 0.11, 0.13), _u(rng, 0.010, 0.013), 0.003
    bowl = (_u(rng, 0.020, 0.025), _u(rng, 0.014, 0.018), 0.005)
    geoms = (Geom("box", (length / 2, w / 2, t / 2), (-bowl[0], 0, t / 2)),
             Geom("ellipsoid", bowl, (length / 2, 0, bowl[2])))
    return ObjectSpec("spoon", "spoon", "thin_flat", geoms, _jitter_color(rng, _METAL),
                      _u(rng, 0.02, 0.05), _u(rng, 0.3, 0.5))


def _toothbrush(rng):
    length, w, t = _u(rng, 0.17, 0.19), _u(rng, 0.012, 0.015), _u(rng, 0.008, 0.010)
    head = (0.012, w / 2 - 0.001, _u(rng, 0.003, 0.004))
    geoms = (Geom("box", (length / 2, w / 2, t / 2), (0, 0, t / 2)),
             Geom("box", head, (length / 2 - 0.02, 0, t + head[2])))
    return ObjectSpec("toothbrush", "toothbrush", "thin_flat", geoms, _jitter_color(rng, _PLASTIC),
                      _u(rng, 0.015, 0.025), _u(rng, 0.4, 0.7))


def _cup(name, r, h, wall, mass, palette, handle=False, flare=0.0):
    def make(rng):
        radius, height, t = _u(rng, *r), _u(rng, *h), wall
        bottom = 0.004
        geoms = [Geom("cylinder", (radius, bottom / 2), (0, 0, bottom / 2))]
        if flare > 0:
            geoms += _cone_wall(radius - t, radius - t + flare, bottom, height, t)
        else:
            geoms += _ring(radius - t, radius, bottom, height)
        if handle:
            hr = (height - 0.03) / 2
            geoms += _arc_capsules(np.array([radius - 0.004, 0, height / 2]), hr, -np.pi / 2, np.pi / 2,
                                   np.full(5, 0.0055), "xz")
        return ObjectSpec(name, "cup", "cup", tuple(geoms), _jitter_color(rng, palette), _u(rng, *mass),
                          _u(rng, 0.4, 0.7))
    return make


def _bottle(name, r, h, mass, palette, class_name="bottle", neck=True):
    def make(rng):
        radius, height = _u(rng, *r), _u(rng, *h)
        geoms = [Geom("cylinder", (radius, height / 2), (0, 0, height / 2))]
        if neck:
            shoulder, neck_r, neck_h = 0.02, radius * 0.4, 0.035
            geoms += [Geom("cylinder", ((radius + neck_r) / 2, shoulder / 2), (0, 0, height + shoulder / 2)),
                      Geom("cylinder", (neck_r, neck_h / 2), (0, 0, height + shoulder + neck_h / 2))]
        return ObjectSpec(name, class_name, "bottle", tuple(geoms), _jitter_color(rng, palette),
                          _u(rng, *mass), _u(rng, 0.4, 0.7))
    return make


def _bowl(rng):
    r_bottom, r_top, height, t = _u(rng, 0.035, 0.045), _u(rng, 0.065, 0.08), _u(rng, 0.05, 0.065), 0.005
    geoms = [Geom("cylinder", (r_bottom, t / 2), (0, 0, t / 2))] + _cone_wall(r_bottom, r_top, t, height, t)
    return ObjectSpec("bowl", "bowl", "bowl", tuple(geoms), _jitter_color(rng, _CERAMIC),
                      _u(rng, 0.2, 0.35), _u(rng, 0.4, 0.6))


def _tape(rng):
    r_in, r_out, height = 0.038, _u(rng, 0.048, 0.056), _u(rng, 0.025, 0.05)
    return ObjectSpec("tape_roll", "tape roll", "tape", tuple(_ring(r_in, r_out, 0, height, n=20)),
                      _jitter_color(rng, _CARDBOARD + [(0.8, 0.8, 0.75)]), _u(rng, 0.08, 0.15), _u(rng, 0.5, 0.8))


def _ball(name, class_name, r, mass, palette, friction):
    def make(rng):
        radius = _u(rng, *r)
        return ObjectSpec(name, class_name, "ball", (Geom("sphere", (radius,), (0, 0, radius)),),
                          _jitter_color(rng, palette), _u(rng, *mass), _u(rng, *friction))
    return make


def _banana(rng):
    bend_r, arc = _u(rng, 0.12, 0.15), np.radians(_u(rng, 65, 85))
    r_max = _u(rng, 0.016, 0.019)
    radii = r_max * np.array([0.55, 0.85, 1.0, 1.0, 0.85, 0.55])
    # The arc lies in the table plane, its chord along x, centred on the footprint.
    center = np.array([0.0, -bend_r * (1 + np.cos(arc / 2)) / 2, r_max])
    geoms = _arc_capsules(center, bend_r, np.pi / 2 - arc / 2, np.pi / 2 + arc / 2, radii, "xy")
    return ObjectSpec("banana", "banana", "curved", tuple(geoms), _jitter_color(rng, [(0.95, 0.85, 0.2), (0.8, 0.8, 0.25)]),
                      _u(rng, 0.12, 0.2), _u(rng, 0.5, 0.8))


def _marker(rng):
    r, length = _u(rng, 0.008, 0.01), _u(rng, 0.12, 0.14)
    geom = Geom("capsule", (r,), fromto=(-length / 2, 0, r, length / 2, 0, r))
    return ObjectSpec("marker", "marker", "thin_flat", (geom,), _jitter_color(rng, _PLASTIC + _DARK[:1]),
                      _u(rng, 0.01, 0.02), _u(rng, 0.4, 0.6))


LIBRARY: dict[str, Callable[[np.random.Generator], ObjectSpec]] = {
    # thin flat objects, under 2 cm tall (the dissertation's group-1 of sec. 8.3)
    "spoon": _spoon,
    "toothbrush": _toothbrush,
    "cell_phone": _box("cell_phone", "cell phone", (0.14, 0.16), (0.068, 0.077), (0.007, 0.009),
                       (0.14, 0.2), _DARK, category="thin_flat"),
    "marker": _marker,
    # boxes of several aspect ratios (all narrow sides within the 85 mm stroke)
    "box_cube": _box("box_cube", "box", (0.05, 0.07), (0.05, 0.07), (0.05, 0.07), (0.05, 0.3), _CARDBOARD),
    "box_long": _box("box_long", "box", (0.18, 0.22), (0.04, 0.055), (0.04, 0.055), (0.1, 0.3), _CARDBOARD),
    "box_flat": _box("box_flat", "box", (0.11, 0.15), (0.06, 0.075), (0.025, 0.035), (0.08, 0.25), _CARDBOARD),
    "box_tall": _box("box_tall", "box", (0.05, 0.065), (0.035, 0.045), (0.11, 0.14), (0.1, 0.3), _CARDBOARD),
    "box_small": _box("box_small", "box", (0.025, 0.04), (0.025, 0.04), (0.025, 0.04), (0.01, 0.05), _PLASTIC),
    "remote": _box("remote", "remote", (0.16, 0.2), (0.04, 0.05), (0.018, 0.025), (0.08, 0.15), _DARK),
    # cups and a mug with a handle (hollow: one finger can go inside the wall)
    "cup": _cup("cup", (0.035, 0.04), (0.08, 0.1), 0.003, (0.01, 0.03), _PLASTIC + _CERAMIC[:1]),
    "glass": _cup("glass", (0.028, 0.032), (0.11, 0.14), 0.003, (0.15, 0.25), [(0.8, 0.85, 0.9)], flare=0.006),
    "mug": _cup("mug", (0.038, 0.042), (0.085, 0.1), 0.005, (0.25, 0.35), _CERAMIC, handle=True),
    # bottles and cans
    "bottle": _bottle("bottle", (0.032, 0.036), (0.16, 0.19), (0.3, 0.6), _PLASTIC),
    "bottle_small": _bottle("bottle_small", (0.02, 0.025), (0.08, 0.11), (0.05, 0.15), _PLASTIC),
    "can": _bottle("can", (0.032, 0.034), (0.115, 0.123), (0.2, 0.38), _METAL + _PLASTIC[:2],
                   class_name="can", neck=False),
    # bowl, tape roll
    "bowl": _bowl,
    "tape_roll": _tape,
    # balls
    "tennis_ball": _ball("tennis_ball", "sports ball", (0.032, 0.034), (0.055, 0.06), [(0.8, 0.9, 0.2)], (0.6, 0.9)),
    "golf_ball": _ball("golf_ball", "sports ball", (0.021, 0.0215), (0.045, 0.046), [(0.95, 0.95, 0.95)], (0.4, 0.6)),
    "orange": _ball("orange", "orange", (0.035, 0.042), (0.13, 0.2), [(0.95, 0.55, 0.1)], (0.5, 0.8)),
    # curved
    "banana": _banana,
}


class _Midpoints:
    """Stands in for a generator where a library object draws its parameters: every uniform draw
    is the middle of its range, every integer draw the first choice (the palette's first colour)."""

    def uniform(self, lo: float = 0.0, hi: float = 1.0, size=None):
        return (lo + hi) / 2 if size is None else np.full(size, (lo + hi) / 2)

    def integers(self, lo: int, hi: int | None = None, size=None):
        first = 0 if hi is None else lo
        return first if size is None else np.full(size, first)


def nominal_object(name: str) -> ObjectSpec:
    """A library object at the middle of each of its randomized ranges: the object a database of
    known objects holds for scenes drawn from any seed (their sizes vary a few per cent about it)."""
    if name not in LIBRARY:
        raise KeyError(f"unknown library object {name!r}; known: {', '.join(sorted(LIBRARY))}")
    return LIBRARY[name](_Midpoints())


def is_mesh_path(name: str) -> bool:
    """Whether an object name is a mesh file path (by its suffix) rather than a library or config name."""
    return Path(name).suffix.lower() in MESH_SUFFIXES


def make_object(name: str, rng: np.random.Generator, user: dict[str, "MeshObject"] | None = None) -> ObjectSpec:
    """A library object with randomized parameters, a registered user mesh, or a mesh file path."""
    if name in LIBRARY:
        return LIBRARY[name](rng)
    if user and name in user:
        return user[name].spec()
    if is_mesh_path(name):
        return MeshObject(mesh=Path(name)).spec()
    known = sorted(LIBRARY) + sorted(user or {})
    raise KeyError(f"unknown object {name!r}: not a library name ({', '.join(known)}) nor a mesh file "
                   f"({', '.join(MESH_SUFFIXES)})")


# ------------------------------------------------------------------------------------------------
# User meshes


@dataclass(frozen=True)
class MeshObject:
    """A user's object from a mesh file, as one config entry or a command-line path.

    ``mesh``: any format of :data:`services.core.meshfile.MESH_SUFFIXES` (read there). A URDF gives
    both the visual mesh (its ``<visual>`` elements) and the collision parts (its ``<collision>``).
    ``collision``: a glob of collision files (e.g. V-HACD's ``collision_*.obj``), each part of each file
    one convex part; by default the files ``collision_*.obj`` beside the mesh or in a folder named
    after it are used when present. Without any, the mesh itself gives the parts: part by part when
    every part is a convex solid (a V-HACD file given as the mesh), else a CoACD decomposition.
    The mesh's +z is up; it is placed with its lowest point on the table.
    """

    mesh: Path
    name: str = ""
    class_name: str = "object"
    mass_kg: float = 0.2
    friction: float = 0.6
    scale: float = 1.0                      # file units to metres, e.g. 0.001 for a mesh in millimetres
    collision: str | None = None
    rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.65, 1.0)

    def spec(self) -> ObjectSpec:
        """The object as MuJoCo geoms. The file is read once per (file, modification time, scale,
        collision): trials reset the same object many times."""
        mesh = Path(self.mesh)
        try:
            stamp = mesh.stat().st_mtime_ns
        except OSError:
            stamp = None                   # read_mesh_file names the missing file
        meshes = _mesh_object_geometry(mesh, stamp, float(self.scale), self.collision)
        geoms = [Geom("mesh", mesh="visual", role="visual")]
        geoms += [Geom("mesh", mesh=k, role="collision") for k in meshes if k != "visual"]
        return ObjectSpec(self.name or default_object_name(mesh), self.class_name, "mesh", tuple(geoms), self.rgba,
                          self.mass_kg, self.friction, dict(meshes))


#: File and folder names that say what a file is for, not which object it is (V-HACD's
#: ``collision_vhacd.obj``, ``model.urdf``, ``textured_simple.obj``, ``meshes/model.obj``) [choice].
_ROLE_NAMES = ("model", "mesh", "meshes", "models", "urdf", "collision", "visual", "textured", "vhacd")


def default_object_name(mesh: Path) -> str:
    """The name of an object known by its file alone: the file's stem, or, when that names the file's
    role (``collision_vhacd``, ``model``), the nearest folder above it whose name does not."""
    def is_role(name: str) -> bool:
        return any(name.lower() == r or name.lower().startswith(r + "_") or name.lower().endswith("_" + r)
                   for r in _ROLE_NAMES)

    if not is_role(mesh.stem):
        return mesh.stem
    for folder in Path(mesh).absolute().parents:
        if folder.name and not is_role(folder.name):
            return folder.name
    return mesh.stem


@lru_cache(maxsize=64)
def _mesh_object_geometry(mesh_path: Path, stamp: int | None, scale: float,
                          collision: str | None) -> dict[str, MeshData]:
    """The visual mesh and the convex collision parts of a user object, in its frame O (footprint
    centre at x = y = 0, lowest point at z = 0), metres."""
    visual = read_mesh_file(mesh_path, scale).joined()
    if len(visual.vertices) < 4:          # MuJoCo refuses even a visual mesh of under 4 vertices
        raise MeshFileError(f"{mesh_path}: {len(visual.vertices)} vertices, no solid: no usable collision part")
    parts = _collision_parts(mesh_path, scale, collision)
    if len(visual.faces) > MAX_VISUAL_TRIANGLES:
        visual = _decimated(visual)
    everything = np.vstack([visual.vertices, *parts])     # a URDF's visual and collision may differ
    lo, hi = everything.min(0), everything.max(0)
    shift = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    meshes = {"visual": MeshData(visual.vertices + shift, visual.faces)}
    for i, part in enumerate(parts):
        meshes[f"part{i}"] = MeshData(part + shift, None)
    return meshes


def _collision_parts(mesh_path: Path, scale: float, collision: str | None) -> list[np.ndarray]:
    if mesh_path.suffix.lower() == ".urdf" and collision is None:
        return convex_parts(read_mesh_file(mesh_path, scale, role="collision", check_size=False), collision_file=True)
    pattern = collision
    if pattern is None:
        for cand in (mesh_path.parent / "collision_*.obj", mesh_path.with_suffix("") / "collision_*.obj"):
            if glob.glob(str(cand)):
                pattern = str(cand)
                break
    if pattern is None:
        mesh = read_mesh_file(mesh_path, scale, check_size=False)
        why = is_degenerate(mesh.joined().vertices)
        if why is not None:               # a flat sheet: CoACD would make a plate of it
            raise MeshFileError(f"{mesh_path}: the whole mesh is degenerate, {why}: no usable collision part")
        return convex_parts(mesh, collision_file=False)
    files = sorted(glob.glob(pattern))
    if not files:
        raise MeshFileError(f"{mesh_path}: no collision files match {pattern!r}")
    # A V-HACD file holds one convex part per ``o`` block: each block is a part of its own.
    return [part for f in files
            for part in convex_parts(read_mesh_file(f, scale, check_size=False), collision_file=True)]


def _decimated(part: MeshPart) -> MeshPart:
    """A visual mesh cut to :data:`MAX_VISUAL_TRIANGLES` so that rendering stays fast."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(part.vertices),
                                     o3d.utility.Vector3iVector(part.faces.astype(np.int32)))
    mesh = mesh.simplify_quadric_decimation(MAX_VISUAL_TRIANGLES)
    return MeshPart(part.name, np.asarray(mesh.vertices), np.asarray(mesh.triangles, dtype=np.int64))


def load_object_config(path: str | Path) -> dict[str, MeshObject]:
    """User objects from a TOML file of ``[[object]]`` entries (paths relative to the file)::

        [[object]]
        name = "my_mug"
        mesh = "meshes/mug.obj"             # OBJ, STL, PLY, OFF, GLB/glTF or URDF
        class_name = "cup"
        mass_kg = 0.3
        friction = 0.6
        scale = 0.001                       # optional: file units to metres (here millimetres)
        collision = "meshes/mug/collision_*.obj"   # optional: a glob of collision files
    """
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"object config {path}: {exc}") from None
    out = {}
    fields = {f.name for f in dataclasses.fields(MeshObject)} - {"mesh"}
    for k, entry in enumerate(doc.get("object", [])):
        entry = dict(entry)
        if "mesh" not in entry:
            raise ValueError(f"object config {path}: [[object]] entry {k} has no 'mesh'")
        unknown = set(entry) - fields - {"mesh"}
        if unknown:
            raise ValueError(f"object config {path}: [[object]] entry {k} has unknown keys {sorted(unknown)}; "
                             f"known: mesh, {', '.join(sorted(fields))}")
        if not isinstance(entry["mesh"], str) or (entry.get("collision") is not None
                                                  and not isinstance(entry["collision"], str)):
            raise ValueError(f"object config {path}: [[object]] entry {k}: 'mesh' and 'collision' must be paths (strings)")
        scale = entry.get("scale", 1.0)
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 0 < scale < float("inf"):
            raise ValueError(f"object config {path}: [[object]] entry {k}: 'scale' must be a number > 0 "
                             f"(file units to metres, 0.001 for mm), got {scale!r}")
        mesh = path.parent / entry.pop("mesh")
        if "collision" in entry:
            entry["collision"] = str(path.parent / entry["collision"])
        if "rgba" in entry:
            entry["rgba"] = tuple(entry["rgba"])
        obj = MeshObject(mesh=mesh, **entry)
        obj = replace(obj, name=obj.name or default_object_name(mesh))
        out[obj.name] = obj
    return out
