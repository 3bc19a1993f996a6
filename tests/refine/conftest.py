"""The refine service in this process, on the test's router (tests/conftest.py)."""
from __future__ import annotations

import pytest

from services.common.config import client_of
from services.common.service import Service
from services.refine.wiring import RefineConfig, build


@pytest.fixture
def refine(router):
    service = Service("refine", RefineConfig(), client_of(router))
    build(service)
    with service:
        yield service
