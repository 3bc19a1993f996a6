"""The motion service in this process, on the module's simulated world (tests/conftest.py)."""
from __future__ import annotations

import pytest

from services.common.config import client_of
from services.common.service import Service
from services.motion.wiring import MotionConfig, build


@pytest.fixture
def motion(sim_endpoint, sim):
    service = Service("motion", MotionConfig(), client_of(sim_endpoint))
    build(service)
    with service:
        yield service
