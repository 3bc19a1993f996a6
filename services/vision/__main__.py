"""``python -m services.vision``: the vision service (ch. 4), or offline commands on a recording.

    python -m services.vision [service flags]        the service (vision/segment, vision/scene, ...)
    python -m services.vision segment --replay FOLDER --at U,V [--frame N] [--out mask.png] [--json]
    python -m services.vision evaluate --replay FOLDER [--labels LABELS.png] [--frame N] [--backend NAME] [--json]
    python -m services.vision overlay --replay FOLDER --at U,V [--at U,V ...] --out IMAGE.png [--backend NAME ...]

``segment`` runs the segmentation, the graspable-object list and the user-point filter on a burst
of recorded frames (frame N and the next ones, 5 by default) and votes over them (sec. 4.2). It
prints the voted name, the votes, the mask's frame, area and bounding box, and writes the mask
(8-bit PNG, 255 on the object) with ``--out``. The recording format is in ``replay.py``.

``evaluate`` scores a backend on one labelled frame of a recording (``--frame N``, the first by
default): it clicks the interior point of every labelled instance (the pixel farthest from its
boundary), segments there (``Segmenter.segment_at``) and selects as the service does (graspable
list, user-point radius, sec. 4.2), and prints per instance the click, the IoU of the selected mask
with the label (0 when nothing was selected) and the class name, then the mean IoU and the
segmentation time of the frame (all its clicks) and per click. Labels (``segmentation/scoring.py``): a PNG of instance ids (8 or 16 bit, 0 = background) or
of colours (black = background), the frame's size; by default ``labels/NNNNNN.png`` of the folder,
as ``python -m services.sim capture`` writes it.

``overlay`` shows a person what their clicks select on one frame (``--frame N``, the first by
default): per backend (``--backend``, repeatable: the panels stand side by side) it segments at every
click as the service does and draws the selected masks, the clicks and the class names and
confidences over the colour image (``overlay.py``), and prints per click the class, the confidence
and the mask's share of the image. Nothing selected is drawn and said as "nothing".

Exit codes: 0 (a result; for ``segment`` "unknown" included: then no mask is written), 2 (bad
arguments, recording or labels).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from services.vision.replay import RecordingError, Replay
from services.vision.segmentation import BACKENDS, DEFAULT_BACKEND, Segmenter, make_segmenter
from services.vision.segmentation.scoring import (LABELS_DIR, MIN_CLICKABLE_PX, LabelsError, clicked_ious,
                                                  labels_path, read_labels)
from services.vision.segmentation.base import WeightsError
from services.vision.selection import USER_POINT_RADIUS_PX, VOTING_FRAMES, filter_graspable, select_and_vote
from services.common.config import int_pixel_arg

PROG = "python -m services.vision"
#: Offline commands; anything else on the command line is the service's flags.
SUBCOMMANDS = ("segment", "evaluate", "overlay")


class _UsageError(ValueError):
    """An argument that only the recording shows to be wrong (a pixel off the image, ...)."""



def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def _radius(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not np.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected a number of pixels >= 0, got {text!r}")
    return value


def _add_recording_arguments(p: argparse.ArgumentParser, frame_help: str) -> None:
    """The arguments every offline command shares: the recording, its frame, the backend and the filters."""
    p.add_argument("--replay", type=Path, required=True, metavar="FOLDER", help="a recording folder (see replay.py)")
    p.add_argument("--frame", type=int, default=None, metavar="N", help=frame_help)
    p.add_argument("--radius-px", type=_radius, default=USER_POINT_RADIUS_PX, metavar="R",
                   help=f"user-point radius in pixels (default {USER_POINT_RADIUS_PX:g}, sec. 4.2)")
    p.add_argument("--graspable", default=None, metavar="A,B,...",
                   help="graspable class names (default: every class of the chosen backend)")
    p.add_argument("--backend", default=DEFAULT_BACKEND, choices=sorted(BACKENDS), help="segmentation backend")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")


def _first_frame(replay: Replay, args: argparse.Namespace) -> int:
    """The frame number ``--frame`` names (the recording's first by default; reading it checks it exists)."""
    return replay.numbers[0] if args.frame is None else args.frame


def _segmenter(args: argparse.Namespace) -> tuple[Segmenter, list[str]]:
    """The ``--backend`` segmenter and the ``--graspable`` list (by default every class of the
    backend), checked against its classes."""
    graspable = None
    if args.graspable is not None:
        graspable = [name.strip() for name in args.graspable.split(",") if name.strip()]
        if not graspable:
            raise _UsageError("--graspable names no class")
    try:
        segmenter = make_segmenter(args.backend)
    except WeightsError as exc:
        raise _UsageError(f"--backend {args.backend}: {exc}") from None
    if graspable is None:
        return segmenter, list(segmenter.classes)
    unknown = sorted(set(graspable) - set(segmenter.classes))
    if unknown:
        raise _UsageError(f"--graspable: {', '.join(unknown)} not among the {args.backend} backend's classes "
                          f"({', '.join(segmenter.classes)})")
    return segmenter, graspable


def add_segment_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("segment", help="segment the object at a pixel of a recording, voted over a burst (sec. 4.2)",
                       description="Segment the object at pixel U,V of a recorded burst and vote over the burst "
                                   "(sec. 4.2: 100 base votes times confidence per frame; a frame with no object "
                                   "near the pixel votes 'unknown').")
    _add_recording_arguments(p, "first frame of the burst: the NNNNNN of its file names (default: the first)")
    p.add_argument("--at", required=True, type=int_pixel_arg, metavar="U,V", help="the selected pixel: column,row")
    p.add_argument("--burst", type=_positive_int, default=VOTING_FRAMES, metavar="K",
                   help=f"frames voted over (default {VOTING_FRAMES}, sec. 4.2); fewer if the recording ends first")
    p.add_argument("--out", type=Path, default=None, metavar="MASK.png", help="write the voted mask here")
    p.set_defaults(func=cmd_segment)


def cmd_segment(args: argparse.Namespace) -> int:
    replay = Replay(args.replay)
    first = _first_frame(replay, args)
    frames = replay.burst(first, args.burst)
    numbers = replay.numbers[replay.numbers.index(first):][:len(frames)]
    k = replay.intrinsics
    u, v = args.at
    if not (0 <= u < k.width_px and 0 <= v < k.height_px):
        raise _UsageError(f"--at {u},{v} lies outside the {k.width_px}x{k.height_px} image")
    segmenter, graspable = _segmenter(args)
    if len(frames) < args.burst:
        print(f"note: the recording has {len(frames)} frame(s) from {first:06d} on; voting over those",
              file=sys.stderr)
    result = select_and_vote([segmenter.segment_at(f, (u, v)) for f in frames], (u, v), graspable, args.radius_px)

    mask_frame = numbers[result.frame_index] if result.frame_index is not None else None
    area = int(np.count_nonzero(result.mask)) if result.mask is not None else 0
    bbox = list(result.instance.bbox_px) if result.instance is not None else None
    written = None
    if args.out is not None and result.mask is not None:
        if not cv2.imwrite(str(args.out), result.mask.astype(np.uint8) * 255):
            raise _UsageError(f"--out {args.out}: could not be written")
        written = str(args.out)
    if args.json:
        print(json.dumps({
            "name": result.class_name, "found": result.found, "votes": result.votes,
            "total_votes": result.total_votes, "frames": numbers, "pixel_uv": [u, v],
            "mask_frame": mask_frame, "mask_area_px": area, "bbox_px": bbox,
            "confidence": result.instance.confidence if result.instance is not None else None,
            "mask_path": written}, indent=2))
        return 0
    votes = ", ".join(f"{name} {n:.1f}" for name, n in sorted(result.votes.items(), key=lambda kv: -kv[1]))
    print(f"{result.class_name}: {result.votes.get(result.class_name, 0):.1f}/{result.total_votes:.0f} votes "
          f"over frames {numbers[0]:06d}..{numbers[-1]:06d}")
    print(f"  votes: {votes}")
    if result.mask is not None:
        print(f"  mask: frame {mask_frame:06d}, {area} px, bbox (u0, v0, u1, v1) = {tuple(bbox)}")
    else:
        print(f"  no object within {args.radius_px:g} px of ({u}, {v}) in any frame: no mask")
    if written:
        print(f"-> {written}")
    elif args.out is not None:
        print(f"  (no mask, so nothing was written to {args.out})")
    return 0



def add_evaluate_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="score a backend on a labelled frame: click every instance, report IoUs",
                       description="Segment one labelled frame of a recording, click the interior point of every "
                                   "labelled instance (the pixel farthest from its boundary), select there as the "
                                   "service does (sec. 4.2) and report per instance the IoU of the selected mask, "
                                   "the mean IoU and the segmentation time of the frame.")
    _add_recording_arguments(p, "the labelled frame: the NNNNNN of its file names (default: the first)")
    p.add_argument("--labels", type=Path, default=None, metavar="LABELS.png",
                   help=f"instance labels of the frame: a PNG of ids (8/16-bit, 0 = background) or colours "
                        f"(black = background); default FOLDER/{LABELS_DIR}/NNNNNN.png")
    p.add_argument("--min-px", type=_positive_int, default=MIN_CLICKABLE_PX, metavar="N",
                   help=f"click only instances of at least N pixels (default {MIN_CLICKABLE_PX}: a user does "
                        f"not point at a sliver); smaller ones are listed as skipped")
    p.set_defaults(func=cmd_evaluate)


def cmd_evaluate(args: argparse.Namespace) -> int:
    replay = Replay(args.replay)
    number = _first_frame(replay, args)
    labels_file = args.labels if args.labels is not None else labels_path(replay.folder, number)
    segmenter, graspable = _segmenter(args)
    frame = replay.frame(number)
    labels = read_labels(labels_file, frame.depth_m.shape)
    areas = labels.areas_px()
    if not areas:
        raise LabelsError(f"{labels_file}: no labelled instance (every pixel is background)")
    clicked = {k for k, area in areas.items() if area >= args.min_px}
    if not clicked:
        raise LabelsError(f"{labels_file}: no labelled instance of at least --min-px {args.min_px} pixels "
                          f"(the largest has {max(areas.values())})")

    seen: list[int] = []

    def instances_at(pixel_uv: tuple[int, int]):
        found = filter_graspable(segmenter.segment_at(frame, pixel_uv), graspable)
        seen.append(len(found))
        return found

    start = time.perf_counter()
    results = clicked_ious(instances_at, labels.ids, args.radius_px, args.min_px)
    segment_s = time.perf_counter() - start
    per_click_s = segment_s / len(results)
    mean_iou = float(np.mean([r.iou for r in results]))
    rows = [{"id": r.object_id, "click_uv": list(r.pixel_uv), "iou": round(r.iou, 4),
             "class_name": r.class_name or None, "confidence": round(r.confidence, 4), "area_px": areas[r.object_id],
             **({"color_rgb": list(labels.colors_rgb[r.object_id])} if labels.colors_rgb else {})}
            for r in results]
    skipped = [{"id": k, "area_px": a} for k, a in sorted(areas.items()) if k not in clicked]
    k = replay.intrinsics
    if args.json:
        print(json.dumps({
            "replay": str(replay.folder), "labels": str(labels_file), "frame": number, "backend": args.backend,
            "image_px": [k.width_px, k.height_px], "instances": rows, "mean_iou": round(mean_iou, 4),
            "segment_s": round(segment_s, 4), "segment_s_per_click": round(per_click_s, 4),
            "segmented_instances": max(seen), "skipped": skipped},
            indent=2))
        return 0
    print(f"{args.backend} on frame {number:06d} of {replay.folder} ({k.width_px}x{k.height_px}), "
          f"labels {labels_file}")
    print(f"  {'id':>5}  {'click (u, v)':>12}  {'area px':>8}  {'IoU':>5}  class")
    for row in rows:
        u, v = row["click_uv"]
        print(f"  {row['id']:>5}  {f'({u}, {v})':>12}  {row['area_px']:>8}  {row['iou']:5.2f}  "
              f"{row['class_name'] or '(nothing selected)'}")
    print(f"mean IoU {mean_iou:.3f} over {len(rows)} instance(s); segmentation {segment_s:.2f} s for the frame's "
          f"{len(rows)} click(s), {per_click_s:.2f} s per click (up to {max(seen)} instance(s) found)")
    if skipped:
        print(f"  skipped (under {args.min_px} px): " + ", ".join(f"{r['id']} ({r['area_px']} px)" for r in skipped))
    return 0


def add_overlay_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("overlay", help="draw what clicks on a recorded frame select, one panel per backend",
                       description="Segment at every --at click of one recorded frame as the service does "
                                   "(sec. 4.2, one frame) and draw the selected masks, clicks, class names and "
                                   "confidences over the colour image; one panel per --backend, side by side.")
    p.add_argument("--replay", type=Path, required=True, metavar="FOLDER", help="a recording folder (see replay.py)")
    p.add_argument("--frame", type=int, default=None, metavar="N", help="the frame: the NNNNNN of its file names "
                   "(default: the first)")
    p.add_argument("--at", required=True, type=int_pixel_arg, action="append", metavar="U,V",
                   help="a click: column,row (repeat for more clicks)")
    p.add_argument("--backend", action="append", choices=sorted(BACKENDS), default=None,
                   help=f"a segmentation backend (repeat for panels side by side; default {DEFAULT_BACKEND})")
    p.add_argument("--out", type=Path, required=True, metavar="IMAGE.png", help="where to write the image")
    p.add_argument("--radius-px", type=_radius, default=USER_POINT_RADIUS_PX, metavar="R",
                   help=f"user-point radius in pixels (default {USER_POINT_RADIUS_PX:g}, sec. 4.2)")
    p.add_argument("--graspable", default=None, metavar="A,B,...",
                   help="graspable class names (default: every class of each backend)")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=cmd_overlay)


def cmd_overlay(args: argparse.Namespace) -> int:
    from services.vision.overlay import Pick, draw_panel, side_by_side

    replay = Replay(args.replay)
    number = _first_frame(replay, args)
    frame = replay.frame(number)
    h, w = frame.shape
    for u, v in args.at:
        if not (0 <= u < w and 0 <= v < h):
            raise _UsageError(f"--at {u},{v} lies outside the {w}x{h} image")
    panels, report = [], []
    for backend in args.backend or [DEFAULT_BACKEND]:
        segmenter, graspable = _segmenter(argparse.Namespace(backend=backend, graspable=args.graspable))
        picks, start = [], time.perf_counter()
        for uv in args.at:
            result = select_and_vote([segmenter.segment_at(frame, uv)], uv, graspable, args.radius_px)
            inst = result.instance
            picks.append(Pick(uv, result.mask, result.class_name, inst.confidence if inst is not None else 0.0))
        per_click_s = (time.perf_counter() - start) / len(args.at)
        panels.append(draw_panel(frame.color_rgb, picks, f"{backend}: {per_click_s:.2f} s per click"))
        report.append({"backend": backend, "seconds_per_click": round(per_click_s, 4), "clicks": [
            {"click_uv": list(p.pixel_uv), "name": p.class_name if p.mask is not None else None,
             "confidence": round(p.confidence, 4),
             "image_share": round(float(np.count_nonzero(p.mask)) / (w * h), 4) if p.mask is not None else 0.0}
            for p in picks]})
    image = side_by_side(panels)
    if not cv2.imwrite(str(args.out), image[..., ::-1]):
        raise _UsageError(f"--out {args.out}: could not be written")
    if args.json:
        print(json.dumps({"replay": str(replay.folder), "frame": number, "out": str(args.out), "panels": report},
                         indent=2))
        return 0
    for panel in report:
        print(f"{panel['backend']} on frame {number:06d} of {replay.folder}: {panel['seconds_per_click']:.2f} s per click")
        for i, click in enumerate(panel["clicks"], 1):
            u, v = click["click_uv"]
            what = (f"{click['name']} {click['confidence']:.2f}, {100 * click['image_share']:.1f} % of the image"
                    if click["name"] is not None else "nothing selected")
            print(f"  {i:>2} ({u}, {v}): {what}")
    print(f"-> {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description="Offline commands of the vision service (ch. 4) on a "
                                     "recording.", epilog=f"Without a COMMAND, {PROG} runs the service; "
                                     f"'{PROG} --connect ENDPOINT' and its other flags as for every service.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_segment_parser(sub)
    add_evaluate_parser(sub)
    add_overlay_parser(sub)
    return parser


def serve(argv: Sequence[str]) -> int:
    """The vision service, started with its flags (no subcommand), as deploy/ and the tests do."""
    from services.common.main import service_main
    from services.vision.wiring import VisionConfig, build

    return service_main("vision", "The vision service: segmentation, known-object pose and two-view fusion (ch. 4).",
                        config_type=VisionConfig, build=build, argv=list(argv))


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in SUBCOMMANDS + ("-h", "--help"):
        return serve(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (RecordingError, LabelsError, _UsageError) as exc:
        print(f"{PROG} {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
