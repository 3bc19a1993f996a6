"""Mesh files as users bring them: the one reader of mesh files for every service.

The simulated world's user objects (``services/sim/objects.py``, also the scanned YCB objects of
``services/sim/randomized.py``) and the known-object database (``python -m services.vision.known add
--mesh``) read their files here, through trimesh (pinned in pyproject.toml). It lives in
``services/core`` because both the simulator and vision use it, and neither may import the other.

What is read (:data:`MESH_SUFFIXES`):

* OBJ with triangles, quads and n-gons (split into fans); every ``o`` block is a part of its own, or,
  in a file without ``o`` lines, every ``g`` group (V-HACD writes one ``o`` block per convex part;
  other tools write groups). Materials and textures are not read (they may be missing).
* STL (ascii and binary), PLY, OFF: one part each (a multi-solid ascii STL: one per solid).
* GLB/glTF: one part per scene-graph node that holds a mesh, its node transform applied, and the
  file turned from glTF's +y up (the glTF specification) to our +z up.
* URDF: the ``<collision>`` or ``<visual>`` elements of all links (:func:`read_mesh_file`'s ``role``),
  each ``<mesh filename=... scale="sx sy sz">`` (and ``<box>``, ``<cylinder>``, ``<sphere>``) placed
  by its ``<origin xyz rpy>`` and by the joints from the root link (a rigid object: every joint at
  its zero position). Mesh paths are relative to the URDF; ``package://PKG/rest`` is looked for in a
  folder named PKG among the URDF's folder and its ancestors (a ROS package holds its URDF), then
  in a folder PKG beside them, then in each ``$ROS_PACKAGE_PATH`` entry; ``file://`` is a plain path.

Every problem with a file is a :class:`MeshFileError` (a ValueError) naming it. What can be mended
is mended with a warning naming the file and the part: a mesh whose size suggests the wrong unit
(:func:`check_units`, naming the ``--scale`` option and the ``scale`` config key), collision parts
that no hull can be made of (:func:`convex_parts`: fewer than 4 distinct vertices, flat or
zero-volume, which MuJoCo refuses with "at least 4 vertices required" or "coplanar vertices").
"""
from __future__ import annotations

import hashlib
import io
import logging
import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

log = logging.getLogger(__name__)

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf", ".urdf")
"""The mesh file formats read here (by suffix, case ignored)."""

ROLES = ("visual", "collision")
"""What a URDF's meshes are read for; other formats have one geometry for both."""

#: glTF's +y up turned to our +z up: a rotation of +90 deg about x, (x, y, z) -> (x, -z, y).
R_ZUP_YUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


class MeshFileError(ValueError):
    """A mesh file that cannot be used: missing, unknown format, empty, corrupt, or with nothing
    usable left. The message starts with the file's path."""


@dataclass(frozen=True)
class MeshImport:
    """How files are checked and turned into collision parts. Every field is a [choice]."""

    min_object_size_m: float = 0.005
    """[choice] An object whose bounds' diagonal is under 5 mm is no graspable object (a D435 at arm's
    length cannot see it): usually a file in metres given a ``scale`` it did not need."""
    max_object_size_m: float = 2.0
    """[choice] Over 2 m across is no object a wheelchair arm lifts: usually a file in millimetres
    (a 5 cm object then measures 50 m) or centimetres, given without ``scale``."""
    min_part_thickness_m: float = 1e-4
    """[choice] A collision part thinner than 0.1 mm along its thinnest axis is a sheet, not a solid: it
    has no hull MuJoCo accepts when flat, and nothing a 5 mm finger pad could feel when not quite."""
    convex_tolerance_rel: float = 0.02
    """[choice] A closed part counts as convex when it encloses its hull's volume to 2 %: colliding as its
    hull then adds at most that much (on a 5 cm cube, a layer of about 0.2 mm, under the D435's depth
    noise at arm's length). V-HACD's parts are exact hulls (0 %); a scanned pear is 5 % short."""

    def __post_init__(self):
        if not 0 < self.min_object_size_m < self.max_object_size_m:
            raise ValueError(f"MeshImport: need 0 < min_object_size_m < max_object_size_m, got "
                             f"{self.min_object_size_m}, {self.max_object_size_m}")
        if not self.min_part_thickness_m > 0:
            raise ValueError(f"MeshImport.min_part_thickness_m must be > 0, got {self.min_part_thickness_m}")
        if not 0 < self.convex_tolerance_rel < 0.5:
            raise ValueError(f"MeshImport.convex_tolerance_rel must be in (0, 0.5), got {self.convex_tolerance_rel}")


MESH_IMPORT = MeshImport()


@dataclass(frozen=True)
class MeshPart:
    """One part of a mesh file: an OBJ block, a glTF node, a URDF element, or the whole file."""

    name: str
    vertices: np.ndarray    # (V, 3) float64, file units times the scale (metres when the scale is right)
    faces: np.ndarray       # (F, 3) int64 triangles into ``vertices``


@dataclass(frozen=True)
class MeshFile:
    """The triangle parts of one file, in its own frame, scaled."""

    path: Path
    parts: tuple[MeshPart, ...]

    def joined(self) -> MeshPart:
        """All parts as one triangle mesh."""
        offsets = np.cumsum([0] + [len(p.vertices) for p in self.parts])
        return MeshPart(self.path.name, np.vstack([p.vertices for p in self.parts]),
                        np.vstack([p.faces + o for p, o in zip(self.parts, offsets)]))

    @property
    def size_m(self) -> float:
        """The diagonal of the axis-aligned bounds of all parts."""
        v = np.vstack([p.vertices for p in self.parts])
        return float(np.linalg.norm(v.max(0) - v.min(0)))


# ------------------------------------------------------------------------------------------------
# Reading


def read_mesh_file(path: str | Path, scale: float = 1.0, *, role: str = "visual", check_size: bool = True,
                   settings: MeshImport = MESH_IMPORT) -> MeshFile:
    """The parts of a mesh file of any format of :data:`MESH_SUFFIXES`, vertices times ``scale``.

    ``role`` picks a URDF's ``<visual>`` or ``<collision>`` meshes (a URDF without the one falls back
    to the other). ``check_size`` warns about a size that suggests the wrong unit (:func:`check_units`).
    """
    path = Path(path)
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise MeshFileError(f"{path}: scale must be a finite number > 0, got {scale!r}")
    parts = tuple(MeshPart(p.name, p.vertices * float(scale), p.faces) for p in _read_parts(path, role))
    mesh = MeshFile(path, parts)
    if check_size:
        check_units(mesh, settings)
    return mesh


def check_units(mesh: MeshFile, settings: MeshImport = MESH_IMPORT) -> None:
    """Warn when the size of ``mesh`` suggests a wrong unit or scale. A warning, not an error: the
    object may really be that size, and the user decides."""
    size = mesh.size_m
    if size > settings.max_object_size_m:
        log.warning("%s: the mesh is %.4g m across; is it in millimetres or centimetres? Give its unit in "
                    "metres with --scale (command line) or scale (object config), e.g. --scale 0.001 for mm",
                    mesh.path, size)
    elif size < settings.min_object_size_m:
        log.warning("%s: the mesh is only %.4g m across; is its scale right? Check --scale (command line) "
                    "or scale (object config): a file in metres needs none", mesh.path, size)


def _read_parts(path: Path, role: str) -> list[MeshPart]:
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshFileError(f"{path}: unknown mesh format {path.suffix!r} (expected {', '.join(MESH_SUFFIXES)})")
    if not path.is_file():
        raise MeshFileError(f"{path}: no such file")
    if suffix == ".urdf":
        return _read_urdf(path, role)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MeshFileError(f"{path}: cannot be read ({exc.strerror})") from None
    if not data.strip():
        raise MeshFileError(f"{path}: the file is empty")
    scene = _load_scene(path, data)
    parts = []
    for node in scene.graph.nodes_geometry:
        T, geometry_name = scene.graph[node]
        geometry = scene.geometry[geometry_name]
        if not hasattr(geometry, "faces") or len(geometry.faces) == 0:
            continue                                           # points or lines: nothing to collide with
        vertices = np.asarray(geometry.vertices, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
        if suffix in (".glb", ".gltf"):
            vertices = vertices @ R_ZUP_YUP.T
        parts.append(_clean_part(path, str(node), vertices, np.asarray(geometry.faces)))
    parts = [p for p in parts if len(p.faces)]
    if not parts:
        raise MeshFileError(f"{path}: no triangles could be read (empty, or not a {suffix[1:].upper()} mesh)")
    return parts


def _load_scene(path: Path, data: bytes):
    import trimesh

    suffix = path.suffix.lower()
    kwargs = {}
    if suffix == ".obj":
        # Parts are the ``o`` blocks, or the ``g`` groups in a file without ``o`` lines: split by both,
        # an object's material groups would fall apart (and trimesh 5.2.5 carries a group name over
        # into the next object). Materials and textures are not needed.
        text = data.decode("utf-8", errors="replace")
        has_objects = any(line.startswith("o ") or line == "o" for line in text.splitlines())
        kwargs = dict(split_objects=has_objects, split_groups=not has_objects, group_material=False,
                      skip_materials=True)
    try:
        # A file object, so that a gltf's buffers resolve beside it but an OBJ's textures are not looked for.
        resolver = trimesh.resolvers.FilePathResolver(str(path)) if suffix == ".gltf" else None
        return trimesh.load(io.BytesIO(data), file_type=suffix[1:], force="scene", process=False,
                            resolver=resolver, **kwargs)
    except Exception as exc:   # noqa: BLE001: a corrupt file makes trimesh raise any type; named here
        raise MeshFileError(f"{path}: not a readable {suffix[1:].upper()} file ({type(exc).__name__}: {exc})") from None


def _clean_part(path: Path, name: str, vertices: np.ndarray, faces: np.ndarray) -> MeshPart:
    """Shared vertices merged (STL repeats them per face; OBJ's texture seams split them), faces
    that repeat a vertex dropped; non-finite or out-of-range data is a corrupt file."""
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if not np.isfinite(vertices).all():
        raise MeshFileError(f"{path}: part {name!r} has non-finite vertex coordinates")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise MeshFileError(f"{path}: part {name!r} has a face that refers to a vertex that does not exist")
    used, inverse = np.unique(faces.ravel(), return_inverse=True)
    unique, remap = np.unique(vertices[used], axis=0, return_inverse=True)
    faces = remap.ravel()[inverse].reshape(-1, 3)
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    return MeshPart(name, unique, faces[keep])


# ------------------------------------------------------------------------------------------------
# URDF


def _read_urdf(path: Path, role: str) -> list[MeshPart]:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise MeshFileError(f"{path}: not readable URDF XML ({exc})") from None
    if root.tag != "robot":
        raise MeshFileError(f"{path}: not a URDF (the root element is <{root.tag}>, not <robot>)")
    links = {link.get("name", ""): link for link in root.findall("link")}
    if not links:
        raise MeshFileError(f"{path}: the URDF has no <link>")
    T_root_link = _link_poses(path, root, links)
    if not any(link.find(role) is not None for link in links.values()):
        role = "collision" if role == "visual" else "visual"   # a URDF with one geometry for both
    parts = []
    for link_name, link in links.items():
        for k, element in enumerate(link.findall(role)):
            T = T_root_link[link_name] @ _origin(path, element.find("origin"))
            for part in _urdf_geometry(path, element.find("geometry"), f"{link_name}/{role}{k}"):
                parts.append(MeshPart(part.name, part.vertices @ T[:3, :3].T + T[:3, 3], part.faces))
    if not parts:
        raise MeshFileError(f"{path}: the URDF has no <visual> or <collision> geometry")
    return parts


def _link_poses(path: Path, root: ET.Element, links: dict[str, ET.Element]) -> dict[str, np.ndarray]:
    """Each link's pose in the root link's frame, every joint at its zero position."""
    children: dict[str, list[tuple[str, np.ndarray]]] = {}
    is_child = set()
    for joint in root.findall("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None or parent.get("link") not in links or child.get("link") not in links:
            raise MeshFileError(f"{path}: joint {joint.get('name')!r} does not join two links of the file")
        if joint.get("type", "fixed") != "fixed":
            log.warning("%s: joint %r is %s; the object is rigid, taken with the joint at zero",
                        path, joint.get("name"), joint.get("type"))
        children.setdefault(parent.get("link"), []).append((child.get("link"), _origin(path, joint.find("origin"))))
        is_child.add(child.get("link"))
    roots = [name for name in links if name not in is_child]
    if len(roots) != 1:
        raise MeshFileError(f"{path}: the links form no single tree (root links: {roots})")
    poses, todo = {roots[0]: np.eye(4)}, [roots[0]]
    while todo:
        name = todo.pop()
        for child, T in children.get(name, []):
            if child in poses:
                raise MeshFileError(f"{path}: link {child!r} is reached twice through the joints")
            poses[child] = poses[name] @ T
            todo.append(child)
    return poses


def _numbers(path: Path, text: str | None, n: int, what: str, default: tuple[float, ...]) -> np.ndarray:
    if text is None:
        return np.asarray(default, dtype=np.float64)
    try:
        values = np.asarray([float(t) for t in text.split()], dtype=np.float64)
    except ValueError:
        values = np.zeros(0)
    if len(values) == 1 and n == 3 and what == "scale":
        values = np.repeat(values, 3)                            # a uniform scale written once
    if len(values) != n or not np.isfinite(values).all():
        raise MeshFileError(f"{path}: {what}={text!r} is not {n} finite numbers")
    return values


def _origin(path: Path, element: ET.Element | None) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    if element is not None:
        T[:3, 3] = _numbers(path, element.get("xyz"), 3, "xyz", (0.0, 0.0, 0.0))
        rpy = _numbers(path, element.get("rpy"), 3, "rpy", (0.0, 0.0, 0.0))
        T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()   # URDF: fixed-axis roll, pitch, yaw
    return T


def _urdf_geometry(path: Path, geometry: ET.Element | None, name: str) -> list[MeshPart]:
    import trimesh

    if geometry is None or len(geometry) == 0:
        raise MeshFileError(f"{path}: {name} has no <geometry>")
    shape = geometry[0]
    if shape.tag == "mesh":
        filename = shape.get("filename")
        if not filename:
            raise MeshFileError(f"{path}: {name}: <mesh> has no filename")
        scale = _numbers(path, shape.get("scale"), 3, "scale", (1.0, 1.0, 1.0))
        if (scale <= 0).any():
            raise MeshFileError(f"{path}: {name}: scale={shape.get('scale')!r} must be > 0")
        mesh_path = resolve_urdf_path(path, filename)
        if mesh_path.suffix.lower() == ".urdf":
            raise MeshFileError(f"{path}: {name}: a URDF cannot take another URDF as a mesh")
        return [MeshPart(f"{name}/{p.name}", p.vertices * scale, p.faces) for p in _read_parts(mesh_path, "visual")]
    if shape.tag == "box":
        size = _numbers(path, shape.get("size"), 3, "size", (math.nan,) * 3)
        solid = trimesh.creation.box(size)
    elif shape.tag == "cylinder":
        r = _numbers(path, shape.get("radius"), 1, "radius", (math.nan,))[0]
        h = _numbers(path, shape.get("length"), 1, "length", (math.nan,))[0]
        solid = trimesh.creation.cylinder(r, h, sections=32)
    elif shape.tag == "sphere":
        solid = trimesh.creation.icosphere(3, _numbers(path, shape.get("radius"), 1, "radius", (math.nan,))[0])
    else:
        raise MeshFileError(f"{path}: {name}: geometry <{shape.tag}> is not read (mesh, box, cylinder, sphere are)")
    return [MeshPart(f"{name}/{shape.tag}", np.asarray(solid.vertices, dtype=np.float64),
                     np.asarray(solid.faces, dtype=np.int64))]


def resolve_urdf_path(urdf: Path, filename: str) -> Path:
    """A URDF mesh filename as a path: relative to the URDF, ``file://`` as given, and
    ``package://PKG/rest`` in a folder named PKG among the URDF's folder and its ancestors, else in a
    folder PKG beside one of them, else in a ``$ROS_PACKAGE_PATH`` entry (the first that exists)."""
    if filename.startswith("file://"):
        return Path(filename[len("file://"):])
    if not filename.startswith("package://"):
        return urdf.parent / filename
    package, _, rest = filename[len("package://"):].partition("/")
    folders = [urdf.parent.resolve(), *urdf.parent.resolve().parents]
    candidates = [f / rest for f in folders if f.name == package] + [f / package / rest for f in folders]
    for entry in filter(None, os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep)):
        candidates += [Path(entry) / rest] if Path(entry).name == package else [Path(entry) / package / rest]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise MeshFileError(f"{urdf}: {filename} not found: no folder {package!r} holding {rest!r} among the "
                        f"URDF's folder, its ancestors and $ROS_PACKAGE_PATH")


# ------------------------------------------------------------------------------------------------
# Collision parts


def enclosed_volume_m3(part: MeshPart) -> float:
    """The volume a closed, consistently wound triangle mesh encloses (the divergence theorem)."""
    a, b, c = (part.vertices[part.faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def thickness_m(vertices: np.ndarray) -> float:
    """The extent of ``vertices`` along their thinnest principal axis."""
    centred = vertices - vertices.mean(0)
    _, _, axes = np.linalg.svd(centred, full_matrices=False)
    return float(np.ptp(centred @ axes[-1]))


def is_degenerate(vertices: np.ndarray, settings: MeshImport = MESH_IMPORT) -> str | None:
    """Why no hull MuJoCo accepts can be made of ``vertices`` (None when one can)."""
    distinct = len(np.unique(np.round(vertices, 12), axis=0))
    if distinct < 4:
        return f"{distinct} distinct vertices (a hull needs 4)"
    thin = thickness_m(vertices)
    if thin < settings.min_part_thickness_m:
        return f"flat or zero-volume ({thin * 1e3:.3g} mm thick, under {settings.min_part_thickness_m * 1e3:g} mm)"
    return None


def usable_parts(parts: Sequence[tuple[str, np.ndarray]], label: str,
                 settings: MeshImport = MESH_IMPORT) -> list[np.ndarray]:
    """The vertex arrays of ``parts`` (name, vertices) that make a hull; the others dropped with a
    warning naming ``label`` (the file) and the part."""
    out = []
    for name, vertices in parts:
        why = is_degenerate(vertices, settings)
        if why is None:
            out.append(vertices)
        else:
            log.warning("%s: collision part %s dropped: %s", label, name, why)
    return out


def is_convex(part: MeshPart, settings: MeshImport = MESH_IMPORT) -> bool:
    """Whether ``part`` is a convex solid: closed (every edge shared by two faces; an open patch of a
    surface, such as a bowl's inside, is no solid), and enclosing its hull's volume to the tolerance
    (overlapping solids in one mesh, or a concave one, do not)."""
    from scipy.spatial import ConvexHull, QhullError

    if is_degenerate(part.vertices, settings) is not None:
        return False
    edges = np.sort(part.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges[:, 0] * len(part.vertices) + edges[:, 1], return_counts=True)
    if not (counts == 2).all():
        return False
    try:
        hull_m3 = ConvexHull(part.vertices).volume
    except QhullError:
        return False
    return abs(abs(enclosed_volume_m3(part)) / hull_m3 - 1.0) <= settings.convex_tolerance_rel


def convex_parts(mesh: MeshFile, *, collision_file: bool, settings: MeshImport = MESH_IMPORT) -> list[np.ndarray]:
    """The convex collision parts (vertex arrays; MuJoCo takes each one's hull) of ``mesh``.

    A collision file (``collision_file``: given as such, V-HACD's output) has one convex part per
    part of the file. Any other mesh is taken part by part when every part is a convex solid (a
    V-HACD file given as the object's only mesh, or a convex object), else decomposed with CoACD.
    Degenerate parts are dropped with a warning; nothing usable left is a :class:`MeshFileError`.
    """
    if collision_file or all(is_convex(p, settings) for p in mesh.parts):
        parts = usable_parts([(p.name, p.vertices) for p in mesh.parts], str(mesh.path), settings)
    else:
        joined = mesh.joined()
        decomposed = convex_decomposition(joined.vertices, joined.faces, label=str(mesh.path))
        parts = usable_parts([(f"{k} (CoACD)", v) for k, v in enumerate(decomposed)], str(mesh.path), settings)
    if not parts:
        raise MeshFileError(f"{mesh.path}: no usable collision part is left (every part is degenerate)")
    return parts


def convex_decomposition(vertices: np.ndarray, faces: np.ndarray, label: str = "mesh") -> list[np.ndarray]:
    """Convex parts (vertex arrays) of a mesh with CoACD, cached on disk by content; the hull without it."""
    try:
        import coacd
    except ImportError:
        log.warning("%s: no collision parts and coacd is not installed: it collides as its convex hull", label)
        return [vertices]
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    key = hashlib.sha1(vertices.tobytes() + faces.tobytes()).hexdigest()[:16]
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "hitl-sim" / f"coacd-{key}.npz"
    if cache.exists():
        with np.load(cache) as z:
            return [z[k] for k in sorted(z.files, key=int)]
    coacd.set_log_level("error")
    parts = [np.asarray(p[0], dtype=np.float64) for p in coacd.run_coacd(coacd.Mesh(vertices, faces))]
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez(cache, **{str(i): p for i, p in enumerate(parts)})
    return parts
