"""The object config file is a user boundary: bad entries get a clear error naming them."""
from __future__ import annotations

import pytest

from services.sim.objects import load_object_config


@pytest.mark.parametrize("text, needle", [
    ('[[object]]\nname = "x"\n', "has no 'mesh'"),
    ('[[object]]\nmesh = "a.obj"\ncolour = 3\n', "unknown keys ['colour']"),
    ("[[object]\n", "object config"),
    ('[[object]]\nmesh = "a.obj"\nscale = 0\n', "'scale' must be a number > 0"),
    ('[[object]]\nmesh = "a.obj"\nscale = "mm"\n', "'scale' must be a number > 0"),
    ('[[object]]\nmesh = 3\n', "must be paths"),
])
def test_bad_object_config(tmp_path, text, needle):
    path = tmp_path / "objects.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        load_object_config(path)


def test_missing_object_config_file(tmp_path):
    with pytest.raises(ValueError, match="object config"):
        load_object_config(tmp_path / "nope.toml")
