"""The refine service in this process, on the test's router (tests/conftest.py)."""
from __future__ import annotations

import pytest

from services.common.config import ServiceConfig, client_of
from services.common.service import Service
from services.refine.wiring import build


@pytest.fixture
def refine(router):
    service = Service("refine", ServiceConfig(), client_of(router))
    build(service)
    with service:
        yield service
