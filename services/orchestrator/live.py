"""Which services are alive: their liveliness tokens and what their health queries say.

Shared by ``hitl services`` / ``hitl status`` (cli.py) and the demo launcher (demo.py).
"""
from __future__ import annotations

import json
from typing import Any

import zenoh

from schemas import keys
from schemas.errors import HitlError
from schemas.service import Health, HealthRequest
from services.common.client import call

#: How long each liveliness and health answer is waited for (s).
HEALTH_TIMEOUT_S = 2.0


def token_holders(session: zenoh.Session, robot: str) -> dict[str, int]:
    """How many sessions hold each service's token, from the routers' admin space (readable by the
    operator only in the deployed system: elsewhere this is empty). Zenoh merges equal tokens, so
    more than one holder means one's death goes unseen while another lives."""
    holders: dict[str, set[str]] = {}
    selector = f"@/*/router/token/{keys.alive_pattern(robot)}"
    for reply in session.get(selector, timeout=HEALTH_TIMEOUT_S):
        if reply.ok is None:
            continue
        key = str(reply.ok.key_expr).split("/router/token/", 1)[1]
        try:
            entry = json.loads(reply.ok.payload.to_string())
            name = keys.service_of_alive_key(key)
        except ValueError:
            continue
        holders.setdefault(name, set()).update(entry.get("clients", []), entry.get("peers", []))
    return {name: len(zids) for name, zids in holders.items()}


def live_services(session: zenoh.Session, robot: str) -> list[dict[str, Any]]:
    """One row per live service: its liveliness token, then what its health query says; a token
    held by more than one session is reported in the row's status."""
    names = sorted({keys.service_of_alive_key(str(r.ok.key_expr))
                    for r in session.liveliness().get(keys.alive_pattern(robot), timeout=HEALTH_TIMEOUT_S)
                    if r.ok is not None})
    rows = []
    held = token_holders(session, robot)
    for name in names:
        row: dict[str, Any] = {"service": name}
        try:
            health = call(session, keys.health(name).key(robot), HealthRequest(), Health, HEALTH_TIMEOUT_S)
            row |= health.model_dump(include={"machine", "version", "pid", "uptime_s", "status"})
        except HitlError as exc:
            row |= {"status": f"alive, health failed: {exc}"}
        if held.get(name, 1) > 1:
            row |= {"holders": held[name], "status": f"{row.get('status', '')}; WARNING: its token is held by "
                    f"{held[name]} sessions: while another lives, this one's death goes unseen"}
        rows.append(row)
    return rows
