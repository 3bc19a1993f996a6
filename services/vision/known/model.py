"""Point-cloud models of known objects in their object frame O: from a mesh file or a recorded cloud.

Chapter 4.3 keeps a pre-scanned point cloud per known object. A model here is points with outward
unit normals (point-pair features need normals, sec. 4.3) in the object's own frame O, in metres:

* from a mesh (:func:`model_from_mesh`): the mesh is *scanned* by ray casting (open3d
  ``RaycastingScene``) from :data:`SCAN_DIRECTIONS` directions all around it, as a turntable scan
  would see it. Only the first surface each ray hits is kept, so faces hidden inside the object
  (overlapping parts, CAD inner walls) never enter the model, and each normal is turned towards the
  ray it was seen from, so it points out of the object whatever the mesh's winding.
* from a recorded cloud (:func:`model_from_cloud`): its own normals, or normals estimated with
  open3d and oriented consistently, pointing away from the centroid on the whole.

Both are voxel-downsampled to :data:`MODEL_VOXEL_REL` of the object's diameter (the pose estimator
downsamples further for matching). Every problem with the input raises :class:`KnownObjectError`.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d

from services.core.meshfile import MESH_IMPORT, MeshFileError, read_mesh_file

SCAN_DIRECTIONS = 60
"""[choice] Ray-casting directions, spread evenly on the sphere (a Fibonacci lattice): neighbours
are about 26 deg apart, so any surface patch is seen within 13 deg of head-on and only deep, narrow
holes stay unscanned. Measured: 120 directions added 0.4 % (bottle) to 2.1 % (banana) points."""

SCAN_SPACING_REL = 1 / 200
"""[choice] Ray spacing per direction, relative to the object's diameter: finer than the stored
voxel (:data:`MODEL_VOXEL_REL`), so every voxel of a surface facing a direction gets rays."""

MODEL_VOXEL_REL = 1 / 125
"""[choice] Voxel of the stored model relative to the diameter: 1.6 mm on a 20 cm box, finer than
the D435 depth noise at arm's length, and several times finer than the matching voxel of
:mod:`services.vision.known.pose`, which downsamples from it."""

NORMAL_NEIGHBOURS = 30
"""[choice] Neighbours for estimating and orienting the normals of a recorded cloud (open3d's
hybrid search): enough for a stable plane fit at the model voxel."""

MIN_DIAMETER_M = MESH_IMPORT.min_object_size_m
"""A model smaller than this (5 mm) cannot be matched by a D435 at arm's length; usually a mesh in
metres given a ``--scale`` it did not need (the size a mesh file is warned about, an error here)."""

MAX_DIAMETER_M = MESH_IMPORT.max_object_size_m
"""A model larger than this (2 m) is no graspable object; usually a mesh in millimetres given
without ``--scale 0.001``."""

MIN_MODEL_POINTS = 50
"""Fewer model points than this cannot carry the geometry (the second rule of sec. 4.3)."""

CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz", ".npy")


class KnownObjectError(ValueError):
    """Bad input to the known-object database or pose estimator: an unreadable or degenerate model,
    an unknown name, a corrupt database entry, an empty crop. The message says what and where."""


@dataclass(frozen=True)
class ObjectModel:
    """Points and outward unit normals of a known object in its frame O (metres)."""

    points_obj: np.ndarray    # (N, 3) float64
    normals_obj: np.ndarray   # (N, 3) float64, unit, pointing out of the object

    @property
    def diameter_m(self) -> float:
        """The diagonal of the axis-aligned bounds: the scale every relative step refers to."""
        return float(np.linalg.norm(self.points_obj.max(0) - self.points_obj.min(0)))

    def to_o3d(self) -> o3d.geometry.PointCloud:
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points_obj))
        pc.normals = o3d.utility.Vector3dVector(self.normals_obj)
        return pc

    @classmethod
    def from_o3d(cls, pc: o3d.geometry.PointCloud) -> "ObjectModel":
        return cls(np.asarray(pc.points, dtype=np.float64).copy(), np.asarray(pc.normals, dtype=np.float64).copy())


def model_from_mesh(mesh: o3d.geometry.TriangleMesh, scale: float = 1.0, label: str = "mesh") -> ObjectModel:
    """Scan ``mesh`` (in O, units times ``scale`` = metres) from all around into a model."""
    _check_scale(scale)
    if len(mesh.triangles) == 0:
        raise KnownObjectError(f"{label}: the mesh has no triangles")
    vertices = np.asarray(mesh.vertices, dtype=np.float64) * scale
    if not np.isfinite(vertices).all():
        raise KnownObjectError(f"{label}: the mesh has non-finite vertices")
    diameter = _check_diameter(vertices, label, scale)
    tmesh = o3d.t.geometry.TriangleMesh()
    tmesh.vertex.positions = o3d.core.Tensor(vertices.astype(np.float32))
    tmesh.triangle.indices = o3d.core.Tensor(np.asarray(mesh.triangles, dtype=np.int32))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(tmesh)

    center = (vertices.max(0) + vertices.min(0)) / 2
    radius = diameter / 2
    spacing = diameter * SCAN_SPACING_REL
    grid = np.arange(-radius, radius + spacing / 2, spacing)
    gu, gv = (a.ravel() for a in np.meshgrid(grid, grid))
    points, normals = [], []
    for d in _fibonacci_sphere(SCAN_DIRECTIONS):
        # An orthographic bundle of rays along d from a plane outside the bounding sphere.
        u = np.cross(d, [1.0, 0, 0] if abs(d[0]) < 0.9 else [0, 1.0, 0])
        u /= np.linalg.norm(u)
        v = np.cross(d, u)
        origins = center - 1.01 * radius * d + gu[:, None] * u + gv[:, None] * v
        rays = np.hstack([origins, np.broadcast_to(d, origins.shape)]).astype(np.float32)
        hit = scene.cast_rays(o3d.core.Tensor(rays))
        t = hit["t_hit"].numpy()
        ok = np.isfinite(t)
        n = hit["primitive_normals"].numpy()[ok].astype(np.float64)
        n *= -np.sign(n @ d)[:, None]            # turn each normal towards the ray that saw it: outwards
        points.append(origins[ok] + t[ok, None] * d)
        normals.append(n)
    return _finish(np.vstack(points), np.vstack(normals), diameter, label)


def model_from_cloud(points: np.ndarray, normals: np.ndarray | None = None, scale: float = 1.0,
                     label: str = "cloud") -> ObjectModel:
    """A model from a recorded cloud of the object in O; normals are estimated when not given."""
    _check_scale(scale)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < MIN_MODEL_POINTS:
        raise KnownObjectError(f"{label}: expected at least {MIN_MODEL_POINTS} points as an (N, 3) array, "
                               f"got shape {points.shape}")
    points = points * scale
    if not np.isfinite(points).all():
        raise KnownObjectError(f"{label}: the cloud has non-finite points")
    diameter = _check_diameter(points, label, scale)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != points.shape or not np.isfinite(normals).all():
            raise KnownObjectError(f"{label}: normals must be finite and shaped like the points {points.shape}, "
                                   f"got {normals.shape}")
        pc.normals = o3d.utility.Vector3dVector(normals)
        pc = pc.voxel_down_sample(diameter * MODEL_VOXEL_REL)
    else:
        pc = pc.voxel_down_sample(diameter * MODEL_VOXEL_REL)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(diameter * MODEL_VOXEL_REL * 4, NORMAL_NEIGHBOURS))
        pc.orient_normals_consistent_tangent_plane(NORMAL_NEIGHBOURS)
        p, n = np.asarray(pc.points), np.asarray(pc.normals)
        if np.sum((p - p.mean(0)) * n) < 0:     # consistent but inward on the whole: flip all
            pc.normals = o3d.utility.Vector3dVector(-n)
    return _finish(np.asarray(pc.points), np.asarray(pc.normals), diameter, label)


def read_mesh(path: str | Path) -> o3d.geometry.TriangleMesh:
    """A triangle mesh (all parts of the file joined, in the file's units) from any file
    ``services/core/meshfile.py`` reads: OBJ (n-gons, blocks), STL, PLY, OFF, GLB/glTF, URDF (its
    visual meshes). The size is checked after scaling, by :func:`model_from_mesh` (an error there,
    naming ``--scale``), so the reader's unit warning is not asked for."""
    try:
        part = read_mesh_file(path, check_size=False).joined()
    except MeshFileError as exc:
        raise KnownObjectError(str(exc)) from None
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(part.vertices),
                                     o3d.utility.Vector3iVector(part.faces.astype(np.int32)))


def read_cloud(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Points and, where the file has them, normals from a .ply/.pcd/.xyz file or a .npy array
    of shape (N, 3) (points) or (N, 6) (points, normals)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise KnownObjectError(f"{path}: not a cloud file (expected {', '.join(CLOUD_SUFFIXES)})")
    if not path.is_file():
        raise KnownObjectError(f"{path}: no such file")
    if suffix == ".npy":
        try:
            array = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise KnownObjectError(f"{path}: not a readable numpy array ({exc})") from None
        if array.ndim != 2 or array.shape[1] not in (3, 6):
            raise KnownObjectError(f"{path}: expected an (N, 3) or (N, 6) array, got shape {array.shape}")
        return array[:, :3].astype(np.float64), (array[:, 3:].astype(np.float64) if array.shape[1] == 6 else None)
    pc = o3d.io.read_point_cloud(str(path))
    if not pc.has_points():
        raise KnownObjectError(f"{path}: no points could be read")
    return np.asarray(pc.points).copy(), (np.asarray(pc.normals).copy() if pc.has_normals() else None)


def _finish(points: np.ndarray, normals: np.ndarray, diameter: float, label: str) -> ObjectModel:
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc.normals = o3d.utility.Vector3dVector(normals)
    pc = pc.voxel_down_sample(diameter * MODEL_VOXEL_REL)
    pc.normalize_normals()                    # voxel averaging shortens them
    if len(pc.points) < MIN_MODEL_POINTS:
        raise KnownObjectError(f"{label}: only {len(pc.points)} model points after downsampling "
                               f"(at least {MIN_MODEL_POINTS} are needed)")
    return ObjectModel.from_o3d(pc)


def _fibonacci_sphere(n: int) -> np.ndarray:
    """n unit vectors spread evenly over the sphere."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = i * np.pi * (3 - np.sqrt(5))
    r = np.sqrt(1 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _check_scale(scale: float) -> None:
    if not np.isfinite(scale) or scale <= 0:
        raise KnownObjectError(f"scale must be a finite number > 0, got {scale!r}")


def _check_diameter(points_m: np.ndarray, label: str, scale: float) -> float:
    diameter = float(np.linalg.norm(points_m.max(0) - points_m.min(0)))
    if not MIN_DIAMETER_M <= diameter <= MAX_DIAMETER_M:
        raise KnownObjectError(
            f"{label}: the object is {diameter:.4g} m across (scale {scale:g}); a graspable object is "
            f"{MIN_DIAMETER_M} to {MAX_DIAMETER_M} m. Is the unit right (e.g. --scale 0.001 for millimetres)?")
    return diameter
