"""The simulated world as the known-object and fusion code sees it: object meshes, frames, views.

* :func:`mesh_of_spec`: an :class:`~services.sim.objects.ObjectSpec` is a set of MuJoCo geoms in
  the object frame O; each visible geom becomes an open3d mesh in O and they are joined. The join
  keeps faces that lie inside other geoms (where a mug's wall boxes overlap, where its handle
  enters the wall): the model scan of :func:`services.vision.known.model.model_from_mesh` sees
  only the outer surface, so they do no harm.
* :func:`rgbd_of`: a simulated frame as :class:`~services.core.frames.RGBD`.
* :func:`look_at`: the gripper pose that points the hand camera at a point.
* :func:`pose_error`: a pose against the ground truth, up to the object's symmetries.

For the tests, the benchmark and a simulated demo; the vision service itself never imports this.
"""
from __future__ import annotations

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from schemas.sensing import Intrinsics
from services.sim.camera import Frame
from services.sim.objects import Geom, ObjectSpec
from services.core.frames import RGBD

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


def rgbd_of(frame: Frame) -> RGBD:
    """A simulated frame as RGBD (its ground-truth instance ids stay with the simulated frame)."""
    k = frame.intrinsics
    return RGBD(color_rgb=frame.color_rgb, depth_m=frame.depth_m, T_base_cam=frame.T_base_cam,
                intrinsics=Intrinsics(width_px=k.width_px, height_px=k.height_px, fx_px=k.fx_px, fy_px=k.fy_px,
                                      cx_px=k.cx_px, cy_px=k.cy_px),
                stamp_s=frame.stamp_s, camera=frame.camera)


def look_at(eye_base, target_base, T_gripper_cam: np.ndarray) -> np.ndarray:
    """T_base_gripper that puts the camera optical frame at ``eye_base`` looking at ``target_base``
    (both in B, metres), its image x axis horizontal, so the image is upright."""
    eye, target = np.asarray(eye_base, float), np.asarray(target_base, float)
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:                       # straight down: image x along -y of B
        x = np.array([0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    T_base_cam = np.eye(4)
    T_base_cam[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T_base_cam[:3, 3] = eye
    return T_base_cam @ np.linalg.inv(T_gripper_cam)


SYMMETRY_TOLERANCE_M = 0.002
"""A turn is a symmetry for evaluation when it moves no surface sample farther than this off the
surface: about the D435's depth noise at arm's length, so what the camera cannot tell apart (a box
whose sides differ by 1 mm turned a quarter) is no error of the pose estimate."""


def symmetries(spec: ObjectSpec) -> list[np.ndarray]:
    """Transforms S in O with mesh(S p) = mesh(p) within SYMMETRY_TOLERANCE_M, among the 24 turns
    that map the axes of O onto each other about the centre of the object's bounds: the 4 half-turns
    of a box (more when two sides are equal), 2 of the banana, the identity of a mug. (The turn about
    a round object's axis is left to ``pose_error(round_about_z=True)``.)"""
    mesh = mesh_of_spec(spec)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    vertices, triangles = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    samples = np.vstack([vertices, vertices[triangles].mean(1)])           # corners and face centres
    center = (mesh.get_min_bound() + mesh.get_max_bound()) / 2
    out = []
    for R in Rotation.create_group("O").as_matrix():                       # the cube's 24 turns
        S = np.eye(4)
        S[:3, :3] = np.round(R)
        S[:3, 3] = center - S[:3, :3] @ center
        moved = (samples @ S[:3, :3].T + S[:3, 3]).astype(np.float32)
        if scene.compute_distance(o3d.core.Tensor(moved)).numpy().max() < SYMMETRY_TOLERANCE_M:
            out.append(S)
    return out


def pose_error(T_est: np.ndarray, T_true: np.ndarray, spec: ObjectSpec, round_about_z: bool = False) -> tuple[float, float]:
    """(translation m, rotation deg) of T_est against T_true, the smallest over the object's
    symmetries; ``round_about_z``: a body of revolution about z_O, only the axis direction counts."""
    best = (np.inf, np.inf)
    for S in symmetries(spec):
        T = T_true @ S
        dt = float(np.linalg.norm(T_est[:3, 3] - T[:3, 3]))
        if round_about_z:
            cos = np.clip(T_est[:3, 2] @ T[:3, 2], -1, 1)
            dr = float(np.degrees(np.arccos(cos)))
        else:
            dr = float(np.degrees(Rotation.from_matrix(T[:3, :3].T @ T_est[:3, :3]).magnitude()))
        if dt + np.radians(dr) * 0.1 < best[0] + np.radians(best[1]) * 0.1:   # nearest twin; 1 rad ~ 0.1 m, an object's size
            best = (dt, dr)
    return best
