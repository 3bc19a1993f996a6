"""Typed config and flags, the key module, and the exported JSON Schema."""
from __future__ import annotations

import argparse
import json
import re
from dataclasses import dataclass
from pathlib import Path

import pytest
from pydantic import Field

from schemas import export, keys
from services.common.config import (DEFAULT_ROUTER_ENDPOINT, ConfigError, ServiceConfig, add_settings_flags,
                                    add_zenoh_flags, load_settings, settings_json, zenoh_config)
from tests.conftest import REPO


def test_settings_file_and_overrides(tmp_path: Path):
    file = tmp_path / "refine.toml"
    file.write_text('robot = "arm2"\nqueue_depth = 4\n')
    config = load_settings(ServiceConfig, file, ["queue_depth=8", "log_level=debug"])
    assert (config.robot, config.queue_depth, config.log_level) == ("arm2", 8, "debug")


@pytest.mark.parametrize("overrides, needle", [
    (["queue_depth=0"], "queue_depth"),
    (["queue_depth=many"], "queue_depth"),
    (["colour=red"], "colour"),
    (["robot=a/b"], "robot"),
    (["noequals"], "KEY=VALUE"),
])
def test_bad_settings_name_the_field(overrides, needle):
    with pytest.raises(ConfigError, match=needle):
        load_settings(ServiceConfig, None, overrides)


def test_unreadable_settings_files(tmp_path: Path):
    with pytest.raises(ConfigError, match="cannot read settings file"):
        load_settings(ServiceConfig, tmp_path / "missing.toml")
    bad = tmp_path / "bad.json"
    bad.write_text("{nope")
    with pytest.raises(ConfigError, match="does not parse"):
        load_settings(ServiceConfig, bad)


@dataclass(frozen=True)
class _Group:
    """A parameter group as the algorithm modules write them."""

    limit_m: float = 0.1
    steps: int = 3
    pair: tuple[float, float] = (0.0, 1.0)

    def __post_init__(self) -> None:
        if not self.limit_m > 0:
            raise ValueError(f"limit_m must be > 0, got {self.limit_m}")


class _Config(ServiceConfig):
    group: _Group = Field(default_factory=_Group)


def test_nested_groups_from_a_file_and_overrides(tmp_path: Path):
    file = tmp_path / "s.toml"
    file.write_text("[group]\nlimit_m = 0.2\npair = [0.5, 2.0]\n")
    config = load_settings(_Config, file, ["group.steps=5"])
    assert config.group == _Group(limit_m=0.2, steps=5, pair=(0.5, 2.0))
    # what --check-settings prints is read back as it was
    again = tmp_path / "again.json"
    again.write_text(settings_json(config))
    assert load_settings(_Config, again) == config


def test_later_settings_files_win_table_by_table(tmp_path: Path):
    """A robot's file (say deploy/arm.toml) then a service's: both are read, the later one's values
    win, and a table is merged key by key, not replaced."""
    robot, service = tmp_path / "arm.toml", tmp_path / "service.toml"
    robot.write_text("queue_depth = 4\n[group]\nlimit_m = 0.2\nsteps = 7\n")
    service.write_text("queue_depth = 8\n[group]\nsteps = 9\n")
    config = load_settings(_Config, [robot, service])
    assert config.queue_depth == 8 and config.group == _Group(limit_m=0.2, steps=9)
    parser = argparse.ArgumentParser()
    add_settings_flags(parser)
    assert parser.parse_args(["--settings", str(robot), "--settings", str(service)]).settings == [robot, service]
    service.write_text("[group]\nlimit_m = -1\n")
    with pytest.raises(ConfigError, match=f"in {robot}, {service}: group: limit_m must be > 0"):
        load_settings(_Config, [robot, service])


@pytest.mark.parametrize("overrides, message", [
    (["group.limit_m=-1"], "group: limit_m must be > 0, got -1.0"),
    (["group.limti_m=1"], "group.limti_m: unknown setting"),
    (["group.steps=many"], "group.steps: Input should be a valid integer"),
    (["group.limit_m=NaN"], "group.limit_m: Input should be a finite number"),
    (["group=3"], "group:"),
])
def test_a_bad_value_in_a_group_names_the_group_and_the_field(overrides, message):
    with pytest.raises(ConfigError) as err:
        load_settings(_Config, None, overrides)
    assert message in str(err.value)


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_zenoh_flags(parser)
    add_settings_flags(parser)
    return parser.parse_args(argv)


def test_zenoh_flags_default_to_a_client_of_the_local_router():
    conf = json.loads(zenoh_config(parse()).get_json("connect/endpoints"))
    assert conf == [DEFAULT_ROUTER_ENDPOINT]
    assert json.loads(zenoh_config(parse()).get_json("mode")) == "client"


def test_zenoh_flags_are_applied():
    conf = zenoh_config(parse("--mode", "peer", "-l", "tcp/127.0.0.1:0", "--cfg", "scouting/delay:0"))
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    with pytest.raises(ConfigError, match="PATH:VALUE"):
        zenoh_config(parse("--cfg", "nocolon"))
    with pytest.raises(ConfigError, match="cannot read zenoh config"):
        zenoh_config(parse("-c", "/nonexistent.json5"))


def test_key_layout():
    assert keys.health("refine").key("demo") == "hitl/demo/refine/health"
    assert keys.alive_key("demo", "refine") == "hitl/demo/refine/alive"
    assert keys.service_of_alive_key("hitl/demo/refine/alive") == "refine"
    assert keys.find_query("refine/health").reply.schema_name == "hitl.Health"
    assert keys.find_query("hitl/arm2/refine/health").service == "refine"
    for bad in ("", "a/b", "*", "@x", "x" * 65):
        with pytest.raises(ValueError):
            keys.health("refine").key(bad)


def test_nothing_but_the_key_module_spells_a_key():
    """'One module names every key': no other source file has a literal starting with hitl/."""
    literal = re.compile(r"""["']hitl/""")
    offenders = [str(p.relative_to(REPO)) for folder in ("services", "schemas", "bench")
                 for p in (REPO / folder).rglob("*.py")
                 if p != REPO / "schemas" / "keys.py" and literal.search(p.read_text())]
    assert offenders == []


def test_exported_json_schemas_are_up_to_date():
    """`make schemas` output is committed; a changed message without a re-export fails here."""
    on_disk = {p.name: p.read_text() for p in export.EXPORT_DIR.glob("*.json")}
    assert on_disk == export.render(), "run `make schemas` and commit schemas/json/"


def test_exported_schema_describes_the_envelope_and_arrays():
    cloud = json.loads((export.EXPORT_DIR / "PointCloud.json").read_text())
    assert cloud["properties"]["schema"] == {"type": "string", "const": "hitl.PointCloud"}
    assert cloud["properties"]["version"] == {"type": "integer", "const": 1}  # not 1.0, not true
    points = cloud["properties"]["body"]["properties"]["points_m"]
    assert points["properties"]["dtype"] == {"const": "float32"}
    assert points["x-ndarray"] == {"dtype": "float32", "shape": [None, 3]}
    index = json.loads((export.EXPORT_DIR / "index.json").read_text())
    assert {"key": "hitl/<robot>/refine/health", "request": "hitl.HealthRequest", "reply": "hitl.Health",
            "error": "hitl.ErrorReply", "doc": keys.health("refine").doc} in index["queries"]


def test_grasp_width_limit_is_the_gripper_stroke():
    """schemas/ must not import the services, so the stroke is repeated there; this keeps them equal."""
    from schemas.grasp import MAX_OPENING_M
    from services.core.gripper import GRIPPER

    assert MAX_OPENING_M == GRIPPER.stroke_m
