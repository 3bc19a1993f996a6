"""Messages every service speaks: health."""
from __future__ import annotations

from pydantic import Field

from schemas.base import Message


class HealthRequest(Message):
    """Ask a service how it is. An empty payload means the same."""

    schema_name = "hitl.HealthRequest"
    schema_version = 1


class Health(Message):
    """What a service says about itself."""

    schema_name = "hitl.Health"
    schema_version = 1

    service: str
    """The service's name, e.g. ``refine``."""
    version: str
    """The project version the service runs."""
    machine: str
    """Host name of the machine it runs on."""
    pid: int = Field(ge=0)
    started_at_s: float = Field(ge=0)
    """Unix time the service came up."""
    uptime_s: float = Field(ge=0)
    status: str = "ok"
    """``ok``, or a short word for what is degraded."""
    queries: list[str] = Field(default_factory=list)
    """The keys this service answers."""
    publications: list[str] = Field(default_factory=list)
    """The keys this service publishes."""
