"""Refine a grasp on a cloud file and write a picture per stage and the result as JSON.

    python -m services.refine.refinement OBJECT.ply [--scene SCENE.pcd] [--grasp x y z qx qy qz qw] --out DIR
    python -m services.refine.refinement --demo --out DIR

Clouds: .ply / .pcd (read with Open3D) or .npy holding an (N, 3) array, base frame, metres. Without
--grasp the default top-down grasp over the object is refined (path b1 of Fig. 7.1). --demo makes a
synthetic yawed box on a table with an off-centre, too-shallow grasp.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from . import synthetic
from .draw import write_stages
from .inputs import RefinementInputError
from .pipeline import refine_grasp


def load_cloud(path: Path) -> np.ndarray:
    """(N, 3) points from a .npy, .ply or .pcd file."""
    suffix = path.suffix.lower()
    if suffix == ".npy":
        return np.load(path, allow_pickle=False)
    if suffix in (".ply", ".pcd"):
        import open3d as o3d  # only here: the library needs libusb at import

        cloud = o3d.io.read_point_cloud(str(path))
        if cloud.is_empty():
            raise ValueError(f"{path}: no points read")
        return np.asarray(cloud.points)
    raise ValueError(f"{path}: unknown cloud format {suffix!r} (use .npy, .ply or .pcd)")


def grasp_from_xyz_xyzw(values: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(values[3:]).as_matrix()
    T[:3, 3] = values[:3]
    return T


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.refine.refinement", description=__doc__.splitlines()[0])
    parser.add_argument("object", nargs="?", type=Path, help="object cloud (.ply, .pcd, .npy)")
    parser.add_argument("--scene", type=Path, help="scene cloud (.ply, .pcd, .npy)")
    parser.add_argument("--grasp", type=float, nargs=7, metavar=("X", "Y", "Z", "QX", "QY", "QZ", "QW"),
                        help="initial T_base_gripper as position (m) and quaternion; default: top-down")
    parser.add_argument("--demo", action="store_true", help="refine on a synthetic scene instead of files")
    parser.add_argument("--out", type=Path, required=True, help="folder for <stage>.png and result.json")
    args = parser.parse_args(argv)

    try:
        if args.demo:
            obj, scene = synthetic.box_on_table(0, yaw_rad=np.radians(12))
            T = synthetic.top_down((0.51, 0.006, 0.05 + 0.045), closing_xy=(1.0, 0.0))
        elif args.object is None:
            parser.error("give an object cloud or --demo")
        else:
            obj = load_cloud(args.object)
            scene = None if args.scene is None else load_cloud(args.scene)
            T = None if args.grasp is None else grasp_from_xyz_xyzw(args.grasp)
        result = refine_grasp(T, obj, scene)
    except (RefinementInputError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    paths = write_stages(result, obj, scene, args.out)
    (args.out / "result.json").write_text(json.dumps(result.to_dict(), indent=2) + "\n")
    before = result.quality_before.score if result.quality_before else None
    after = result.quality_after.score if result.quality_after else None
    print(f"score {before} -> {after}; warnings: {', '.join(result.warnings) or 'none'}; "
          f"{result.timings_s['total'] * 1e3:.1f} ms")
    print("\n".join(str(p) for p in [*paths, args.out / "result.json"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
