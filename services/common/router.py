"""A Zenoh router inside a Python process (zenohd is not installable here; DESIGN.md).

``hitl router`` runs one from ``deploy/router.json5`` by default; tests open one on a free port
with :func:`open_router` and read its real locator from the admin space.
"""
from __future__ import annotations

import json
from pathlib import Path

import zenoh

from services.common.security import Credentials

#: The single-machine router config shipped in deploy/.
DEFAULT_ROUTER_CONFIG = Path(__file__).resolve().parents[2] / "deploy" / "router.json5"


def router_config(config_file: Path | None = DEFAULT_ROUTER_CONFIG, listen: list[str] | None = None,
                  connect: list[str] | None = None, credentials: Credentials | None = None,
                  access_control: dict | None = None) -> zenoh.Config:
    """Router mode from a JSON5 file (or built-in defaults), with listen/connect endpoints replaced.

    ``credentials``: mutual TLS as that router's principal (peers without our CA's certificate are
    refused); ``access_control``: the ACL (services/common/security.py), which needs them."""
    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    inserts = {
        "mode": '"router"',
        # Always off, whatever the file says: an in-process router opens in ms instead of 0.5 s.
        "scouting/delay": "0",
    }
    if config_file is None:
        inserts |= {
            "scouting/multicast/enabled": "false", "scouting/gossip/enabled": "false",
            "adminspace/enabled": "true", "adminspace/permissions/read": "true",
            "transport/shared_memory/enabled": "true",
        }
    if listen:
        inserts["listen/endpoints"] = json.dumps(list(listen))
    if connect:
        inserts["connect/endpoints"] = json.dumps(list(connect))
    for path, value in inserts.items():
        conf.insert_json5(path, value)
    if credentials is not None:
        credentials.apply(conf, listen=True)
    if access_control is not None:
        if credentials is None:
            raise ValueError("an ACL by certificate common name needs the router's TLS credentials")
        conf.insert_json5("access_control", json.dumps(access_control))
    return conf


def open_router(config_file: Path | None = DEFAULT_ROUTER_CONFIG, listen: list[str] | None = None,
                connect: list[str] | None = None, credentials: Credentials | None = None,
                access_control: dict | None = None) -> zenoh.Session:
    """Open a router session; close it to stop the router."""
    return zenoh.open(router_config(config_file, listen, connect, credentials, access_control))


def locators(session: zenoh.Session) -> list[str]:
    """The endpoints a router really listens on (port 0 resolved), from its admin space."""
    for reply in session.get(f"@/{session.zid()}/router", timeout=2.0):
        if reply.ok is not None:
            return list(json.loads(reply.ok.payload.to_string()).get("locators", []))
    raise RuntimeError("router admin space did not answer; is adminspace/permissions/read on?")
