"""The two-view fusion after the scan against the simulated world's true surfaces: ``python -m bench.fusion``.

Five scenes of the object library, each seen from the two view poses of ``tests/vision/test_fusion.py``
(about 45 deg apart round the clicked object). View 0 is prepared first, as the workflow prepares it
while the arm moves (``ViewCache.reference``); then the fusion of both views is timed, as after the
scan (median of 5, one thread). Against the true surfaces (the objects' meshes and the table plane):
the fused points' distance (median, 99th percentile, how many lie more than 5 mm off) and the
normals' angle error; and the share of view 1 that the fusion added (``ViewAlignment.added``).
"""
from __future__ import annotations

from bench.common import one_thread_env

one_thread_env()  # before numpy loads its thread pools

import time  # noqa: E402

import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402

import services.sim  # noqa: E402,F401  (sets MUJOCO_GL before mujoco is imported)
from bench.common import row, write_results  # noqa: E402
from services.sim.evaluation import look_at  # noqa: E402
from services.sim.meshes import mesh_of_spec  # noqa: E402
from services.sim.world import SimWorld  # noqa: E402
from services.vision.fusion import ViewCache, fuse_views  # noqa: E402

#: (objects, seed, the clicked object's index)
SCENES = [(["box_long", "mug", "bottle"], 1, 1), (["can", "box_small"], 2, 0), (["box_cube", "cup"], 3, 1),
          (["cup", "box_small"], 10, 0), (["bottle_small", "box_cube"], 6, 0)]
VIEW_EYES_M = [(0.25, -0.12, 0.45), (0.3, 0.2, 0.4)]
REPEATS = 5
OFF_M = 0.005


def captured() -> list[tuple[str, np.ndarray, o3d.t.geometry.RaycastingScene, float, list]]:
    """Per scene: its name, the clicked point, the true surfaces, the table's height and the two frames."""
    out = []
    with SimWorld() as world:
        for objects, seed, target in SCENES:
            truth = world.reset(seed, objects)
            center = truth[target].T_base_obj[:3, 3] + (0.0, 0.0, 0.05)
            surfaces, lowest = o3d.t.geometry.RaycastingScene(), []
            for k, t in enumerate(truth):
                mesh = mesh_of_spec(world.objects[k]).transform(t.T_base_obj)
                lowest.append(np.asarray(mesh.vertices)[:, 2].min())
                surfaces.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
            frames = []
            for eye in VIEW_EYES_M:
                world.move_to(look_at(eye, center, world.T_gripper_cam), speed_mps=0.5)
                assert world.run_until_idle()
                (frame,), _ = world.capture_with_ids(1)
                frames.append(frame)
            out.append(("+".join(objects), center, surfaces, min(lowest), frames))
    return out


def main() -> None:
    rows = []
    for name, center, surfaces, table_z, frames in captured():
        seconds = []
        for _ in range(REPEATS):
            cache = ViewCache()
            cache.reference(frames[0], center)            # the prepare step, during the scan
            start = time.perf_counter()
            fused = fuse_views(frames, center, cache=cache)
            seconds.append(time.perf_counter() - start)
        points = fused.points_base.astype(np.float32)
        nearest = surfaces.compute_closest_points(o3d.core.Tensor(points))
        to_object = np.linalg.norm(nearest["points"].numpy() - points, axis=1)
        to_table = np.abs(points[:, 2] - table_z)
        distance = np.minimum(to_object, to_table)
        true_normal = np.where((to_object < to_table)[:, None], nearest["primitive_normals"].numpy(), (0.0, 0.0, 1.0))
        error_deg = np.degrees(np.arccos(np.clip(np.abs(np.sum(fused.normals_base * true_normal, axis=1)), 0.0, 1.0)))
        rows += [row(f"fusion after the prepare step: {name}", np.median(seconds) * 1e3, "ms", "after the scan"),
                 row(f"points: {name}", len(points), "points"),
                 row(f"share of view 1 added: {name}", fused.alignments[1].added, ""),
                 row(f"distance to the true surface, median / p99: {name}", np.median(distance) * 1e3, "mm",
                     p99_mm=float(np.percentile(distance, 99) * 1e3), off_5mm=int((distance > OFF_M).sum())),
                 row(f"normal error, median / p90: {name}", np.median(error_deg), "deg",
                     p90_deg=float(np.percentile(error_deg, 90)))]
    write_results("fusion", rows, notes="one thread; view 0 prepared first; true surfaces from the simulated world")


if __name__ == "__main__":
    main()
