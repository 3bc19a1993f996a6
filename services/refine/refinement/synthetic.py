"""Synthetic fused clouds for tests, benches and the CLI's demo: boxes, cylinders and a table,
sampled like a two-view D435 cloud after voxel filtering.

[choice] Surfaces are sampled uniformly at DENSITY_PER_M2 (one point per 6.25 mm^2, a 2.5 mm
spacing: a 6 cm box gives about 2500 points) with Gaussian noise of NOISE_M; faces that look down
(the cameras see the scene from above) and the table under an object are left out.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DENSITY_PER_M2 = 160_000.0
NOISE_M = 0.0007
TABLE_SPACING_M = 0.004
_DOWN = -0.7  # faces whose normal has a base z below this are not seen


def pose(xyz_m=(0.0, 0.0, 0.0), R: np.ndarray | None = None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = xyz_m
    return T


def _transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


def _count(area_m2: float, rng: np.random.Generator, density: float) -> int:
    return int(rng.poisson(area_m2 * density))


def box(size_m, T_base_obj: np.ndarray, rng: np.random.Generator, density: float = DENSITY_PER_M2,
        noise_m: float = NOISE_M) -> np.ndarray:
    """Points on the faces of a box centred on its frame, except those facing down."""
    half = np.asarray(size_m, float) / 2
    out = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        for sign in (-1.0, 1.0):
            normal_base = T_base_obj[:3, axis] * sign
            if normal_base[2] < _DOWN:
                continue
            n = _count(4 * half[u] * half[v], rng, density)
            p = np.zeros((n, 3))
            p[:, u] = rng.uniform(-half[u], half[u], n)
            p[:, v] = rng.uniform(-half[v], half[v], n)
            p[:, axis] = sign * half[axis]
            out.append(p)
    return _noisy(_transform(T_base_obj, np.concatenate(out)), rng, noise_m)


def cylinder(radius_m: float, length_m: float, T_base_obj: np.ndarray, rng: np.random.Generator,
             density: float = DENSITY_PER_M2, noise_m: float = NOISE_M) -> np.ndarray:
    """Points on a cylinder along its frame's z, centred on it: the side where it does not look
    down, and the caps that do not."""
    n = _count(2 * np.pi * radius_m * length_m, rng, density)
    phi = rng.uniform(0, 2 * np.pi, n)
    side = np.column_stack([radius_m * np.cos(phi), radius_m * np.sin(phi), rng.uniform(-length_m / 2, length_m / 2, n)])
    normals = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(n)]) @ T_base_obj[:3, :3].T
    parts = [side[normals[:, 2] >= _DOWN]]
    for sign in (-1.0, 1.0):
        if (T_base_obj[:3, 2] * sign)[2] < _DOWN:
            continue
        m = _count(np.pi * radius_m**2, rng, density)
        r = radius_m * np.sqrt(rng.uniform(0, 1, m))
        a = rng.uniform(0, 2 * np.pi, m)
        parts.append(np.column_stack([r * np.cos(a), r * np.sin(a), np.full(m, sign * length_m / 2)]))
    return _noisy(_transform(T_base_obj, np.concatenate(parts)), rng, noise_m)


def table(rng: np.random.Generator, centre_xy=(0.5, 0.0), half_size_m=(0.25, 0.25), z_m: float = 0.0,
          spacing_m: float = TABLE_SPACING_M, noise_m: float = NOISE_M, hidden_by=()) -> np.ndarray:
    """A grid of table points, without those under the given object clouds (seen from above)."""
    xs = np.arange(centre_xy[0] - half_size_m[0], centre_xy[0] + half_size_m[0], spacing_m)
    ys = np.arange(centre_xy[1] - half_size_m[1], centre_xy[1] + half_size_m[1], spacing_m)
    X, Y = np.meshgrid(xs, ys)
    P = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, z_m)])
    for obj in hidden_by:
        lo, hi = obj[:, :2].min(axis=0), obj[:, :2].max(axis=0)
        P = P[~np.all((P[:, :2] > lo) & (P[:, :2] < hi), axis=1)]
    return _noisy(P, rng, noise_m)


def _noisy(points: np.ndarray, rng: np.random.Generator, noise_m: float) -> np.ndarray:
    return points + rng.normal(0.0, noise_m, points.shape) if noise_m else points


def top_down(xyz_m, closing_xy=(1.0, 0.0)) -> np.ndarray:
    """A grasp pointing straight down at ``xyz_m`` (G's origin), closing along ``closing_xy``."""
    x = np.array([closing_xy[0], closing_xy[1], 0.0])
    x /= np.linalg.norm(x)
    z = np.array([0.0, 0.0, -1.0])
    return pose(xyz_m, np.column_stack([x, np.cross(z, x), z]))


def side(xyz_m, approach_xy=(1.0, 0.0)) -> np.ndarray:
    """A horizontal grasp at ``xyz_m`` approaching along ``approach_xy``, finger width vertical."""
    z = np.array([approach_xy[0], approach_xy[1], 0.0])
    z /= np.linalg.norm(z)
    y = np.array([0.0, 0.0, 1.0])
    return pose(xyz_m, np.column_stack([np.cross(y, z), y, z]))


@dataclass(frozen=True)
class Scene:
    object_points: np.ndarray
    scene_points: np.ndarray
    T_base_grasp: np.ndarray


def box_on_table(seed: int = 0, size_m=(0.06, 0.05, 0.05), centre_xy=(0.5, 0.0), yaw_rad: float = 0.0,
                 neighbours: tuple[tuple[tuple, tuple], ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """(object cloud, scene cloud) of a box standing on the table at z = 0; ``neighbours`` are
    (size, centre_xy) of more boxes, in the scene only. The scene holds the object's points too."""
    rng = np.random.default_rng(seed)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    obj = box(size_m, pose((*centre_xy, size_m[2] / 2), R), rng)
    others = [box(n_size, pose((*n_xy, n_size[2] / 2)), rng) for n_size, n_xy in neighbours]
    scene = np.concatenate([table(rng, centre_xy, hidden_by=[obj, *others]), obj, *others])
    return obj, scene


# --- thin flat objects seen by a top-down camera (path b1) -----------------------------------------
D435_K = np.array([[615.0, 0.0, 320.0], [0.0, 615.0, 240.0], [0.0, 0.0, 1.0]])
"""The D435 colour stream at 640 x 480 (as the simulated camera)."""


def top_down_camera(xyz_m=(0.5, 0.0, 0.45)) -> np.ndarray:
    """T_base_cam of a camera looking straight down (optical z = -z_B, x = x_B, y = -y_B)."""
    return pose(xyz_m, np.column_stack([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]))


def rectangle_footprint(centre_xy, half_size_m, yaw_rad: float):
    """inside(xy) of a rectangle on the table."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    R = np.array([[c, -s], [s, c]])
    return lambda xy: np.all(np.abs((np.asarray(xy) - centre_xy) @ R) <= half_size_m, axis=-1)


def spoon_footprint(centre_xy, yaw_rad: float, handle=(0.12, 0.012), bowl=(0.06, 0.04)):
    """inside(xy) of a spoon: a handle (length, width) ending in an elliptic bowl (length, width),
    along ``yaw_rad``; ``centre_xy`` is where handle and bowl meet."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    R = np.array([[c, -s], [s, c]])

    def inside(xy):
        u = (np.asarray(xy) - centre_xy) @ R
        in_handle = (u[..., 0] <= 0) & (u[..., 0] >= -handle[0]) & (np.abs(u[..., 1]) <= handle[1] / 2)
        in_bowl = ((u[..., 0] - bowl[0] / 2) / (bowl[0] / 2)) ** 2 + (u[..., 1] / (bowl[1] / 2)) ** 2 <= 1
        return in_handle | in_bowl

    return inside


def flat_object(inside, height_m: float, rng: np.random.Generator, bbox=((0.3, -0.2), (0.7, 0.2)),
                density: float = DENSITY_PER_M2, noise_m: float = NOISE_M) -> np.ndarray:
    """The top face of a thin object of the given footprint and height (its sides are too low to
    show in a fused cloud)."""
    (x0, y0), (x1, y1) = bbox
    n = _count((x1 - x0) * (y1 - y0), rng, density)
    xy = np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)])
    xy = xy[inside(xy)]
    return _noisy(np.column_stack([xy, np.full(len(xy), height_m)]), rng, noise_m)


def camera_mask(inside, height_m: float, T_base_cam: np.ndarray, K: np.ndarray = D435_K,
                shape=(480, 640)) -> np.ndarray:
    """The segmentation mask of the footprint at ``height_m`` as the camera sees it."""
    v, u = np.mgrid[0:shape[0], 0:shape[1]]
    pixels = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    rays = pixels @ np.linalg.inv(K).T @ T_base_cam[:3, :3].T
    t = (height_m - T_base_cam[2, 3]) / rays[:, 2]
    return inside(T_base_cam[:2, 3] + t[:, None] * rays[:, :2]).reshape(shape)


def flat_on_table(inside, height_m: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(object cloud, scene cloud) of a thin object on the table at z = 0."""
    rng = np.random.default_rng(seed)
    obj = flat_object(inside, height_m, rng)
    tab = table(rng)
    return obj, np.concatenate([tab[~inside(tab[:, :2])], obj])
