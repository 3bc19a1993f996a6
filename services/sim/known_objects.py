"""The simulated objects in a known-object database (sec. 4.3): what ``hitl demo`` gives the vision
service, so that ``hitl pick --object mug`` runs the known-object path on a fresh machine.

Each library object goes in at the middle of its randomized ranges (``objects.nominal_object``),
its model scanned from the very mesh the simulator renders (``meshes.mesh_of_spec``), with the
model's principal-axis grasps. The entry's ``source`` names the mesh's digest, so a second fill skips
every object whose mesh has not changed (scanning takes about 0.5 s an object on this machine).
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from services.sim.meshes import mesh_of_spec
from services.sim.objects import nominal_object
from services.vision.known import ObjectDatabase, model_from_mesh
from services.vision.known.database import META_FILE
from services.vision.known.grasps import axis_grasps


@dataclass(frozen=True)
class Filled:
    name: str
    added: bool
    """False: the database already held this very mesh."""
    seconds: float


def mesh_source(name: str) -> tuple[object, str]:
    """The nominal object's mesh and the ``source`` an entry made from it carries."""
    mesh = mesh_of_spec(nominal_object(name))
    digest = hashlib.sha256()
    for array in (np.asarray(mesh.vertices, dtype="<f8"), np.asarray(mesh.triangles, dtype="<i8")):
        digest.update(np.ascontiguousarray(array).tobytes())
    return mesh, f"sim:{name}:sha256:{digest.hexdigest()[:16]}"


def stored_source(db: ObjectDatabase, name: str) -> str | None:
    try:
        return json.loads((db.root / name / META_FILE).read_text()).get("source")
    except (OSError, ValueError):   # absent or damaged: written anew
        return None


def fill_database(root: str | Path, names: Sequence[str]) -> list[Filled]:
    """Add every named library object to the database at ``root`` unless it holds the same mesh."""
    db = ObjectDatabase(root)
    done = []
    for name in names:
        start = time.monotonic()
        mesh, source = mesh_source(name)
        added = stored_source(db, name) != source
        if added:
            model = model_from_mesh(mesh, label=source)
            db.add(name, model, grasps=axis_grasps(model), source=source, overwrite=True)
        done.append(Filled(name, added, time.monotonic() - start))
    return done
