"""Hand-camera calibration: the camera optical frame C relative to the gripper frame G (dissertation sec. 4.1).

The method relies on the arm's repeatability, not its accuracy. The gripper first measures the
pattern's pose in the base frame B: it levels with the pattern's surface, then grips its cuboid
base from above, which aligns pattern and base axes, so (eq. 4.3)

    B_T_P = [[1, 0, 0, x_g], [0, 1, 0, y_g], [0, 0, 1, z_g], [0, 0, 0, 1]]

with (x_g, y_g, z_g) the gripper's position at that moment. Then, from each of one or more view
poses, points are picked on the pattern in the camera image: first its centre, second a point on
its +x axis, then 10 to 20 more across its surface. Per view:

* the plane z = a x + b y + c (eq. 4.8) through the picked points in C is the least-squares
  solution p = [a, b, c]^T of v_z = M_xy_ p (eqs. 4.4-4.7, scipy.linalg.lstsq, as in the
  dissertation). Written as z over (x, y) in C, it suits a camera that faces the pattern; a pattern
  seen at a grazing angle is refused (:data:`MAX_VIEW_ANGLE_DEG`);
* the pattern frame in C (C_T_P): origin = the first point projected onto the plane; z = the
  plane's normal on the camera's side (the camera looks down at the pattern, whose z is B's up);
  x = towards the second point, projected onto the plane; y = z cross x;
* B_T_C = B_T_P C_T_P^-1 (eq. 4.1) and G_T_C = B_T_G^-1 B_T_C (eq. 4.2), with B_T_G from the
  arm's forward kinematics at the view pose.

Several views give several G_T_C; the extrinsic is their mean (translations averaged, rotations by
scipy's ``Rotation.mean``), and each view's deviation from it is reported so a bad pick stands out.
The camera pose the vision service uses is then ``T_base_cam = T_base_gripper @ T_gripper_cam``
(:func:`camera_pose`).

Sample file (JSON; metres, pixels; 4x4 matrices as nested lists, row-major)::

    {
      "pattern": {"gripper_position_m": [x_g, y_g, z_g]},   # eq. 4.3; or {"T_base_pattern": 4x4}
      "intrinsics": {"fx_px": 615.0, "fy_px": 615.0, "cx_px": 320.0, "cy_px": 240.0,
                     "width_px": 640, "height_px": 480},     # needed only for pixel samples
      "samples": [
        {"T_base_gripper": 4x4,                              # forward kinematics at the view pose
         "points_cam_m": [[x, y, z], ...]},                  # centre, +x point, then >= 1 more, in C
        {"T_base_gripper": 4x4,
         "pixels_uv": [[u, v], ...], "depths_m": [z, ...]}   # the same points as picked pixels + depth
      ]
    }

CLI: ``python -m services.vision.calibration SAMPLES.json --out extrinsic.json`` writes
``{"parent": "gripper", "child": "camera_optical", "T_gripper_cam": 4x4, ...}`` (read back with
:func:`load_extrinsic`). Bad input raises :class:`CalibrationError`; the CLI exits with status 2.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import scipy.linalg
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from schemas.geometry import FRAME_CAMERA, FRAME_GRIPPER
from schemas.sensing import Intrinsics
from services.common.files import read_json

MIN_POINTS = 3
"""Fewest picked points per view: a plane needs three (the dissertation asks for 12 to 22)."""

MIN_AXIS_POINT_DISTANCE_M = 0.01
"""[choice] The +x point must lie at least 1 cm from the centre: at 0.5 m a 1 px pick error moves a
point 0.8 mm, which is 5 deg of x axis at 1 cm (pick it farther for accuracy)."""

MAX_VIEW_ANGLE_DEG = 70.0
"""[choice] Largest angle between the pattern's normal and the camera's line of sight to it. The
plane z = a x + b y + c of eq. 4.8 cannot hold a plane seen edge-on, and depth on a grazing surface
is poor; 70 deg leaves every sensible view pose."""

RIGID_TOLERANCE = 1e-4
"""How far R^T R of a given transform may stray from the identity (numbers written with 6+ digits)."""


class CalibrationError(ValueError):
    """Bad calibration input: a malformed sample file, too few or degenerate points, a bad transform."""


@dataclass(frozen=True)
class ViewEstimate:
    """What one view gives: the pattern in C, and the camera in G through eqs. 4.1-4.2."""

    T_cam_pattern: np.ndarray     # C_T_P
    T_gripper_cam: np.ndarray     # G_T_C
    plane_rms_m: float            # l_z of eq. 4.4 over sqrt(n): the picked points' z scatter about the plane


@dataclass(frozen=True)
class Extrinsic:
    T_gripper_cam: np.ndarray
    views: list[ViewEstimate]
    translation_dev_m: list[float]      # per view, |t_view - t_mean|
    rotation_dev_deg: list[float]       # per view, angle between R_view and R_mean

    def to_json(self) -> dict[str, Any]:
        return {"parent": FRAME_GRIPPER, "child": FRAME_CAMERA, "T_gripper_cam": np.round(self.T_gripper_cam, 9).tolist(),
                "views": len(self.views),
                "per_view": [{"translation_dev_m": round(t, 6), "rotation_dev_deg": round(r, 4),
                              "plane_rms_m": round(v.plane_rms_m, 6)}
                             for v, t, r in zip(self.views, self.translation_dev_m, self.rotation_dev_deg)],
                "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def pattern_pose_from_gripper(gripper_position_m: Sequence[float]) -> np.ndarray:
    """B_T_P of eq. (4.3): the pattern's axes are B's, its origin the gripper's position."""
    p = np.asarray(gripper_position_m, dtype=np.float64)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise CalibrationError(f"gripper_position_m must be 3 finite numbers, got {gripper_position_m!r}")
    T = np.eye(4)
    T[:3, 3] = p
    return T


def pattern_in_camera(points_cam: np.ndarray) -> tuple[np.ndarray, float]:
    """C_T_P from the picked points in C (row 0: the centre, row 1: on +x), and the plane's RMS.

    The plane is the least-squares solution of v_z = M_xy_ p (eqs. 4.4-4.8)."""
    points = np.asarray(points_cam, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < MIN_POINTS or not np.isfinite(points).all():
        raise CalibrationError(f"need at least {MIN_POINTS} finite points (x, y, z) in the camera frame, "
                               f"got shape {points.shape}")
    M_xy = np.column_stack([points[:, 0], points[:, 1], np.ones(len(points))])    # eq. 4.6
    v_z = points[:, 2]                                                           # eq. 4.5
    p, _, rank, _ = scipy.linalg.lstsq(M_xy, v_z)                                # eqs. 4.4, 4.7
    if rank < 3:
        raise CalibrationError("the picked points are collinear (or coincide): they span no plane")
    a, b, c = p
    l_z = float(np.linalg.norm(v_z - M_xy @ p))                                  # eq. 4.4
    m = np.array([a, b, -1.0])                    # a x + b y - z + c = 0 (eq. 4.8)
    n = m / np.linalg.norm(m)

    def project(q: np.ndarray) -> np.ndarray:
        return q - (m @ q + c) / (m @ m) * m

    origin = project(points[0])
    if n @ origin > 0:                            # turn the normal towards the camera, at C's origin
        n = -n
    view_angle = np.degrees(np.arccos(np.clip(-n @ origin / np.linalg.norm(origin), -1, 1)))
    if view_angle > MAX_VIEW_ANGLE_DEG:
        raise CalibrationError(f"the pattern is seen {view_angle:.0f} deg off its normal (at most {MAX_VIEW_ANGLE_DEG:.0f}): "
                               f"take this view more face-on")
    x = project(points[1]) - origin
    if np.linalg.norm(x) < MIN_AXIS_POINT_DISTANCE_M:
        raise CalibrationError(f"the second point (on the pattern's x axis) is {np.linalg.norm(x) * 1e3:.1f} mm from the "
                               f"centre; pick it at least {MIN_AXIS_POINT_DISTANCE_M * 1e3:.0f} mm away")
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(n, x), n])
    T[:3, 3] = origin
    return T, l_z / np.sqrt(len(points))


def calibrate(T_base_pattern: np.ndarray, samples: Sequence[tuple[np.ndarray, np.ndarray]]) -> Extrinsic:
    """G_T_C from the pattern pose and (T_base_gripper, points_cam) per view: eqs. 4.1-4.8, averaged."""
    T_base_pattern = _rigid(T_base_pattern, "T_base_pattern")
    if not samples:
        raise CalibrationError("no samples")
    views = []
    for k, (T_base_gripper, points_cam) in enumerate(samples):
        T_base_gripper = _rigid(T_base_gripper, f"sample {k}: T_base_gripper")
        try:
            T_cam_pattern, rms = pattern_in_camera(points_cam)
        except CalibrationError as exc:
            raise CalibrationError(f"sample {k}: {exc}") from None
        T_base_cam = T_base_pattern @ np.linalg.inv(T_cam_pattern)                # eq. 4.1
        T_gripper_cam = np.linalg.inv(T_base_gripper) @ T_base_cam                # eq. 4.2
        views.append(ViewEstimate(T_cam_pattern, T_gripper_cam, rms))
    rotations = Rotation.from_matrix(np.stack([v.T_gripper_cam[:3, :3] for v in views]))
    mean_rotation = rotations.mean()
    translations = np.stack([v.T_gripper_cam[:3, 3] for v in views])
    T = np.eye(4)
    T[:3, :3] = mean_rotation.as_matrix()
    T[:3, 3] = translations.mean(0)
    return Extrinsic(T, views, [float(d) for d in np.linalg.norm(translations - T[:3, 3], axis=1)],
                     [float(d) for d in np.degrees((rotations * mean_rotation.inv()).magnitude())])


def camera_pose(T_base_gripper: np.ndarray, T_gripper_cam: np.ndarray) -> np.ndarray:
    """T_base_cam of the hand camera at a gripper pose: what every frame's camera pose is built from."""
    return np.asarray(T_base_gripper, dtype=np.float64) @ np.asarray(T_gripper_cam, dtype=np.float64)


def load_samples(path: str | Path) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """(T_base_pattern, [(T_base_gripper, points_cam), ...]) from a sample file (module docstring)."""
    path = Path(path)
    doc = read_json(path, CalibrationError)
    if not isinstance(doc, dict) or not isinstance(doc.get("pattern"), dict) or not isinstance(doc.get("samples"), list):
        raise CalibrationError(f"{path}: expected an object with 'pattern' and a list of 'samples'")
    pattern = doc["pattern"]
    if set(pattern) == {"gripper_position_m"}:
        T_base_pattern = pattern_pose_from_gripper(_floats(pattern["gripper_position_m"], (3,), "pattern.gripper_position_m"))
    elif set(pattern) == {"T_base_pattern"}:
        T_base_pattern = _floats(pattern["T_base_pattern"], (4, 4), "pattern.T_base_pattern")
    else:
        raise CalibrationError(f"{path}: 'pattern' takes exactly one of gripper_position_m (eq. 4.3) or T_base_pattern")
    K = _intrinsics(doc.get("intrinsics"))
    samples = []
    for k, s in enumerate(doc["samples"]):
        where = f"{path}: sample {k}"
        if not isinstance(s, dict) or "T_base_gripper" not in s:
            raise CalibrationError(f"{where}: expected an object with T_base_gripper")
        T_base_gripper = _floats(s["T_base_gripper"], (4, 4), f"{where}: T_base_gripper")
        if set(s) == {"T_base_gripper", "points_cam_m"}:
            points = _floats(s["points_cam_m"], (None, 3), f"{where}: points_cam_m")
        elif set(s) == {"T_base_gripper", "pixels_uv", "depths_m"}:
            if K is None:
                raise CalibrationError(f"{where}: pixel samples need the file's 'intrinsics'")
            uv = _floats(s["pixels_uv"], (None, 2), f"{where}: pixels_uv")
            z = _floats(s["depths_m"], (len(uv),), f"{where}: depths_m")
            if (z <= 0).any():
                raise CalibrationError(f"{where}: depths_m must be > 0 (a picked pixel without depth cannot be used)")
            fx, fy, cx, cy = K
            points = np.column_stack([(uv[:, 0] - cx) * z / fx, (uv[:, 1] - cy) * z / fy, z])
        else:
            raise CalibrationError(f"{where}: give T_base_gripper with either points_cam_m, or pixels_uv and depths_m")
        samples.append((T_base_gripper, points))
    return T_base_pattern, samples


def load_extrinsic(path: str | Path) -> np.ndarray:
    """T_gripper_cam from a file written by :func:`main` (``--out``)."""
    path = Path(path)
    doc = read_json(path, CalibrationError)
    if not isinstance(doc, dict) or (doc.get("parent"), doc.get("child")) != (FRAME_GRIPPER, FRAME_CAMERA):
        raise CalibrationError(f"{path}: expected an extrinsic from {FRAME_GRIPPER!r} to {FRAME_CAMERA!r}")
    return _rigid(_floats(doc.get("T_gripper_cam"), (4, 4), f"{path}: T_gripper_cam"), f"{path}: T_gripper_cam")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.vision.calibration",
                                     description="Hand-camera extrinsic T_gripper_cam from recorded pattern samples "
                                                 "(dissertation eqs. 4.1-4.8); the sample format is in this module's docstring.")
    parser.add_argument("samples", type=Path, help="JSON sample file")
    parser.add_argument("--out", type=Path, required=True, help="where to write the extrinsic (JSON)")
    args = parser.parse_args(argv)
    try:
        T_base_pattern, samples = load_samples(args.samples)
        extrinsic = calibrate(T_base_pattern, samples)
    except CalibrationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    doc = extrinsic.to_json()
    doc["source"] = str(args.samples)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    t = extrinsic.T_gripper_cam[:3, 3]
    rpy = Rotation.from_matrix(extrinsic.T_gripper_cam[:3, :3]).as_euler("xyz", degrees=True)
    print(f"T_gripper_cam from {len(samples)} view(s): t = {np.round(t * 1e3, 2).tolist()} mm, "
          f"rpy = {np.round(rpy, 3).tolist()} deg -> {args.out}")
    for k, (v, dt, dr) in enumerate(zip(extrinsic.views, extrinsic.translation_dev_m, extrinsic.rotation_dev_deg)):
        print(f"  view {k}: off the mean by {dt * 1e3:.2f} mm, {dr:.3f} deg; plane RMS {v.plane_rms_m * 1e3:.2f} mm")
    return 0


def _floats(value: Any, shape: tuple, label: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"{label}: expected numbers of shape {shape}") from None
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)) or not np.isfinite(a).all():
        raise CalibrationError(f"{label}: expected finite numbers of shape {shape}, got shape {a.shape}")
    return a


def _rigid(T: np.ndarray, label: str) -> np.ndarray:
    T = _floats(T, (4, 4), label)
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=RIGID_TOLERANCE) or np.linalg.det(R) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
        raise CalibrationError(f"{label} is not a rigid transform (rotation not orthonormal, or last row not 0 0 0 1)")
    return T


def _intrinsics(doc: Any) -> tuple[float, float, float, float] | None:
    if doc is None:
        return None
    try:
        k = Intrinsics.model_validate(doc)
    except ValidationError as exc:
        raise CalibrationError(f"'intrinsics': {exc.errors()[0]['loc']}: {exc.errors()[0]['msg']} "
                               f"(fields: width_px, height_px, fx_px, fy_px, cx_px, cy_px)") from None
    return k.fx_px, k.fy_px, k.cx_px, k.cy_px


if __name__ == "__main__":
    sys.exit(main())
