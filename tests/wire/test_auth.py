"""Mutual TLS and the routers' ACL (services/common/security.py), with real routers and sessions.

Each principal connects with its own certificate from deploy/make-certs.sh. Where a test needs the
legitimate holder of a key, that principal's session declares it; every refusal is checked after a
positive control has shown that the same path works for the right principal, so a refusal is never
a propagation delay in disguise.
"""
from __future__ import annotations

import subprocess
import threading
import time
from contextlib import ExitStack
from pathlib import Path

import pytest
import zenoh

from schemas import keys
from services.common.config import ServiceConfig, client_of
from services.common.router import locators, open_router
from services.common.security import Credentials, access_control, warn_if_plain
from services.common.service import Service
from services.orchestrator.system import load_system
from tests.conftest import REPO, wait_for_token

ROBOT = "demo"
SYSTEM = load_system()
ACL = access_control(SYSTEM.services, SYSTEM.machines)


def make_pki(folder: Path) -> Path:
    subprocess.run(["bash", str(REPO / "deploy" / "make-certs.sh"), str(folder)], check=True, capture_output=True)
    return folder


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    return make_pki(tmp_path_factory.mktemp("pki"))


@pytest.fixture(scope="module")
def secure_router(pki):
    """A router as deployed: tls/ only, mTLS, the ACL of deploy/system.toml. Yields (endpoint, zid)."""
    with open_router(None, listen=["tls/127.0.0.1:0"], credentials=Credentials(pki, "router-gpu-box"),
                     access_control=ACL) as router:
        yield locators(router)[0], str(router.zid())


@pytest.fixture
def connect(pki, secure_router):
    """``connect(principal)``: a session of the secure router presenting that principal's certificate."""
    with ExitStack() as stack:
        yield lambda principal: stack.enter_context(zenoh.open(client_of(secure_router[0], Credentials(pki, principal))))


class Counting:
    """A queryable that answers ``b"real"`` and counts the queries that reached it."""

    def __init__(self, session: zenoh.Session, key: str, answer: bytes = b"real") -> None:
        self.count = 0
        self.queryable = session.declare_queryable(key, self._on_query)
        self.answer = answer

    def _on_query(self, query: zenoh.Query) -> None:
        self.count += 1
        query.reply(query.key_expr, self.answer)


def answers(session: zenoh.Session, key: str, timeout_s: float = 1.0) -> list[bytes]:
    return [r.ok.payload.to_bytes() for r in session.get(key, timeout=timeout_s) if r.ok is not None]


def answers_soon(session: zenoh.Session, key: str, timeout_s: float = 10.0) -> list[bytes]:
    """The replies, retried while a new queryable is still propagating (the positive control)."""
    deadline = time.monotonic() + timeout_s
    while not (got := answers(session, key)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return got


def test_a_peer_without_our_certificate_is_refused(pki, secure_router, tmp_path):
    endpoint = secure_router[0]
    no_cert = client_of(endpoint)
    no_cert.insert_json5("transport/link/tls/root_ca_certificate", f'"{pki / "ca.crt"}"')
    plain = client_of(endpoint.replace("tls/", "tcp/"))
    stranger = client_of(endpoint, Credentials(make_pki(tmp_path / "other-ca"), "motion"))  # same name, other CA
    for conf in (no_cert, plain, stranger):
        with pytest.raises(zenoh.ZError):
            zenoh.open(conf).close()


@pytest.mark.parametrize("key, server, allowed, refused", [
    (keys.ARM_COMMAND.key(ROBOT), "sim", "motion", ["orchestrator", "operator", "viewer", "detect", "vision"]),
    (keys.MOTION_EXECUTE.key(ROBOT), "motion", "orchestrator", ["viewer", "detect", "refine", "sim", "operator"]),
    (keys.MOTION_VIEW.key(ROBOT), "motion", "orchestrator", ["viewer", "vision", "detect"]),
    (keys.MOTION_STOP.key(ROBOT), "motion", "operator", ["viewer", "vision", "sim"]),
    (keys.camera_capture().key(ROBOT), "sim", "vision", ["viewer", "detect", "refine"]),
])
def test_only_the_right_principal_may_call(connect, key, server, allowed, refused):
    served = Counting(connect(server), key)
    assert answers_soon(connect(allowed), key) == [b"real"]
    for principal in refused:
        assert answers(connect(principal), key) == [], f"{principal} reached {key}"
    assert served.count == 1


@pytest.mark.parametrize("key, owner, rogue, caller", [
    (keys.camera_capture().key(ROBOT), "sim", "detect", "vision"),     # the phantom-object attack of the issue
    (keys.ARM_COMMAND.key(ROBOT), "sim", "operator", "motion"),
    (keys.health("motion").key(ROBOT), "motion", "vision", "operator"),  # the fake health reply from "evil"
    (keys.health("arm").key(ROBOT), "sim", "motion", "operator"),
    (keys.MOTION_EXECUTE.key(ROBOT), "motion", "refine", "orchestrator"),
])
def test_only_the_holder_may_serve_its_keys(connect, key, owner, rogue, caller):
    caller = connect(caller)
    fake = Counting(connect(rogue), key, b"evil")
    Counting(connect(owner), key)
    assert answers_soon(caller, key) == [b"real"]
    assert answers(caller, key) == [b"real"] and fake.count == 0


def _received_after(subscriber_session, publish_real, publish_fake, key):
    """What a subscriber got from a rogue publishing before and after the real one does (in order)."""
    got: list[bytes] = []
    marker = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        got.append(sample.payload.to_bytes())
        if got[-1] == b"real-2":
            marker.set()

    with subscriber_session.declare_subscriber(key, on_sample):
        deadline = time.monotonic() + 10
        while b"real-1" not in got and time.monotonic() < deadline:
            publish_real(b"real-1")  # until the subscription has propagated
            time.sleep(0.05)
        for _ in range(5):
            publish_fake(b"fake")
        publish_real(b"real-2")
        assert marker.wait(10)
        for _ in range(5):
            publish_fake(b"fake")
        marker.clear()
        publish_real(b"real-2")
        assert marker.wait(10)  # per-link order: a fake put the router had let through came first
    return got


@pytest.mark.parametrize("key, rogue", [
    (keys.ARM_STATE.key(ROBOT), "detect"),           # a foreign arm/state publisher fooled motion/view
    (keys.ARM_STATE.key(ROBOT), "viewer"),
    (keys.camera_frames().key(ROBOT), "orchestrator"),
])
def test_only_the_driver_publishes_arm_state_and_frames(connect, key, rogue):
    driver, fake = connect("sim"), connect(rogue)
    got = _received_after(connect("motion"), lambda b: driver.put(key, b), lambda b: fake.put(key, b), key)
    assert b"fake" not in got and b"real-2" in got


def test_a_service_token_is_held_only_by_its_principal_and_its_death_not_masked(connect):
    """The issue's attack: a stranger's duplicate ``motion`` token hid motion's death."""
    key = keys.alive_key(ROBOT, "motion")
    watcher = connect("orchestrator")
    rogue_token = connect("detect").liveliness().declare_token(key)  # refused by the ACL
    real = connect("motion")
    real_token = real.liveliness().declare_token(key)
    wait_for_token(watcher, key, present=True, timeout_s=10)
    real_token.undeclare()
    wait_for_token(watcher, key, present=False, timeout_s=5)  # the rogue does not keep it alive
    rogue_token.undeclare()


def test_a_second_holder_of_a_token_is_detected(pki, secure_router, caplog):
    """Two processes presenting motion's certificate (the ACL cannot tell them apart): the second says so."""
    first = Service("motion", ServiceConfig(), client_of(secure_router[0], Credentials(pki, "motion"))).start()
    try:
        with caplog.at_level("ERROR"):
            second = Service("motion", ServiceConfig(), client_of(secure_router[0], Credentials(pki, "motion"))).start()
            second.close()
        assert any("already held" in r.getMessage() for r in caplog.records), caplog.text
    finally:
        first.close()


def test_a_second_holder_is_reported_where_tokens_are_listed(pki, secure_router, connect):
    """``hitl services`` (live_services) as the operator reads the holders from the admin space."""
    from services.orchestrator.live import live_services
    endpoint = secure_router[0]
    first = Service("refine", ServiceConfig(), client_of(endpoint, Credentials(pki, "refine"))).start()
    second = None
    try:
        operator = connect("operator")
        wait_for_token(operator, keys.alive_key(ROBOT, "refine"), present=True, timeout_s=10)
        assert [r for r in live_services(operator, ROBOT) if r["service"] == "refine"][0].get("holders") is None
        second = Service("refine", ServiceConfig(), client_of(endpoint, Credentials(pki, "refine"))).start()
        deadline = time.monotonic() + 10
        while "holders" not in (row := [r for r in live_services(operator, ROBOT) if r["service"] == "refine"][0]) \
                and time.monotonic() < deadline:  # the second token is on its way to the router
            time.sleep(0.05)
        assert row["holders"] == 2 and "held by 2 sessions" in row["status"]
    finally:
        first.close()
        if second is not None:
            second.close()


def test_the_viewer_reads_events_images_and_health_and_nothing_else(connect):
    viewer, orchestrator, driver = connect("viewer"), connect("orchestrator"), connect("sim")
    health_key = keys.health("motion").key(ROBOT)
    Counting(connect("motion"), health_key)
    assert answers_soon(viewer, health_key) == [b"real"]
    events = keys.ORCHESTRATOR_EVENTS.key(ROBOT)
    got = _received_after(viewer, lambda b: orchestrator.put(events, b), lambda b: None, events)
    assert b"real-2" in got
    frames = keys.camera_frames().key(ROBOT)
    assert b"real-2" in _received_after(viewer, lambda b: driver.put(frames, b), lambda b: None, frames)

    # Arm state: published after the viewer's subscription and after events it did receive: refused.
    arm_state = []
    with viewer.declare_subscriber(keys.ARM_STATE.key(ROBOT), lambda s: arm_state.append(s)):
        got = _received_after(viewer, lambda b: (driver.put(keys.ARM_STATE.key(ROBOT), b"state"),
                                                 orchestrator.put(events, b)), lambda b: None, events)
    assert b"real-2" in got and arm_state == []
    for key in (keys.VISION_SEGMENT.key(ROBOT), keys.ORCHESTRATOR_TASK.key(ROBOT), keys.MOTION_STOP.key(ROBOT)):
        Counting(connect(key.split("/")[2]), key)
        assert answers(viewer, key) == [], key
    token = connect("motion").liveliness().declare_token(keys.alive_key(ROBOT, "motion"))
    wait_for_token(orchestrator, keys.alive_key(ROBOT, "motion"), present=True, timeout_s=10)
    assert [r for r in viewer.liveliness().get(keys.alive_pattern(ROBOT), timeout=1.0) if r.ok is not None] == []
    token.undeclare()


def test_the_admin_space_is_closed_to_all_but_the_operator(connect, secure_router):
    zid = secure_router[1]
    assert answers_soon(connect("operator"), f"@/{zid}/router")
    for principal in ("viewer", "detect", "motion", "orchestrator", "sim"):
        assert answers(connect(principal), f"@/{zid}/**") == [], principal


def test_the_routers_link_over_mtls_and_carry_allowed_calls_only(pki, secure_router, connect):
    """The wheelchair router dials the GPU box's with its own certificate; a call crosses only if allowed."""
    with open_router(None, listen=["tls/127.0.0.1:0"], connect=[secure_router[0]],
                     credentials=Credentials(pki, "router-wheelchair"), access_control=ACL) as wheelchair:
        far = locators(wheelchair)[0]
        Counting(connect("motion"), keys.MOTION_EXECUTE.key(ROBOT))  # on the GPU box's router
        with zenoh.open(client_of(far, Credentials(pki, "orchestrator"))) as orchestrator, \
                zenoh.open(client_of(far, Credentials(pki, "viewer"))) as viewer:
            assert answers_soon(orchestrator, keys.MOTION_EXECUTE.key(ROBOT)) == [b"real"]
            assert answers(viewer, keys.MOTION_EXECUTE.key(ROBOT)) == []


def test_plain_links_are_announced_as_development_mode(router, caplog):
    with caplog.at_level("WARNING", logger="hitl.security"):
        assert warn_if_plain(client_of(router), "test")
    assert "PLAIN MODE" in caplog.text
    caplog.clear()
    assert not warn_if_plain(client_of("tls/localhost:7447"), "test") and caplog.text == ""
