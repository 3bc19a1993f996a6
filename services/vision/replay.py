"""Recorded RGB-D frames on disk: a replay backend that plays them, and a writer that records them.

A recording is a folder::

    camera.json          {"fx": ..., "fy": ..., "cx": ..., "cy": ..., "width": ..., "height": ...,
                          "depth_scale": ...}   pixels; depth_scale = metres per depth unit
    color/000000.png     8-bit RGB (3 channels), registered to the depth image
    depth/000000.png     16-bit, one channel; 0 = no reading; metres = value * depth_scale
    poses.json           optional: {"T_base_cam": {"000000": [[4x4]], ...}}, the camera optical
                         frame in the base frame per frame (without it results stay in the camera frame)

Frame numbers are the six digits of the file names; they need not start at 0 nor be contiguous,
but every colour image needs its depth image and the other way round. ``poses.json`` may also be
a list indexed by frame number, or the mapping without the ``T_base_cam`` wrapper, and an entry
may be ``{"T_base_cam": [[4x4]], "stamp_s": t}`` to carry the capture time.

Anything missing, ragged or unreadable raises :class:`RecordingError` naming the file.
Frames are read when asked for, so a long recording costs no memory up front.
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any, Iterable, Iterator

import cv2
import numpy as np
from pydantic import ValidationError

from schemas.sensing import Intrinsics
from services.common.files import read_json
from services.core.frames import RGBD

CAMERA_FILE = "camera.json"
POSES_FILE = "poses.json"
COLOR_DIR = "color"
DEPTH_DIR = "depth"
FRAME_NAME = re.compile(r"^(\d{6})\.png$")
CAMERA_KEYS = ("fx", "fy", "cx", "cy", "width", "height", "depth_scale")
#: The RealSense default depth unit (1 mm): what ``write_recording`` uses unless told otherwise.
DEFAULT_DEPTH_SCALE_M = 0.001
#: A camera pose's rotation is orthonormal to this tolerance (a 4x4 written with 6 decimals passes).
ROTATION_TOLERANCE = 1e-4
MAX_DEPTH_UNITS = np.iinfo(np.uint16).max


class RecordingError(ValueError):
    """A recording folder that is missing, ragged or corrupt; the message names the file."""


def read_camera(path: Path) -> tuple[Intrinsics, float]:
    """Intrinsics and depth scale (m per unit) from ``camera.json``."""
    doc = read_json(path, RecordingError)
    if not isinstance(doc, dict):
        raise RecordingError(f"{path}: expected an object with keys {', '.join(CAMERA_KEYS)}")
    missing = [k for k in CAMERA_KEYS if k not in doc]
    unknown = sorted(set(doc) - set(CAMERA_KEYS))
    if missing or unknown:
        problems = ([f"missing {', '.join(missing)}"] if missing else []) + (
            [f"unknown keys {', '.join(unknown)}"] if unknown else [])
        raise RecordingError(f"{path}: {'; '.join(problems)} (expected exactly {', '.join(CAMERA_KEYS)})")
    for key in CAMERA_KEYS:
        value = doc[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise RecordingError(f"{path}: {key} must be a finite number, got {value!r}")
    for key in ("width", "height"):
        if doc[key] != int(doc[key]):
            raise RecordingError(f"{path}: {key} must be a whole number of pixels, got {doc[key]!r}")
    if doc["depth_scale"] <= 0:
        raise RecordingError(f"{path}: depth_scale must be > 0 metres per depth unit, got {doc['depth_scale']!r}")
    try:
        k = Intrinsics(width_px=int(doc["width"]), height_px=int(doc["height"]), fx_px=float(doc["fx"]),
                       fy_px=float(doc["fy"]), cx_px=float(doc["cx"]), cy_px=float(doc["cy"]))
    except ValidationError as exc:
        problems = "; ".join(f"{e['loc'][0]}: {e['msg']}" for e in exc.errors())
        raise RecordingError(f"{path}: {problems}") from None
    return k, float(doc["depth_scale"])


def _frame_numbers(folder: Path) -> list[int]:
    if not folder.is_dir():
        raise RecordingError(f"{folder}: missing (a recording has {COLOR_DIR}/ and {DEPTH_DIR}/ folders of NNNNNN.png)")
    return sorted(int(m.group(1)) for p in folder.iterdir() if (m := FRAME_NAME.match(p.name)))


def _check_pose(T: Any, where: str) -> np.ndarray:
    try:
        M = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise RecordingError(f"{where}: T_base_cam must be a 4x4 matrix of numbers") from None
    if M.shape != (4, 4) or not np.isfinite(M).all():
        raise RecordingError(f"{where}: T_base_cam must be a finite 4x4 matrix, got shape {M.shape}")
    R = M[:3, :3]
    if (not np.allclose(R.T @ R, np.eye(3), atol=ROTATION_TOLERANCE) or np.linalg.det(R) < 0
            or not np.allclose(M[3], [0, 0, 0, 1])):
        raise RecordingError(f"{where}: T_base_cam is not a rigid transform (rotation not orthonormal "
                             f"or last row not 0 0 0 1)")
    return M


def read_poses(path: Path, numbers: list[int]) -> tuple[dict[int, np.ndarray], dict[int, float]]:
    """Camera poses (and capture times where given) of every frame number from ``poses.json``."""
    doc = read_json(path, RecordingError)
    if isinstance(doc, dict) and set(doc) == {"T_base_cam"}:
        doc = doc["T_base_cam"]
    if isinstance(doc, list):
        entries = {i: e for i, e in enumerate(doc)}
    elif isinstance(doc, dict):
        entries = {}
        for key, e in doc.items():
            if not str(key).isdigit():
                raise RecordingError(f"{path}: keys must be frame numbers (e.g. \"000007\"), got {key!r}")
            entries[int(key)] = e
    else:
        raise RecordingError(f"{path}: expected {{\"T_base_cam\": {{\"NNNNNN\": 4x4, ...}}}} or a list of 4x4 matrices")
    poses, stamps = {}, {}
    for n in numbers:
        if n not in entries:
            raise RecordingError(f"{path}: no T_base_cam for frame {n:06d}")
        entry = entries[n]
        if isinstance(entry, dict):
            if "T_base_cam" not in entry:
                raise RecordingError(f"{path}: frame {n:06d} has no T_base_cam")
            if "stamp_s" in entry:
                t = entry["stamp_s"]
                if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0:
                    raise RecordingError(f"{path}: frame {n:06d}: stamp_s must be a number >= 0, got {t!r}")
                stamps[n] = float(t)
            entry = entry["T_base_cam"]
        poses[n] = _check_pose(entry, f"{path}: frame {n:06d}")
    return poses, stamps


class Replay:
    """The frames of a recording folder, in frame-number order, as :class:`RGBD`.

    The folder's layout is checked when it is opened (files present and paired, ``camera.json``
    and ``poses.json`` valid); each image is checked when its frame is read.
    """

    def __init__(self, folder: str | Path, *, camera: str = "hand"):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise RecordingError(f"{self.folder}: not a folder")
        self.camera = camera
        self.intrinsics, self.depth_scale_m = read_camera(self.folder / CAMERA_FILE)
        color = _frame_numbers(self.folder / COLOR_DIR)
        depth = _frame_numbers(self.folder / DEPTH_DIR)
        for have, lack, kind in ((color, set(depth), DEPTH_DIR), (depth, set(color), COLOR_DIR)):
            orphans = [n for n in have if n not in lack]
            if orphans:
                raise RecordingError(f"{self.folder / kind / f'{orphans[0]:06d}.png'}: missing "
                                     f"({len(orphans)} frame(s) have no {kind} image)")
        if not color:
            raise RecordingError(f"{self.folder / COLOR_DIR}: no NNNNNN.png frames")
        self.numbers: list[int] = color
        self._index = {n: i for i, n in enumerate(color)}
        poses_path = self.folder / POSES_FILE
        self._poses, self._stamps = read_poses(poses_path, color) if poses_path.exists() else ({}, {})

    @property
    def has_poses(self) -> bool:
        return bool(self._poses)

    def __len__(self) -> int:
        return len(self.numbers)

    def __iter__(self) -> Iterator[RGBD]:
        return (self.frame(n) for n in self.numbers)

    def frame(self, number: int) -> RGBD:
        """Frame ``number`` (the NNNNNN of its file names)."""
        self._require(number)
        name = f"{number:06d}.png"
        color = self._read_image(self.folder / COLOR_DIR / name, cv2.IMREAD_UNCHANGED, np.uint8, 3)
        depth = self._read_image(self.folder / DEPTH_DIR / name, cv2.IMREAD_UNCHANGED, np.uint16, 1)
        return RGBD(color_rgb=cv2.cvtColor(color, cv2.COLOR_BGR2RGB),
                    depth_m=(depth.astype(np.float32) * np.float32(self.depth_scale_m)),
                    intrinsics=self.intrinsics, T_base_cam=self._poses.get(number),
                    stamp_s=self._stamps.get(number, 0.0), camera=self.camera)

    def burst(self, first: int | None = None, n_frames: int = 1) -> list[RGBD]:
        """Up to ``n_frames`` consecutive frames from frame number ``first`` (default: the first)."""
        if n_frames < 1:
            raise ValueError(f"n_frames must be >= 1, got {n_frames}")
        first = self.numbers[0] if first is None else first
        self._require(first)
        i = self._index[first]
        return [self.frame(n) for n in self.numbers[i:i + n_frames]]

    def _require(self, number: int) -> None:
        if number not in self._index:
            raise RecordingError(f"{self.folder}: no frame {number:06d} (frames {self.numbers[0]:06d}.."
                                 f"{self.numbers[-1]:06d}, {len(self.numbers)} in all)")

    def _read_image(self, path: Path, flags: int, dtype: type, channels: int) -> np.ndarray:
        img = cv2.imread(str(path), flags)
        if img is None:
            raise RecordingError(f"{path}: missing or not a readable PNG")
        got = 1 if img.ndim == 2 else img.shape[2]
        if img.dtype != dtype or got != channels:
            want = f"{np.dtype(dtype).itemsize * 8}-bit, {channels} channel(s)"
            raise RecordingError(f"{path}: expected a {want} PNG, "
                                 f"got {img.dtype.itemsize * 8}-bit with {got} channel(s)")
        k = self.intrinsics
        if img.shape[:2] != (k.height_px, k.width_px):
            raise RecordingError(f"{path}: {img.shape[1]}x{img.shape[0]} pixels, but {CAMERA_FILE} says "
                                 f"{k.width_px}x{k.height_px}")
        return img


def write_recording(folder: str | Path, frames: Iterable[RGBD], *, depth_scale_m: float = DEFAULT_DEPTH_SCALE_M,
                    first_number: int = 0, overwrite: bool = False) -> Path:
    """Write ``frames`` as a recording (the format above) and return the folder.

    All frames must share one set of intrinsics. Depth is rounded to ``depth_scale_m`` units; a depth
    beyond 65535 units cannot be stored and raises ValueError (nothing is clipped silently). Poses
    (with the stamps) are written when the frames have them: all of them or none. An existing recording is only
    replaced with ``overwrite``.
    """
    folder = Path(folder)
    if not math.isfinite(depth_scale_m) or depth_scale_m <= 0:
        raise ValueError(f"depth_scale_m must be > 0, got {depth_scale_m}")
    frames = list(frames)
    if not frames:
        raise ValueError("no frames to write")
    if (folder / CAMERA_FILE).exists() and not overwrite:
        raise FileExistsError(f"{folder}: a recording exists already (pass overwrite=True to replace it)")
    k = frames[0].intrinsics
    if len({f.T_base_cam is None for f in frames}) > 1:
        raise ValueError("some frames have a camera pose and some not: poses.json covers every frame or none")
    for i, f in enumerate(frames):
        if f.intrinsics != k:
            raise ValueError(f"frame {i}: intrinsics differ from frame 0's; a recording has one camera.json")
        if f.color_rgb.shape != (k.height_px, k.width_px, 3) or f.color_rgb.dtype != np.uint8:
            raise ValueError(f"frame {i}: color_rgb must be ({k.height_px}, {k.width_px}, 3) uint8, "
                             f"got {f.color_rgb.shape} {f.color_rgb.dtype}")
        if f.depth_m.shape != (k.height_px, k.width_px):
            raise ValueError(f"frame {i}: depth_m must be ({k.height_px}, {k.width_px}), got {f.depth_m.shape}")
    for sub in (COLOR_DIR, DEPTH_DIR):
        (folder / sub).mkdir(parents=True, exist_ok=True)
        if overwrite:
            for old in (folder / sub).glob("*.png"):
                if FRAME_NAME.match(old.name):
                    old.unlink()
    (folder / POSES_FILE).unlink(missing_ok=True)
    poses: dict[str, Any] = {}
    for i, f in enumerate(frames):
        name = f"{first_number + i:06d}"
        depth = np.where(np.isfinite(f.depth_m) & (f.depth_m > 0), f.depth_m, 0) / depth_scale_m
        if depth.max(initial=0) > MAX_DEPTH_UNITS + 0.5:
            raise ValueError(f"frame {i}: depth {f.depth_m.max():.3f} m exceeds what 16 bits hold at "
                             f"{depth_scale_m} m per unit ({MAX_DEPTH_UNITS * depth_scale_m:.3f} m)")
        for path, img in ((folder / COLOR_DIR / f"{name}.png", cv2.cvtColor(f.color_rgb, cv2.COLOR_RGB2BGR)),
                          (folder / DEPTH_DIR / f"{name}.png", np.round(depth).astype(np.uint16))):
            if not cv2.imwrite(str(path), img):
                raise OSError(f"{path}: could not be written")
        if f.T_base_cam is not None:
            poses[name] = {"T_base_cam": np.asarray(f.T_base_cam, dtype=float).tolist(), "stamp_s": float(f.stamp_s)}
    (folder / CAMERA_FILE).write_text(json.dumps({
        "fx": k.fx_px, "fy": k.fy_px, "cx": k.cx_px, "cy": k.cy_px, "width": k.width_px, "height": k.height_px,
        "depth_scale": depth_scale_m}, indent=2) + "\n")
    if poses:
        (folder / POSES_FILE).write_text(json.dumps({"T_base_cam": poses}) + "\n")
    return folder
