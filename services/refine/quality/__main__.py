"""Pictures of the grasp quality measure from the command line.

    python -m services.refine.quality draw --silhouette mask.png --pose 320,240,0.3 --r 120 --w 20 --n 10 --out pose.png
    python -m services.refine.quality scoremap --silhouette mask.png --r 120 --w 20 --n 10 --out map.png

The silhouette is a binary image file (0 = background, one other value = object). The pose is
x_px (column), y_px (row), theta_rad (closing direction from image +x towards +y).
"""
from __future__ import annotations

import argparse
import sys

import cv2

from .draw import draw_pose, draw_score_map
from .inputs import QualityInputError
from .scoring import FEATURE_NAMES


def _pose(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        if len(parts) != 3:
            raise ValueError
        x, y, theta = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,THETA (pixels, pixels, radians), got {text!r}") from None
    return x, y, theta


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m services.refine.quality", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--silhouette", required=True, help="binary mask image (PNG)")
    common.add_argument("--r", type=float, required=True, help="open_width_px: the open gripper's width in pixels")
    common.add_argument("--w", type=float, required=True, help="finger_width_px: the finger width in pixels")
    common.add_argument("--n", type=int, required=True, help="n_lines: grasp lines, 1 to w")
    common.add_argument("--out", required=True, help="PNG to write")
    draw = sub.add_parser(
        "draw", parents=[common], help="one pose's grasp lines, GRPV, contacts and normals (Fig. 3.7)"
    )
    draw.add_argument("--pose", type=_pose, required=True, help="X,Y,THETA: pixels, pixels, radians")
    scoremap = sub.add_parser("scoremap", parents=[common], help="scores over (x, y) at the best theta")
    scoremap.add_argument("--stride", type=int, default=4, help="grid step in pixels (default 4)")
    scoremap.add_argument("--thetas", type=int, default=36, help="angles tried in [0, pi) (default 36)")
    scoremap.add_argument("--theta", type=float, default=None, help="one fixed theta in radians instead")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command == "scoremap" and (args.stride < 1 or args.thetas < 1):
        parser.error(f"--stride and --thetas must be >= 1, got {args.stride} and {args.thetas}")
    silhouette = cv2.imread(args.silhouette, cv2.IMREAD_GRAYSCALE)
    if silhouette is None:
        parser.error(f"cannot read the silhouette image {args.silhouette!r}")
    try:
        if args.command == "draw":
            img, q = draw_pose(silhouette, args.pose, args.r, args.w, args.n)
            if q.collision[0] or q.missing[0]:
                print(f"score 0 ({'collision' if q.collision[0] else 'missing'})")
            else:
                values = "  ".join(f"{k} {v:.3f}" for k, v in zip(FEATURE_NAMES, q.features[0]))
                print(f"score {q.score[0]:.4f}  {values}")
        else:
            img, best = draw_score_map(
                silhouette, args.r, args.w, args.n, stride_px=args.stride, n_thetas=args.thetas, theta_rad=args.theta
            )
            print(f"best pose x={best[0]:.0f} y={best[1]:.0f} theta={best[2]:.4f} rad")
    except QualityInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not cv2.imwrite(args.out, img):
        print(f"error: cannot write {args.out!r} (a .png path in an existing folder?)", file=sys.stderr)
        return 2
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
