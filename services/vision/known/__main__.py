"""python -m services.vision.known: manage the known-object database (dissertation sec. 4.3).

    python -m services.vision.known add NAME --mesh FILE [--scale S] [--grasps grasps.json|auto]
    python -m services.vision.known add NAME --cloud FILE.{ply,pcd,xyz,npy} [--scale S] [--grasps grasps.json|auto]
    python -m services.vision.known list [--json]
    python -m services.vision.known remove NAME

``--db DIR`` picks the database (default ``$HITL_OBJECT_DB``, else ``~/.local/share/hitl/objects``).
A mesh is scanned from all around into a model with outward normals; a recorded cloud keeps its
normals or gets estimated ones. ``--scale`` converts the file's unit to metres (0.001 for mm).
The grasp file holds ``{"grasps": [{"T_obj_gripper": 4x4, "width_m": w}, ...]}`` in the object's
frame (the mesh's or cloud's own coordinates, after scaling); ``--grasps auto`` stores the model's
principal-axis grasps instead (``grasps.py``). Without grasps, the workflow grasps the located
model with the universal default grasp. Exit status 0 on success, 2 when
the input or the database is bad (the message says why).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from services.common.files import read_json
from services.vision.known.database import ObjectDatabase, check_name, default_root, parse_grasps
from services.vision.known.grasps import axis_grasps
from services.vision.known.model import KnownObjectError, model_from_cloud, model_from_mesh, read_cloud, read_mesh

#: The ``--grasps`` value that asks for the model's principal-axis grasps.
AUTO_GRASPS = "auto"


def build_parser() -> argparse.ArgumentParser:
    db_help = f"database folder (default: $HITL_OBJECT_DB, else {default_root()})"
    parser = argparse.ArgumentParser(prog="python -m services.vision.known", description=__doc__.split("\n\n")[0])
    parser.add_argument("--db", type=Path, default=None, help=db_help)
    # --db also after the command; SUPPRESS keeps a subcommand's absent --db from undoing one given before it.
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--db", type=Path, default=argparse.SUPPRESS, help=db_help)
    sub = parser.add_subparsers(dest="command", required=True)
    add = sub.add_parser("add", parents=[common], help="add an object from a mesh or a recorded cloud")
    add.add_argument("name")
    source = add.add_mutually_exclusive_group(required=True)
    source.add_argument("--mesh", type=Path, help="OBJ, STL, PLY, OFF, GLB/glTF or URDF mesh, sampled by ray casting")
    source.add_argument("--cloud", type=Path, help="recorded cloud of the object: .ply, .pcd, .xyz or .npy (N x 3 or N x 6)")
    add.add_argument("--scale", type=float, default=1.0, help="file units to metres (e.g. 0.001 for mm)")
    add.add_argument("--grasps", help="JSON file of stored grasps (T_obj_gripper, width_m), or 'auto' for the "
                                      "model's principal-axis grasps")
    add.add_argument("--class-name", default="", help="the segmenter's class for this object (default: NAME)")
    add.add_argument("--force", action="store_true", help="replace an object of the same name")
    lst = sub.add_parser("list", parents=[common], help="list the objects")
    lst.add_argument("--json", action="store_true", help="print JSON instead of a table")
    rm = sub.add_parser("remove", parents=[common], help="remove an object")
    rm.add_argument("name")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    db = ObjectDatabase(args.db)
    try:
        if args.command == "add":
            return _add(db, args)
        if args.command == "remove":
            db.remove(args.name)
            print(f"removed {args.name} from {db.root}")
            return 0
        return _list(db, args.json)
    except KnownObjectError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _add(db: ObjectDatabase, args: argparse.Namespace) -> int:
    check_name(args.name)                     # fail before the scan, not after it
    if args.name in db and not args.force:
        raise KnownObjectError(f"object {args.name!r} is already in {db.root} (remove it first, or --force)")
    grasps = ()
    if args.grasps is not None and args.grasps != AUTO_GRASPS:
        grasps = parse_grasps(read_json(args.grasps, KnownObjectError), str(args.grasps))
    if args.mesh is not None:
        model, source = model_from_mesh(read_mesh(args.mesh), args.scale, label=str(args.mesh)), f"mesh:{args.mesh}"
    else:
        points, normals = read_cloud(args.cloud)
        model, source = model_from_cloud(points, normals, args.scale, label=str(args.cloud)), f"cloud:{args.cloud}"
    if args.grasps == AUTO_GRASPS:
        grasps = axis_grasps(model)
    obj = db.add(args.name, model, class_name=args.class_name, grasps=grasps, source=source, overwrite=args.force)
    print(f"added {obj.name}: {len(model.points_obj)} model points, {model.diameter_m * 1e3:.0f} mm across, "
          f"{len(obj.grasps)} grasps -> {db.root / obj.name}")
    return 0


def _list(db: ObjectDatabase, as_json: bool) -> int:
    rows, bad = [], []
    for name in db.names():
        try:
            obj = db.get(name)
        except KnownObjectError as exc:
            bad.append(str(exc))
            continue
        rows.append({"name": name, "class_name": obj.class_name, "points": len(obj.model.points_obj),
                     "diameter_m": round(obj.model.diameter_m, 4), "grasps": len(obj.grasps),
                     "source": obj.meta.get("source", "")})
    if as_json:
        print(json.dumps({"root": str(db.root), "objects": rows, "damaged": bad}, indent=2))
    else:
        print(f"{db.root}: {len(rows)} object(s)")
        for r in rows:
            print(f"  {r['name']:<24} class {r['class_name']:<16} {r['points']:>6} points  "
                  f"{r['diameter_m'] * 1e3:5.0f} mm  {r['grasps']} grasps")
        for message in bad:
            print(f"  damaged: {message}", file=sys.stderr)
    return 2 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
