"""One RGB-D frame type and one intrinsics type, converted to and from the wire in one place
(issue 11, item 1): the sources are read with ``ast``, so a second converter or type fails here."""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SOURCES = sorted(p for top in ("services", "bench", "schemas") for p in (REPO / top).rglob("*.py"))
#: The wire message is built from a frame only by RGBD.to_message.
CONVERTER = REPO / "services" / "core" / "frames.py"
#: Where each frame-ish type may be defined: nowhere else.
TYPES = {"RGBD": REPO / "services" / "core" / "frames.py", "RGBDFrame": REPO / "schemas" / "sensing.py",
         "Intrinsics": REPO / "schemas" / "sensing.py", "Frame": None}


def _trees():
    return [(path, ast.parse(path.read_text())) for path in SOURCES]


def test_the_wire_frame_is_built_in_one_place():
    builders = [f"{path.relative_to(REPO)}:{node.lineno}" for path, tree in _trees() for node in ast.walk(tree)
                if isinstance(node, ast.Call) and getattr(node.func, "id", getattr(node.func, "attr", "")) == "RGBDFrame"
                and path != CONVERTER]
    assert not builders, "build hitl.RGBDFrame with RGBD.to_message, not by hand:\n" + "\n".join(builders)


def test_one_frame_type_and_one_intrinsics_type():
    defined = [(node.name, path) for path, tree in _trees() for node in ast.walk(tree)
               if isinstance(node, ast.ClassDef) and node.name in TYPES]
    stray = [f"{path.relative_to(REPO)}: class {name}" for name, path in defined if TYPES[name] != path]
    assert not stray, "a second frame or intrinsics type:\n" + "\n".join(stray)
    assert {name for name, _ in defined} == {"RGBD", "RGBDFrame", "Intrinsics"}
