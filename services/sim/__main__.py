"""``python -m services.sim``: grasp trials, batches of trials, object listing and camera captures.

    python -m services.sim trial --object box_long [--grasp "x y z qx qy qz qw"] [--width W] [--seed S] [--json]
    python -m services.sim trials --objects all --seeds 5 --out DIR
    python -m services.sim objects
    python -m services.sim capture --objects mug,banana --seed 1 [--frames N] --out DIR [--overwrite]
    python -m services.sim export-models DIR [--objects mug,banana|all] [--seed S]
    python -m services.sim known-objects --db DIR [--objects mug,banana|all]
    python -m services.sim generate --out DIR --scenes N --seed S [--size WxH] [--workers N] [--overwrite]

A trial places the object at the table centre (x = 0.5, y = 0 in the base frame, its frame aligned
with the base frame) so that a ``--grasp`` given in the base frame is easy to aim. ``export-models``
writes the meshes of the objects of scene ``--seed`` (their sizes are drawn from the seed, as in
``SimWorld.reset``) for ``python -m services.vision.known add NAME --mesh FILE``. ``capture``
writes a recording that ``--replay`` reads, with ground-truth labels for ``python -m services.vision
evaluate``. ``generate`` writes a domain-randomized data set for training and evaluating
segmenters (``services/sim/randomized.py``).
"""
from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from services.core.meshfile import MESH_SUFFIXES
from services.sim.objects import LIBRARY, MeshObject, is_mesh_path, load_object_config
from services.sim.serve import add_serve_parser
from services.sim.trial import TrialResult, pose_from_xyz_xyzw, run_batch, summarize, trial_on_object
from services.sim.world import MAX_BURST_FRAMES, CommandError, SimWorld, scene_specs


def _user_objects(args: argparse.Namespace) -> dict[str, MeshObject]:
    return load_object_config(args.objects_config) if args.objects_config else {}


def _mesh_entries(args: argparse.Namespace, names: list[str], user: dict[str, MeshObject]) -> dict[str, MeshObject]:
    """Mesh paths among ``names`` become user objects with the command's --scale, --mass, --friction
    and --class-name (a registered name keeps its config entry)."""
    extra = {name: MeshObject(mesh=Path(name), mass_kg=args.mass, friction=args.friction, scale=args.scale,
                              class_name=args.class_name)
             for name in names if is_mesh_path(name) and name not in user}
    return {**user, **extra}


def _object_names(args: argparse.Namespace, user: dict[str, MeshObject]) -> list[str]:
    """The names of --objects: 'all' (the library and the config's objects) or a comma-separated list."""
    if args.objects == "all":
        return sorted(LIBRARY) + sorted(user)
    return [n.strip() for n in args.objects.split(",") if n.strip()]


def _print_trial(r: TrialResult) -> None:
    verdict = "success" if r.success else ("collision" if r.collision else "failure")
    if r.observed_unstable:
        verdict += " (observed unstable)"
    print(f"{r.object} [{r.class_name}] seed {r.seed}: {verdict}")
    print(f"  after closing: translation {r.translation_m * 1e3:.2f} mm, rotation {np.degrees(r.rotation_rad):.2f} deg,"
          f" tilt {r.tilt_m * 1e3:.2f} mm, width {r.width_after_close_m * 1e3:.1f} mm")
    print(f"  during the lift: slip {r.slip_m * 1e3:.2f} mm, turn {np.degrees(r.turn_rad):.2f} deg")
    print(f"  grasp xyz {np.round(r.grasp_xyz_m, 4).tolist()} xyzw {np.round(r.grasp_xyzw, 4).tolist()}")
    print(f"  {r.sim_s:.2f} s simulated in {r.wall_s:.3f} s")


def cmd_trial(args: argparse.Namespace) -> int:
    user = _mesh_entries(args, [args.object], _user_objects(args))
    T = pose_from_xyz_xyzw(args.grasp.split()) if args.grasp else None
    with SimWorld(user_objects=user) as world:
        result = trial_on_object(world, args.object, args.seed, T, args.width)
        if args.json:
            gt = world.ground_truth()[0]
            print(json.dumps({**asdict(result), "T_base_obj_now": gt.T_base_obj.tolist()}, indent=2))
        else:
            _print_trial(result)
    return 0


def cmd_trials(args: argparse.Namespace) -> int:
    user = _user_objects(args)
    names = _object_names(args, user)
    user = _mesh_entries(args, names, user)
    with SimWorld(user_objects=user) as world:
        results = run_batch(world, names, range(args.seed0, args.seed0 + args.seeds), Path(args.out),
                            progress=not args.no_progress)
    for name, s in summarize(results).items():
        print(f"{name:14s} n={s['trials']:3d} success {s['success_rate']:.2f} observed {s['observed_success_rate']:.2f}"
              f"  translation {s['translation_mm_mean']:6.2f} mm  rotation {s['rotation_deg_mean']:6.2f} deg"
              f"  tilt {s['tilt_mm_mean']:6.2f} mm")
    print(f"-> {Path(args.out) / 'trials.csv'}, {Path(args.out) / 'trials.json'}")
    return 0


def cmd_objects(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(0)
    for name, make in LIBRARY.items():
        spec = make(rng)
        print(f"{name:14s} {spec.class_name:12s} {spec.category:10s} {len(spec.geoms):3d} geoms")
    for name, obj in _user_objects(args).items():
        print(f"{name:14s} {obj.class_name:12s} {'mesh':10s} {obj.mesh}")
    return 0


def cmd_capture(args: argparse.Namespace) -> int:
    """A burst of the scene as a recording (``services/vision/replay.py``'s layout, what ``--replay``
    reads) with the ground-truth instance ids of each frame as ``labels/NNNNNN.png`` (16-bit, 0 =
    table, background and robot, k = the k-th object of ``--objects``), for ``python -m services.vision
    evaluate``."""
    from services.vision.replay import CAMERA_FILE, write_recording
    from services.vision.segmentation.scoring import clear_labels, labels_path, write_labels

    if not 1 <= args.frames <= MAX_BURST_FRAMES:
        raise CommandError(f"--frames must be in [1, {MAX_BURST_FRAMES}], got {args.frames}")
    user = _user_objects(args)
    names = _object_names(args, user)
    out = Path(args.out)
    if (out / CAMERA_FILE).exists() and not args.overwrite:
        raise CommandError(f"{out}: a recording exists already (--overwrite replaces it)")
    with SimWorld(user_objects=_mesh_entries(args, names, user)) as world:
        world.reset(args.seed, names)
        frames, instance_ids = world.capture_with_ids(args.frames)
    write_recording(out, frames, overwrite=args.overwrite)
    clear_labels(out)                                   # those of a recording replaced
    for i, ids in enumerate(instance_ids):
        write_labels(labels_path(out, i), ids)
    print(f"-> {out}: {len(frames)} frame(s), labels " + ", ".join(f"{k} = {n}" for k, n in enumerate(names, 1)))
    return 0


def cmd_export_models(args: argparse.Namespace) -> int:
    from services.sim.meshes import export_models  # open3d: only this command needs it

    user = _user_objects(args)
    names = _object_names(args, user)
    files = export_models(scene_specs(args.seed, names, _mesh_entries(args, names, user)), args.dir)
    for name, path in files.items():
        print(f"python -m services.vision.known add {name} --mesh {path}")
    return 0


def cmd_known_objects(args: argparse.Namespace) -> int:
    from services.sim.known_objects import fill_database  # open3d: only this command needs it

    names = sorted(LIBRARY) if args.objects == "all" else [n.strip() for n in args.objects.split(",")]
    unknown = [n for n in names if n not in LIBRARY]
    if unknown:
        print(f"error: not library objects: {', '.join(unknown)} (python -m services.sim objects)", file=sys.stderr)
        return 2
    start = time.monotonic()
    filled = fill_database(args.db, names)
    added = [f for f in filled if f.added]
    print(f"known objects in {args.db}: {len(added)} added ({', '.join(f'{f.name} {f.seconds:.2f} s' for f in added) or 'none'}), "
          f"{len(filled) - len(added)} already there; {time.monotonic() - start:.2f} s", flush=True)
    return 0


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT in pixels (e.g. 640x480), got {text!r}") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise argparse.ArgumentTypeError(f"size must be 16 to 4096 pixels a side, got {text!r}")
    return w, h


def cmd_generate(args: argparse.Namespace) -> int:
    from services.sim.randomized import generate

    if args.scenes < 1:
        raise CommandError(f"--scenes must be >= 1, got {args.scenes}")
    if args.seed < 0:
        raise CommandError(f"--seed must be >= 0, got {args.seed}")
    if args.workers < 1:
        raise CommandError(f"--workers must be >= 1, got {args.workers}")
    w, h = args.size
    try:
        doc = generate(Path(args.out), args.scenes, args.seed, w, h, overwrite=args.overwrite,
                       progress=functools.partial(print, flush=True), workers=args.workers)
    except FileExistsError as exc:
        raise CommandError(str(exc)) from None
    print(f"-> {args.out}: {doc['count']} scenes {w}x{h}, seed {doc['seed']}, "
          f"{doc['seconds_per_scene']:.3f} s per scene")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m services.sim", description=__doc__.split("\n")[0])
    parser.add_argument("--objects-config", help="TOML file of user mesh objects ([[object]] entries)")
    sub = parser.add_subparsers(dest="command", required=True)
    # Options of a mesh file named in place of an object (a config entry has its own keys).
    mesh = argparse.ArgumentParser(add_help=False)
    group = mesh.add_argument_group("mesh files given as objects")
    group.add_argument("--scale", type=float, default=1.0, help="mesh units to metres (0.001 for mm)")
    group.add_argument("--mass", type=float, default=0.2, help="mass of a mesh object, kg")
    group.add_argument("--friction", type=float, default=0.6, help="sliding friction of a mesh object")
    group.add_argument("--class-name", default="object", help="class name of a mesh object")
    formats = "/".join(s[1:] for s in MESH_SUFFIXES)

    p = sub.add_parser("trial", parents=[mesh], help="one grasp trial (dissertation sec. 8.3)")
    p.add_argument("--object", required=True, help=f"library name, registered user object, or mesh file ({formats})")
    p.add_argument("--grasp", help='T_base_gripper as "x y z qx qy qz qw" (default: top-down over the centre)')
    p.add_argument("--width", type=float, help="pre-grasp opening in metres (default: the full 0.085 m stroke)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=cmd_trial)

    p = sub.add_parser("trials", parents=[mesh], help="default-grasp trials over objects and seeds, to CSV and JSON")
    p.add_argument("--objects", default="all", help="'all' or comma-separated names or mesh files")
    p.add_argument("--seeds", type=int, default=5, help="number of seeds per object")
    p.add_argument("--seed0", type=int, default=0, help="first seed")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_trials)

    add_serve_parser(sub)

    p = sub.add_parser("objects", help="list the object library")
    p.set_defaults(func=cmd_objects)

    p = sub.add_parser("capture", parents=[mesh], help="render a burst of a scene as a recording (what --replay reads) with "
                                       "ground-truth labels/NNNNNN.png")
    p.add_argument("--objects", required=True, help="comma-separated names or mesh files (label k = the k-th)")
    p.add_argument("--seed", type=int, default=0, help="scene seed (object sizes, placement, sensor noise)")
    p.add_argument("--frames", type=int, default=1, help=f"frames in the burst (1..{MAX_BURST_FRAMES})")
    p.add_argument("--out", required=True, help="the recording folder")
    p.add_argument("--overwrite", action="store_true", help="replace a recording already in --out")
    p.set_defaults(func=cmd_capture)

    p = sub.add_parser("export-models", parents=[mesh], help="write the objects' meshes for python -m services.vision.known add")
    p.add_argument("dir", help="output folder (one <name>.ply per object, metres, object frame)")
    p.add_argument("--objects", default="all", help="'all' or comma-separated names or mesh files (default: all)")
    p.add_argument("--seed", type=int, default=0, help="the scene seed the objects' sizes are drawn from")
    p.set_defaults(func=cmd_export_models)

    p = sub.add_parser("known-objects", help="put library objects (their nominal sizes) in a known-object database")
    p.add_argument("--db", type=Path, required=True, help="the database folder (the vision service's object_db)")
    p.add_argument("--objects", default="all", help="'all' or comma-separated library names (default: all)")
    p.set_defaults(func=cmd_known_objects)

    p = sub.add_parser("generate", help="write a domain-randomized data set (scene_NNNNNN.npz + manifest.json)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--scenes", type=int, required=True, help="number of scenes")
    p.add_argument("--seed", type=int, required=True, help="data set seed (scene i depends on seed and i only)")
    p.add_argument("--size", type=_size, default=(640, 480), help="image size WxH (default 640x480)")
    p.add_argument("--overwrite", action="store_true", help="replace a data set already in --out")
    p.add_argument("--workers", type=int, default=1, help="processes writing scenes side by side (default 1; "
                   "the set is the same for any number)")
    p.set_defaults(func=cmd_generate)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (CommandError, KeyError, ValueError) as exc:
        # One line: a KeyError's str() would add quotes, a multi-line MuJoCo message its XML context.
        message = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
        print(f"error: {message.splitlines()[0] if message else type(exc).__name__}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
