"""Offline grasp detection on a recording: ``python -m services.detect grasps --replay FOLDER --at U,V``.

Runs the detector (sec. 5.1) and Algorithm 5.1 (sec. 5.2) on one recorded frame, no service needed,
and prints the best grasp per direction category. A recording folder holds ``color/NNNNNN.png``
(8-bit RGB), ``depth/NNNNNN.png`` (16-bit), ``camera.json`` (``fx, fy, cx, cy, width, height,
depth_scale`` = metres per depth unit) and optionally ``poses.json`` (``T_base_cam`` per frame):
the format of ``services/vision/replay.py``, which reads it.

With poses, grasps are categorized and printed in the base frame, workspace limits applied (an
identity pose, which tools write when they know none, counts as no pose).
Without, poses stay in the camera frame and only the main category (top-down, angled-down, side,
...) is given, measured from the support plane's normal; sub-categories need the robot's forward
axis and the workspace limits need the base frame, neither of which such a recording has.

The heights come from the support plane under the clicked object, the plane vision's segmentation
fits at the same click (``services.core.support.fit_support_under_click``); the table prints the
object's height over it.

Exit codes: 0 (grasps or "no grasp": an empty list), 2 (bad arguments or recording).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from scipy.spatial.transform import Rotation

from schemas.geometry import FRAME_BASE, FRAME_CAMERA
from services.core.support import up_in_camera
from services.detect.antipodal import AntipodalDetector, Detection
from services.detect.detector import DetectInputError
from services.detect.filtering import CategorizedGrasp, FilterResult, filter_grasps, filter_grasps_without_base
from services.vision.replay import RecordingError, Replay
from services.common.config import int_pixel_arg



def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m services.detect",
                                     description="Initial grasps and their direction categories (ch. 5), offline.")
    sub = parser.add_subparsers(dest="command", required=True)
    grasps = sub.add_parser("grasps", help="detect and categorize grasps at a pixel of a recorded frame")
    grasps.add_argument("--replay", type=Path, required=True, metavar="FOLDER", help="a recording folder")
    grasps.add_argument("--at", required=True, metavar="U,V", type=int_pixel_arg,
                        help="the selected pixel: column,row (e.g. 320,240)")
    grasps.add_argument("--frame", type=int, default=None, metavar="N",
                        help="frame number N (the NNNNNN of the file names; default: the first)")
    grasps.add_argument("--json", action="store_true", help="print JSON instead of a table")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        replay = Replay(args.replay)
        number = replay.numbers[0] if args.frame is None else args.frame
        frame = replay.frame(number)
        detection = AntipodalDetector().detect_report(frame, args.at)
    except (RecordingError, DetectInputError) as exc:
        print(f"{parser.prog} {args.command}: error: {exc}", file=sys.stderr)
        return 2
    # A placeholder identity pose is no pose: categories then come from the support's normal.
    has_base = up_in_camera(frame.T_base_cam) is not None
    if has_base:
        result = filter_grasps(detection.grasps, frame.T_base_cam)
    elif detection.support is not None:
        result = filter_grasps_without_base(detection.grasps, detection.support.normal)
    else:
        result = FilterResult(best=[])
    report = to_report(detection, result, number, args.at, has_base=has_base)
    print(json.dumps(report, indent=2) if args.json else format_table(report))
    return 0


def to_report(detection: Detection, result: FilterResult, frame_number: int, selected_px: tuple[int, int],
              *, has_base: bool) -> dict:
    """The printable result: the best grasp per category and why there is none, if so."""
    return {
        "frame": frame_number,
        "selected_px": list(selected_px),
        "pose_frame": FRAME_BASE if has_base else FRAME_CAMERA,
        "category_frame": FRAME_BASE if has_base else "support_normal",
        "reason": str(detection.reason),
        "mask_side_px": detection.mask_side_px,
        "object_height_m": detection.object_height_m,
        "detected": len(detection.grasps),
        "uncategorized": result.uncategorized,
        "outside_workspace": result.outside_workspace,
        "grasps": [_grasp_dict(g) for g in result.best],
    }


def _grasp_dict(g: CategorizedGrasp) -> dict:
    T = g.T_frame_gripper
    return {
        "category": g.category,
        "main_category": g.main_category,
        "sub_category": g.sub_category,
        "score": round(g.score, 4),
        "width_m": round(g.width_m, 4),
        "contact_width_m": round(g.candidate.contact_width_m, 4),
        "position_m": [round(float(v), 5) for v in T[:3, 3]],
        "orientation_xyzw": [round(float(v), 6) for v in Rotation.from_matrix(T[:3, :3]).as_quat()],
        "direction": [round(float(v), 4) for v in g.direction],
        "terms": {k: round(v, 4) for k, v in g.candidate.terms.items()},
    }


def format_table(report: dict) -> str:
    head = (f"frame {report['frame']}, pixel {tuple(report['selected_px'])}: {report['detected']} grasps detected, "
            f"{len(report['grasps'])} categories (poses in {report['pose_frame']})")
    if report["object_height_m"] is not None:
        head += f"; the object stands {report['object_height_m']:.3f} m over the support under the click"
    if not report["grasps"]:
        return f"{head}\nno grasp" + (f" ({report['reason']})" if report["reason"] else "")
    lines = [head, f"{'category':<16} {'score':>6} {'width_m':>8}  position_m"]
    for g in report["grasps"]:
        lines.append(f"{g['category']:<16} {g['score']:>6.3f} {g['width_m']:>8.4f}  {g['position_m']}")
    return "\n".join(lines)



if __name__ == "__main__":
    sys.exit(main())
