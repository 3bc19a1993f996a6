"""Which services are alive: their liveliness tokens and what their health queries say.

Shared by ``hitl services`` / ``hitl status`` (cli.py) and the demo launcher (demo.py).
"""
from __future__ import annotations

from typing import Any

import zenoh

from schemas import keys
from schemas.errors import HitlError
from schemas.service import Health, HealthRequest
from services.common.client import call

#: How long each liveliness and health answer is waited for (s).
HEALTH_TIMEOUT_S = 2.0


def live_services(session: zenoh.Session, robot: str) -> list[dict[str, Any]]:
    """One row per live service: its liveliness token, then what its health query says."""
    names = sorted({keys.service_of_alive_key(str(r.ok.key_expr))
                    for r in session.liveliness().get(keys.alive_pattern(robot), timeout=HEALTH_TIMEOUT_S)
                    if r.ok is not None})
    rows = []
    for name in names:
        row: dict[str, Any] = {"service": name}
        try:
            health = call(session, keys.health(name).key(robot), HealthRequest(), Health, HEALTH_TIMEOUT_S)
            row |= health.model_dump(include={"machine", "version", "pid", "uptime_s", "status"})
        except HitlError as exc:
            row |= {"status": f"alive, health failed: {exc}"}
        rows.append(row)
    return rows
