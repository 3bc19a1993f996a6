"""``python -m services.<name>``: flags, typed config, logging, then serve until a signal."""
from __future__ import annotations

import argparse
import sys
from typing import Callable, TypeVar

import zenoh

from services.common.config import (ConfigError, ServiceConfig, add_settings_flags, add_zenoh_flags, load_settings,
                                    settings_json, zenoh_config)
from services.common.security import warn_if_plain
from services.common.service import Service, setup_logging
from services.common.zerror import zenoh_message

C = TypeVar("C", bound=ServiceConfig)


def _service_name(prog: str) -> str:
    """``python -m services.sim serve`` -> ``sim``: the principal a service presents by default."""
    return next((w.split(".")[1] for w in prog.split() if w.startswith("services.")), prog)


def settings_from_args(prog: str, args: argparse.Namespace, config_type: type[C]) -> tuple[C, zenoh.Config]:
    """The typed settings and the Zenoh config from a service's flags, logging set up; a bad
    setting ends the process with exit code 2 and a message naming it. ``--check-settings``
    prints the settings and ends it with 0 there."""
    try:
        config = load_settings(config_type, args.settings, args.overrides)
        zconf = zenoh_config(args, wait_for_router=True, default_principal=_service_name(prog))
    except ConfigError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    if getattr(args, "check_settings", False):
        print(settings_json(config))
        raise SystemExit(0)
    setup_logging(config.log_level)
    warn_if_plain(zconf, prog)
    return config, zconf


def service_main(name: str, description: str, *, config_type: type[ServiceConfig] = ServiceConfig,
                 build: Callable[[Service], None] = lambda service: None, argv: list[str] | None = None) -> int:
    """Run one service process. ``build`` makes the service's algorithms from ``service.config``
    and registers its queries and publishers: nothing is built before the settings are read."""
    parser = argparse.ArgumentParser(prog=f"python -m services.{name}", description=description)
    add_zenoh_flags(parser)
    add_settings_flags(parser)
    config, zconf = settings_from_args(parser.prog, parser.parse_args(argv), config_type)
    service = Service(name, config, zconf)
    build(service)
    try:
        service.run()
    except zenoh.ZError as exc:  # a Zenoh config it cannot use: exit, and let the supervisor retry
        service.log.error("cannot reach the Zenoh network: %s", zenoh_message(exc))
        return 1
    return 0
