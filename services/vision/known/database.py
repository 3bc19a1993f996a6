"""The known-object database on disk: one folder per object (dissertation sec. 4.3, Fig. 4.6).

Layout under the database root::

    <root>/<name>/object.json   metadata: {"format": 1, "name", "class_name", "source",
                                 "points", "diameter_m", "created_utc"}
    <root>/<name>/model.ply     the model: points and outward unit normals in the object frame O, metres
    <root>/<name>/grasps.json   stored grasps: {"frame": "object", "grasps": [{"T_obj_gripper": 4x4,
                                 "width_m": w}, ...]}

``T_obj_gripper`` places the gripper frame G (z = approach, x = closing direction, y = along the
finger width; services/core/gripper.py) in O; ``width_m`` is the opening to grasp with, 0 to the
2F-85's 85 mm stroke. A grasp file given to ``add`` has the same ``grasps`` list (or is the list).

The root is ``$HITL_OBJECT_DB`` when set, else ``$XDG_DATA_HOME/hitl/objects`` (by default
``~/.local/share/hitl/objects``). An entry is written to a hidden temporary folder and renamed into
place, so a reader never sees half an object. Everything wrong with a name or an entry raises
:class:`~services.vision.known.model.KnownObjectError` saying which file and what.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import open3d as o3d

from services.common.files import read_json
from services.core.gripper import GRIPPER
from services.vision.known.model import MIN_MODEL_POINTS, KnownObjectError, ObjectModel
from services.vision.known.pose import DEFAULT_ACCEPT, AcceptLimits, KnownObjectLocator

FORMAT_VERSION = 1
DB_ENV = "HITL_OBJECT_DB"
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
"""Object names are folder names: letters, digits, '_', '-', '.', not starting with a dot, at most 64."""

RIGID_TOLERANCE = 1e-4
"""How far R^T R may stray from the identity in a stored grasp (numbers written with 6+ digits)."""

META_FILE, MODEL_FILE, GRASPS_FILE = "object.json", "model.ply", "grasps.json"


@dataclass(frozen=True)
class StoredGrasp:
    """A grasp of a known object: the gripper frame G in the object frame O, and the opening."""

    T_obj_gripper: np.ndarray    # (4, 4)
    width_m: float

    def to_json(self) -> dict[str, Any]:
        return {"T_obj_gripper": np.round(self.T_obj_gripper, 9).tolist(), "width_m": float(self.width_m)}


@dataclass(frozen=True)
class KnownObject:
    name: str
    class_name: str
    model: ObjectModel
    grasps: tuple[StoredGrasp, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)


def default_root() -> Path:
    if os.environ.get(DB_ENV):
        return Path(os.environ[DB_ENV])
    data = Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share")
    return data / "hitl" / "objects"


def check_name(name: str) -> str:
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        raise KnownObjectError(f"object name {name!r} is not allowed: use 1 to 64 letters, digits, '_', '-' or '.', "
                               f"starting with a letter or digit")
    return name


def parse_grasps(doc: Any, label: str) -> tuple[StoredGrasp, ...]:
    """Grasps from a parsed JSON document: ``{"grasps": [...]}`` or the list itself."""
    items = doc.get("grasps") if isinstance(doc, dict) else doc
    if not isinstance(items, list):
        raise KnownObjectError(f"{label}: expected a list of grasps or {{\"grasps\": [...]}}")
    grasps = []
    for k, item in enumerate(items):
        where = f"{label}: grasp {k}"
        if not isinstance(item, dict) or set(item) != {"T_obj_gripper", "width_m"}:
            raise KnownObjectError(f"{where}: expected exactly the keys T_obj_gripper (4x4) and width_m")
        try:
            T = np.asarray(item["T_obj_gripper"], dtype=np.float64)
            width = float(item["width_m"])
        except (TypeError, ValueError):
            raise KnownObjectError(f"{where}: T_obj_gripper must be a 4x4 array of numbers and width_m a number") from None
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise KnownObjectError(f"{where}: T_obj_gripper must be a finite 4x4 matrix, got shape {T.shape}")
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=RIGID_TOLERANCE) or np.linalg.det(R) < 0 or \
                not np.allclose(T[3], [0, 0, 0, 1]):
            raise KnownObjectError(f"{where}: T_obj_gripper is not a rigid transform "
                                   f"(rotation not orthonormal, or last row not 0 0 0 1)")
        if not np.isfinite(width) or not 0 <= width <= GRIPPER.stroke_m:
            raise KnownObjectError(f"{where}: width_m must be in [0, {GRIPPER.stroke_m}] (the 2F-85 stroke), got {width!r}")
        grasps.append(StoredGrasp(T, width))
    return tuple(grasps)


class ObjectDatabase:
    """The object folders under ``root`` (created on the first ``add``)."""

    def __init__(self, root: str | Path | None = None, *, accept: AcceptLimits = DEFAULT_ACCEPT):
        self.root = Path(root) if root is not None else default_root()
        self.accept = accept                # what the locators suggest accepting
        self._locators: dict[str, tuple[int | None, KnownObjectLocator]] = {}   # name -> (entry's mtime, locator)

    def names(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir() if p.is_dir() and NAME_PATTERN.fullmatch(p.name))

    def __contains__(self, name: str) -> bool:
        return isinstance(name, str) and bool(NAME_PATTERN.fullmatch(name)) and (self.root / name).is_dir()

    def add(self, name: str, model: ObjectModel, *, class_name: str = "", grasps: Iterable[StoredGrasp] = (),
            source: str = "", overwrite: bool = False) -> KnownObject:
        """Write an object; an existing one is replaced only with ``overwrite``."""
        check_name(name)
        target = self.root / name
        if target.exists() and not overwrite:
            raise KnownObjectError(f"object {name!r} is already in {self.root} (remove it first, or replace it: --force on the command line)")
        grasps = tuple(grasps)
        meta = {"format": FORMAT_VERSION, "name": name, "class_name": class_name or name, "source": source,
                "points": len(model.points_obj), "diameter_m": round(model.diameter_m, 6),
                "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        self.root.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=self.root))
        try:
            if not o3d.io.write_point_cloud(str(staging / MODEL_FILE), model.to_o3d()):
                raise KnownObjectError(f"could not write {staging / MODEL_FILE}")
            (staging / GRASPS_FILE).write_text(json.dumps({"frame": "object", "grasps": [g.to_json() for g in grasps]},
                                                          indent=1) + "\n")
            (staging / META_FILE).write_text(json.dumps(meta, indent=2) + "\n")
            if target.exists():
                shutil.rmtree(target)
            os.replace(staging, target)
        finally:
            if staging.exists():
                shutil.rmtree(staging, ignore_errors=True)
        self._locators.pop(name, None)
        return KnownObject(name, meta["class_name"], model, grasps, meta)

    def get(self, name: str) -> KnownObject:
        """The object ``name``; KnownObjectError when there is none or its entry is damaged."""
        check_name(name)
        folder = self.root / name
        if not folder.is_dir():
            known = ", ".join(self.names()) or "none"
            raise KnownObjectError(f"no object {name!r} in {self.root} (known: {known})")
        meta = read_json(folder / META_FILE, KnownObjectError)
        if not isinstance(meta, dict) or meta.get("format") != FORMAT_VERSION or meta.get("name") != name:
            raise KnownObjectError(f"{folder / META_FILE}: not a format-{FORMAT_VERSION} entry for {name!r}")
        pc = o3d.io.read_point_cloud(str(folder / MODEL_FILE)) if (folder / MODEL_FILE).is_file() else None
        if pc is None or len(pc.points) < MIN_MODEL_POINTS or not pc.has_normals():
            raise KnownObjectError(f"{folder / MODEL_FILE}: missing, unreadable, without normals or under "
                                   f"{MIN_MODEL_POINTS} points")
        model = ObjectModel.from_o3d(pc)
        if not (np.isfinite(model.points_obj).all() and np.isfinite(model.normals_obj).all()) or \
                len(model.points_obj) != meta.get("points"):
            raise KnownObjectError(f"{folder / MODEL_FILE}: {len(model.points_obj)} points, non-finite values or "
                                   f"not the {meta.get('points')} points {META_FILE} records")
        grasps = parse_grasps(read_json(folder / GRASPS_FILE, KnownObjectError), str(folder / GRASPS_FILE))
        return KnownObject(name, str(meta.get("class_name") or name), model, grasps, meta)

    def remove(self, name: str) -> None:
        check_name(name)
        folder = self.root / name
        if not folder.is_dir():
            raise KnownObjectError(f"no object {name!r} in {self.root}")
        shutil.rmtree(folder)
        self._locators.pop(name, None)

    def locator(self, name: str) -> KnownObjectLocator:
        """The trained pose estimator of ``name``, kept for the next call (training costs 0.1 to 3 s)
        while the entry stays as it is: one rewritten by another process (the simulated world writes
        each scene's objects) is trained anew."""
        try:
            stamp = (self.root / name / META_FILE).stat().st_mtime_ns if name in self else None
        except OSError:
            stamp = None
        kept = self._locators.get(name)
        if kept is None or kept[0] != stamp:
            kept = self._locators[name] = (stamp, KnownObjectLocator(self.get(name).model, name=name, accept=self.accept))
        return kept[1]


