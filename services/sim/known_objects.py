"""The simulated objects in a known-object database (sec. 4.3): what ``hitl demo`` gives the vision
service, so that ``hitl pick --object mug`` runs the known-object path on a fresh machine.

A library object's sizes are drawn anew for every scene, and a model a few per cent off the object
is rejected (the camera "sees through" it), so the database must hold the very objects of the scene:
the simulated world, given a database (its ``known_objects_db`` setting), writes each scene's
library objects into it at every reset, their models scanned from the very meshes it renders
(``meshes.mesh_of_spec``), with the models' principal-axis grasps. Before the first scene, the names
alone go in at the middle of their ranges (``objects.nominal_object``), so that every name is known.
An entry's ``source`` names its mesh's digest: a fill skips every object whose mesh is there already
(scanning takes 0.4 to 0.9 s an object on this machine).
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
from services.sim.objects import LIBRARY, ObjectSpec, nominal_object
from services.vision.known import ObjectDatabase, model_from_mesh
from services.vision.known.database import META_FILE
from services.vision.known.grasps import axis_grasps


@dataclass(frozen=True)
class Filled:
    name: str
    added: bool
    """False: the database already held this very mesh."""
    seconds: float


def mesh_source(spec: ObjectSpec) -> tuple[object, str]:
    """The object's mesh and the ``source`` an entry made from it carries."""
    mesh = mesh_of_spec(spec)
    digest = hashlib.sha256()
    for array in (np.asarray(mesh.vertices, dtype="<f8"), np.asarray(mesh.triangles, dtype="<i8")):
        digest.update(np.ascontiguousarray(array).tobytes())
    return mesh, f"sim:{spec.name}:sha256:{digest.hexdigest()[:16]}"


def stored_source(db: ObjectDatabase, name: str) -> str | None:
    try:
        return json.loads((db.root / name / META_FILE).read_text()).get("source")
    except (OSError, ValueError):   # absent or damaged: written anew
        return None


def fill_database(root: str | Path, objects: Sequence[str | ObjectSpec]) -> list[Filled]:
    """Write each object to the database at ``root`` unless it holds the same mesh. An object given
    by its library name goes in at its nominal size, and only where the database holds no simulated
    mesh of that name (a scene's own, which a reset wrote, is the better model). Objects that are no
    library object (a user's mesh) and names that occur twice are left out."""
    db = ObjectDatabase(root)
    by_name = {o for o in objects if isinstance(o, str)}
    specs = [nominal_object(o) if isinstance(o, str) else o for o in objects]
    names = [s.name for s in specs]
    done = []
    for spec in specs:
        name = spec.name
        if name not in LIBRARY or names.count(name) > 1:
            continue
        start = time.monotonic()
        stored = stored_source(db, name)
        if name in by_name and stored is not None and stored.startswith(f"sim:{name}:"):
            done.append(Filled(name, False, time.monotonic() - start))
            continue
        mesh, source = mesh_source(spec)
        added = stored != source
        if added:
            model = model_from_mesh(mesh, label=source)
            db.add(name, model, grasps=axis_grasps(model), source=source, overwrite=True)
        done.append(Filled(name, added, time.monotonic() - start))
    return done
