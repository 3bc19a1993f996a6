"""The simulated objects as triangle meshes, for the known-object database and for evaluation.

An :class:`~services.sim.objects.ObjectSpec` is a set of MuJoCo geoms in the object frame O;
:func:`mesh_of_spec` turns each visible geom into an open3d mesh in O and joins them. The join
keeps faces that lie inside other geoms (where a mug's wall boxes overlap, where its handle enters
the wall): the model scan of ``services.vision.known.model.model_from_mesh`` sees only the outer
surface, so they do no harm. :func:`export_models` writes them as files that
``python -m services.vision.known add NAME --mesh FILE`` takes (``python -m services.sim export-models``).
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from services.sim.objects import Geom, ObjectSpec

#: The exported file format: PLY keeps metres and triangles as they are, and open3d reads it back [choice].
MODEL_SUFFIX = ".ply"

#: Segments around a round primitive: at a 4 cm radius the chord sags 0.34 mm from the true circle,
#: under the D435's depth noise at arm's length [choice].
ROUND_RESOLUTION = 24


def mesh_of_spec(spec: ObjectSpec) -> o3d.geometry.TriangleMesh:
    """The visible geoms of ``spec`` as one triangle mesh in its object frame O (metres)."""
    mesh = o3d.geometry.TriangleMesh()
    for geom in spec.geoms:
        if geom.role != "collision":          # hidden collision parts are not what a camera sees
            mesh += _geom_mesh(geom, spec)
    if len(mesh.triangles) == 0:
        raise ValueError(f"object {spec.name!r} has no visible geoms")
    return mesh


def _geom_mesh(g: Geom, spec: ObjectSpec) -> o3d.geometry.TriangleMesh:
    M = o3d.geometry.TriangleMesh
    if g.type == "mesh":
        data = spec.meshes[g.mesh]
        return M(o3d.utility.Vector3dVector(np.asarray(data.vertices_m, dtype=np.float64)),
                 o3d.utility.Vector3iVector(np.asarray(data.faces, dtype=np.int32)))
    if g.fromto is not None:                  # capsule or cylinder from p0 to p1 (MuJoCo's fromto)
        p0, p1 = np.asarray(g.fromto[:3]), np.asarray(g.fromto[3:])
        half_len, center = np.linalg.norm(p1 - p0) / 2, (p0 + p1) / 2
        R = _rotation_z_to(p1 - p0)
    else:
        half_len = g.size[1] if len(g.size) > 1 else 0.0
        center, R = np.asarray(g.pos), Rotation.from_quat(np.roll(g.quat_wxyz, -1)).as_matrix()
    r = g.size[0]
    if g.type == "box":
        m = M.create_box(*(2 * np.asarray(g.size)))
        m.translate(-np.asarray(g.size))
    elif g.type == "sphere":
        m = M.create_sphere(r, ROUND_RESOLUTION)
    elif g.type == "ellipsoid":
        m = M.create_ellipsoid(*g.size, resolution=ROUND_RESOLUTION)
    elif g.type == "cylinder":
        m = M.create_cylinder(r, 2 * half_len, ROUND_RESOLUTION)
    elif g.type == "capsule":
        m = M.create_cylinder(r, 2 * half_len, ROUND_RESOLUTION)
        for z in (-half_len, half_len):
            m += M.create_sphere(r, ROUND_RESOLUTION).translate((0.0, 0.0, z))
    else:
        raise ValueError(f"object {spec.name!r}: geom type {g.type!r} has no mesh here")
    m.rotate(R, center=(0.0, 0.0, 0.0))
    return m.translate(center)


def _rotation_z_to(axis: np.ndarray) -> np.ndarray:
    """A rotation taking +z to the direction of ``axis`` (MuJoCo's fromto frame, up to a roll)."""
    rot, _ = Rotation.align_vectors([axis], [[0.0, 0.0, 1.0]])
    return rot.as_matrix()


def export_models(specs: Sequence[ObjectSpec], out_dir: str | Path) -> dict[str, Path]:
    """Write each spec's mesh to ``out_dir/<name>.ply`` (in metres, object frame O); a name that
    occurs twice in ``specs`` gets its position appended (``mug_2``). Returns name -> file."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = {}
    for spec in specs:
        counts[spec.name] = counts.get(spec.name, 0) + 1
    files = {}
    for k, spec in enumerate(specs, start=1):
        name = spec.name if counts[spec.name] == 1 else f"{spec.name}_{k}"
        path = out / f"{name}{MODEL_SUFFIX}"
        if not o3d.io.write_triangle_mesh(str(path), mesh_of_spec(spec)):
            raise OSError(f"{path}: could not be written")
        files[name] = path
    return files
