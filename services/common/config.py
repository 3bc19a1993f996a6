"""Command-line flags and typed configs, shared by every service and the ``hitl`` CLI.

Two kinds of settings:

* Zenoh flags, as in zenoh-python's examples: ``--mode``, ``-e/--connect``, ``-l/--listen``,
  ``-c/--config FILE`` (a Zenoh JSON5 config), ``--cfg PATH:VALUE`` (one JSON5 insert) and
  ``--no-multicast-scouting``. A service with none of them is a client of the router on this
  machine (``DEFAULT_ROUTER_ENDPOINT``).
* The service's own typed config: ``--settings FILE`` (TOML or JSON) and ``--set key=value``
  overrides (dotted keys for nested fields; the value is read as JSON when it parses, else as a
  string). Unknown keys and bad values are refused with a message naming the field.
  ``--check-settings`` prints the effective settings as JSON and exits (no network).

Algorithm parameter groups are frozen dataclasses (or pydantic models) of the algorithm modules,
embedded as typed fields of a service's config: ``[refinement]`` in a TOML file or
``--set refinement.score_threshold=0.9`` reaches ``RefineConfig.refinement.score_threshold``. A
group's own range checks (``__post_init__`` raising ``ValueError``) are reported with the group's
path, e.g. ``refinement: score_threshold must be in (0, 1], got 1.5``.
"""
from __future__ import annotations

import argparse
import json
import tomllib
from pathlib import Path
from typing import Any, Sequence, TypeVar

import zenoh
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from schemas.codec import DEFAULT_MAX_PAYLOAD_BYTES
from schemas.keys import DEFAULT_ROBOT, check_chunk
from services.common.security import OPERATOR, Credentials
from services.common.shm import ShmSettings
from services.common.zerror import zenoh_message

#: Where a service looks for its router when no Zenoh flag says otherwise.
DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"

C = TypeVar("C", bound="ServiceConfig")


class ConfigError(ValueError):
    """A config file, a ``--set`` override or a Zenoh flag that cannot be used."""


class ServiceConfig(BaseModel):
    """Settings every service has. A service extends this with its own fields."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)

    robot: str = DEFAULT_ROBOT
    """Robot name: the second chunk of every key (``hitl/<robot>/...``)."""
    max_payload_bytes: int = Field(DEFAULT_MAX_PAYLOAD_BYTES, gt=0, le=1 << 31)
    """Largest request payload the service decodes; bigger ones get ``bad_request``."""
    log_level: str = Field("info", pattern="^(debug|info|warning|error)$")
    queue_depth: int = Field(16, ge=1, le=1024)
    """Queries waiting per queryable before Zenoh pushes back."""
    shm: ShmSettings = ShmSettings()
    """Which replies and publications come from Zenoh's shared-memory provider (services/common/shm.py)."""

    @field_validator("robot")
    @classmethod
    def _robot_is_a_key_chunk(cls, value: str) -> str:
        return check_chunk(value, "robot")


def add_zenoh_flags(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("zenoh")
    group.add_argument("--mode", choices=("peer", "client", "router"), default=None,
                       help="zenoh session mode (default: client of the local router)")
    group.add_argument("-e", "--connect", action="append", default=[], metavar="ENDPOINT",
                       help=f"endpoint to connect to, e.g. {DEFAULT_ROUTER_ENDPOINT} (repeatable)")
    group.add_argument("-l", "--listen", action="append", default=[], metavar="ENDPOINT",
                       help="endpoint to listen on (repeatable)")
    group.add_argument("-c", "--config", type=Path, default=None, metavar="FILE",
                       help="a zenoh JSON5 config file; flags override it")
    group.add_argument("--cfg", action="append", default=[], metavar="PATH:VALUE",
                       help="one zenoh config insert, e.g. 'transport/shared_memory/enabled:true' (repeatable)")
    group.add_argument("--no-multicast-scouting", action="store_true",
                       help="disable multicast scouting (it is already off when connecting to a router)")
    group.add_argument("--tls", type=Path, default=None, metavar="PKI_DIR",
                       help="mutual TLS with the certificates of deploy/make-certs.sh in PKI_DIR (endpoints tls/...); "
                            "without it the links are plain TCP: development only")
    group.add_argument("--principal", default=None, metavar="NAME",
                       help="whose certificate to present with --tls (the process's name in deploy/system.toml, "
                            "operator or viewer; default: operator for the CLI, the service's own name for a service)")


def add_settings_flags(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("service settings")
    group.add_argument("--settings", type=Path, action="append", default=[], metavar="FILE",
                       help="the service's typed config (TOML or JSON); repeatable: a later file's values "
                            "override an earlier one's, table by table (e.g. the robot's arm.toml, then the service's)")
    group.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                       help="override one setting, e.g. --set robot=arm2 or --set refinement.score_threshold=0.9 "
                            "(dotted keys reach nested parameter groups; repeatable)")
    group.add_argument("--check-settings", action="store_true",
                       help="print the effective settings as JSON and exit (0: valid, 2: a bad value)")


def zenoh_config(args: argparse.Namespace, *, default_mode: str = "client", wait_for_router: bool = False,
                 default_principal: str = OPERATOR) -> zenoh.Config:
    """A Zenoh config from the flags. Without flags: a client of the local router.

    ``wait_for_router``: opening the session blocks until a router answers, instead of failing at
    once. Services use it, so that a machine's services may start before its router does.
    ``--tls DIR`` presents ``--principal``'s certificate (else ``default_principal``'s).
    """
    try:
        conf = zenoh.Config.from_file(str(args.config)) if args.config else zenoh.Config()
    except Exception as exc:  # zenoh raises its own error type for unreadable or invalid files
        raise ConfigError(f"cannot read zenoh config {args.config}: {zenoh_message(exc)}") from None
    mode = args.mode or (None if args.config else default_mode)
    connect = list(args.connect)
    if mode == "client" and not connect and not args.config:
        connect = [DEFAULT_ROUTER_ENDPOINT]
    inserts: list[tuple[str, str]] = []
    if mode:
        inserts.append(("mode", json.dumps(mode)))
    if connect:
        inserts.append(("connect/endpoints", json.dumps(connect)))
    if args.listen:
        inserts.append(("listen/endpoints", json.dumps(list(args.listen))))
    if args.no_multicast_scouting or not args.config:
        inserts.append(("scouting/multicast/enabled", "false"))
    if wait_for_router:
        inserts += [("connect/timeout_ms", "-1"), ("connect/exit_on_failure", "false")]
    for item in args.cfg:
        path, sep, value = item.partition(":")
        if not sep or not path:
            raise ConfigError(f"--cfg wants PATH:VALUE, got {item!r}")
        inserts.append((path, value))
    for path, value in inserts:
        try:
            conf.insert_json5(path, value)
        except Exception as exc:
            raise ConfigError(f"bad zenoh setting {path} = {value}: {zenoh_message(exc)}") from None
    if getattr(args, "tls", None):
        try:
            Credentials(args.tls, args.principal or default_principal).apply(conf, listen=mode == "router")
        except FileNotFoundError as exc:
            raise ConfigError(str(exc)) from None
    return conf


def load_settings(config_type: type[C], files: Path | Sequence[Path] | None = None, overrides: list[str] = ()) -> C:
    """The typed config from settings files (merged in order: a later file's value wins, tables are
    merged key by key) plus ``key=value`` overrides, or :class:`ConfigError`."""
    paths = [] if files is None else [files] if isinstance(files, (str, Path)) else list(files)
    data: dict[str, Any] = {}
    for path in paths:
        _merge(data, _read_settings_file(path))
    file = ", ".join(map(str, paths))
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set wants KEY=VALUE, got {item!r}")
        _assign(data, key.split("."), _parse_value(raw))
    try:
        return config_type.model_validate(data)
    except ValidationError as exc:
        source = f" in {file}" if file else ""
        raise ConfigError(f"invalid {config_type.__name__}{source}: "
                          + "; ".join(_problem(e) for e in exc.errors())) from None


def _problem(error: dict[str, Any]) -> str:
    """One validation error as ``path.to.field: what is wrong (got value)``."""
    path = ".".join(map(str, error["loc"]))
    if error["type"] == "value_error":
        # A group's own check (``__post_init__`` or a model validator): its message names the field.
        return f"{path}: {error['ctx']['error'] if 'ctx' in error else error['msg']}"
    if error["type"] in ("unexpected_keyword_argument", "extra_forbidden"):
        return f"{path}: unknown setting"
    return f"{path}: {error['msg']} (got {error.get('input')!r})"


def settings_json(config: BaseModel) -> str:
    """The effective settings, nested groups included, as the JSON that ``--settings`` reads back."""
    return config.model_dump_json(indent=2)


def _read_settings_file(file: Path) -> dict[str, Any]:
    try:
        text = Path(file).read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read settings file {file}: {exc.strerror}") from None
    try:
        data = json.loads(text) if Path(file).suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"settings file {file} does not parse: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"settings file {file} must hold a table/object at the top")
    return data


def _merge(into: dict[str, Any], data: dict[str, Any]) -> None:
    for key, value in data.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = value


def _parse_value(raw: str) -> Any:
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw


def _assign(data: dict[str, Any], path: list[str], value: Any) -> None:
    for part in path[:-1]:
        data = data.setdefault(part, {})
        if not isinstance(data, dict):
            raise ConfigError(f"--set {'.'.join(path)}: {part} is not a table")
    data[path[-1]] = value


def client_of(endpoint: str, credentials: Credentials | None = None) -> zenoh.Config:
    """The Zenoh config of a client of the router at ``endpoint`` (what tests and tools use);
    with ``credentials``, over mutual TLS as that principal."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if credentials is not None:
        credentials.apply(conf)
    return conf


def pixel_arg(text: str) -> tuple[float, float]:
    """An argparse type: ``U,V`` (column, row) of an image pixel, e.g. ``--at 320,240``."""
    try:
        u, v = (float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected U,V (column,row), got {text!r}") from None
    return u, v


def int_pixel_arg(text: str) -> tuple[int, int]:
    """:func:`pixel_arg` for whole pixels."""
    try:
        u, v = pixel_arg(text)
    except argparse.ArgumentTypeError:
        u = v = 0.5  # not numbers: the same message as for fractions
    if not (u.is_integer() and v.is_integer()):
        raise argparse.ArgumentTypeError(f"expected U,V as two integers (column,row), got {text!r}")
    return int(u), int(v)
