"""The wire: typed messages (pydantic v2), their msgpack codec, the key space and the typed error.

Importing ``schemas`` registers every message (``schemas.base.REGISTRY``); ``make schemas``
exports their JSON Schema to ``schemas/json/`` for clients in other languages.
"""
from schemas import driver, errors, geometry, grasp, motion, orchestrator, quality, sensing, service, sim, vision  # noqa: F401  (registers the messages)
