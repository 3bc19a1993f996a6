"""The service runtime over a real router: typed replies, typed errors, no silence."""
from __future__ import annotations

import time
from contextlib import contextmanager

import numpy as np
import pytest
import zenoh

from schemas import codec, keys
from schemas.errors import BadRequest, CallTimeout, ErrorCode, ErrorReply, RemoteError, Unavailable
from schemas.keys import QuerySpec
from schemas.sensing import PointCloud
from schemas.service import Health, HealthRequest
from services.common.client import call
from services.common.config import ServiceConfig, client_of
from services.common.service import Service
from services.common.shm import ShmPayloads, ShmSettings
from services.common.watch import ServiceWatch

ECHO = QuerySpec("testsvc", "echo", PointCloud, PointCloud, "returns the cloud it got")
FAIL = QuerySpec("testsvc", "fail", PointCloud, PointCloud, "raises inside the handler")
SLOW = QuerySpec("testsvc", "slow", PointCloud, PointCloud, "answers after 1.5 s")

#: A cloud of 16 MB of points.
BIG_POINTS = 16 * 1024 * 1024 // 12


def echo(cloud: PointCloud) -> PointCloud:
    if cloud.frame == "nowhere":
        raise BadRequest("frame 'nowhere' is not a frame", field="frame", value=cloud.frame)
    return cloud


def fail(cloud: PointCloud) -> PointCloud:
    raise RuntimeError("boom")


def slow(cloud: PointCloud) -> PointCloud:
    time.sleep(1.5)
    return cloud


@contextmanager
def running(svc: Service, session: zenoh.Session):
    """The service started and seen by ``session``: its token (declared last) has come through the
    router, so its queryables have too (a call right after start() found no queryable under load)."""
    with svc:
        watch = ServiceWatch(session, svc.config.robot)
        try:
            assert not watch.wait_for({svc.name}, 10.0), f"{svc.name} never came alive"
        finally:
            watch.close()
        yield svc


@pytest.fixture
def service(router: str, session: zenoh.Session):
    svc = Service("testsvc", ServiceConfig(max_payload_bytes=32 * 1024 * 1024), client_of(router))
    svc.query(ECHO, echo)
    svc.query(FAIL, fail)
    svc.query(SLOW, slow)
    with running(svc, session):
        yield svc


def cloud(n: int = 10, frame: str = "base") -> PointCloud:
    return PointCloud(frame=frame, points_m=np.arange(n * 3, dtype=np.float32).reshape(n, 3))


def raw_get(session: zenoh.Session, key: str, payload: bytes | None) -> list:
    return list(session.get(key, payload=payload, timeout=5.0))


def test_valid_request_gets_typed_reply(service, session):
    reply = call(session, ECHO.key("demo"), cloud(), PointCloud)
    assert np.array_equal(reply.points_m, cloud().points_m)


def test_garbage_gets_bad_request_and_service_keeps_serving(service, session):
    for garbage in (b"\xc1 not msgpack", codec.encode(HealthRequest()), b"\x93\x01\x02\x03"):
        replies = raw_get(session, ECHO.key("demo"), garbage)
        assert len(replies) == 1 and replies[0].err is not None
        error = codec.decode(replies[0].err.payload.to_bytes(), ErrorReply)
        assert error.code == ErrorCode.BAD_REQUEST and error.message
    assert call(session, ECHO.key("demo"), cloud(3), PointCloud).points_m.shape == (3, 3)


def test_wrong_schema_error_names_both(service, session):
    replies = raw_get(session, ECHO.key("demo"), codec.encode(HealthRequest()))
    error = codec.decode(replies[0].err.payload.to_bytes(), ErrorReply)
    assert "hitl.PointCloud" in error.message and "hitl.HealthRequest" in error.message


def test_handler_exception_gets_internal_and_next_request_succeeds(service, session):
    with pytest.raises(RemoteError) as err:
        call(session, FAIL.key("demo"), cloud(), PointCloud)
    assert err.value.code == ErrorCode.INTERNAL and "boom" in err.value.message
    assert call(session, ECHO.key("demo"), cloud(), PointCloud).frame == "base"


def test_handler_typed_error_keeps_code_and_detail(service, session):
    with pytest.raises(RemoteError) as err:
        call(session, ECHO.key("demo"), cloud(frame="nowhere"), PointCloud)
    assert err.value.code == ErrorCode.BAD_REQUEST
    assert err.value.detail == {"field": "frame", "value": "nowhere"}


def test_unserved_key_is_unavailable_at_once(service, session):
    start = time.monotonic()
    with pytest.raises(Unavailable):
        call(session, "hitl/demo/nobody/here", cloud(), PointCloud, timeout_s=10.0)
    assert time.monotonic() - start < 2.0  # "at once": well before the 10 s timeout


def test_slow_handler_times_out(service, session):
    with pytest.raises(CallTimeout):
        call(session, SLOW.key("demo"), cloud(), PointCloud, timeout_s=0.3)


def test_16_mb_array_round_trips(service, session):
    big = PointCloud(frame="base", points_m=np.random.default_rng(1).normal(size=(BIG_POINTS, 3)).astype(np.float32))
    reply = call(session, ECHO.key("demo"), big, PointCloud, timeout_s=20.0, max_bytes=32 * 1024 * 1024)
    assert reply.points_m.tobytes() == big.points_m.tobytes()


def test_oversize_request_gets_bad_request(router, session):
    svc = Service("testsvc", ServiceConfig(max_payload_bytes=1000), client_of(router))
    svc.query(ECHO, echo)
    with running(svc, session):
        with pytest.raises(RemoteError, match="exceeds the limit of 1000 bytes") as err:
            call(session, ECHO.key("demo"), cloud(200), PointCloud)
        assert err.value.code == ErrorCode.BAD_REQUEST
        assert call(session, ECHO.key("demo"), cloud(5), PointCloud).points_m.shape == (5, 3)


def test_health_answers_empty_payload(service, session):
    replies = raw_get(session, keys.health("testsvc").key("demo"), None)
    health = codec.decode(replies[0].ok.payload.to_bytes(), Health)
    assert health.service == "testsvc" and health.uptime_s >= 0
    assert ECHO.key("demo") in health.queries


def alive_tokens(session, key: str, expected: list[str], timeout_s: float = 5.0) -> list[str]:
    """The liveliness tokens on ``key``, polled until they are ``expected`` or the time is up: a token
    takes a moment to travel through the router: one get right after start() missed it under load."""
    deadline = time.monotonic() + timeout_s
    while True:
        got = [str(r.ok.key_expr) for r in session.liveliness().get(key, timeout=1.0)]
        if got == expected or time.monotonic() > deadline:
            return got
        time.sleep(0.05)


def test_liveliness_token_held_while_running_and_gone_after_close(router, session):
    key = keys.alive_key("demo", "testsvc")
    with Service("testsvc", ServiceConfig(), client_of(router)):
        assert alive_tokens(session, key, [key]) == [key]
    assert alive_tokens(session, key, []) == []


def test_robot_name_separates_key_spaces(router, session):
    svc = Service("testsvc", ServiceConfig(robot="arm2"), client_of(router))
    svc.query(ECHO, echo)
    with running(svc, session):
        assert call(session, ECHO.key("arm2"), cloud(), PointCloud).frame == "base"
        with pytest.raises(Unavailable):
            call(session, ECHO.key("demo"), cloud(), PointCloud)


def test_a_service_cannot_serve_another_services_key(router):
    svc = Service("refine", ServiceConfig(), client_of(router))
    with pytest.raises(ValueError, match="cannot serve testsvc/echo"):
        svc.query(ECHO, echo)


def test_large_replies_and_requests_come_from_shared_memory(router, session):
    """Over the threshold from the SHM provider, under it plain bytes; both arrive the same."""
    svc = Service("testsvc", ServiceConfig(shm={"threshold_bytes": 64 * 1024}), client_of(router))
    svc.query(ECHO, echo)
    payloads = ShmPayloads(ShmSettings(threshold_bytes=64 * 1024))
    with running(svc, session):
        small, large = cloud(10), cloud(100_000)            # 0.1 kB and 1.2 MB
        assert call(session, ECHO.key("demo"), small, PointCloud, shm=payloads).points_m.shape == (10, 3)
        assert (svc.shm.shm_payloads, payloads.shm_payloads) == (0, 0)
        got = call(session, ECHO.key("demo"), large, PointCloud, shm=payloads)
        np.testing.assert_array_equal(got.points_m, large.points_m)
        assert (svc.shm.shm_payloads, payloads.shm_payloads) == (1, 1)


def test_shared_memory_off_sends_bytes(router, session):
    off = Service("testsvc", ServiceConfig(shm={"enabled": False}), client_of(router))
    off.query(ECHO, echo)
    with running(off, session):
        payloads = ShmPayloads(ShmSettings(enabled=False))
        big = cloud(100_000)
        np.testing.assert_array_equal(call(session, ECHO.key("demo"), big, PointCloud, shm=payloads).points_m, big.points_m)
        assert (off.shm.shm_payloads, payloads.shm_payloads) == (0, 0)
    zconf = client_of(router)
    zconf.insert_json5("transport/shared_memory/enabled", "false")
    assert not Service("testsvc", ServiceConfig(), zconf).shm.active   # Zenoh's own switch counts too


def test_shared_memory_settings_are_checked():
    with pytest.raises(ValueError, match="threshold_bytes"):
        ShmSettings(threshold_bytes=-1)
    with pytest.raises(ValueError, match="shm"):
        ServiceConfig(shm={"pool_bytes": 10})


def test_error_replies_are_bounded_whatever_the_input(service, session):
    """A 20 MB bad schema name once came back twice over (issue 14): the reply stays a few KiB."""
    import msgpack
    bad = msgpack.packb({"schema": "x" * 20_000_000, "version": 1, "body": {}})
    replies = list(session.get(ECHO.key("demo"), payload=bad, timeout=30.0))
    assert len(replies) == 1 and replies[0].err is not None
    raw = replies[0].err.payload.to_bytes()
    assert len(raw) < 8192
    assert codec.decode(raw, ErrorReply).code == ErrorCode.BAD_REQUEST
    with pytest.raises(RemoteError) as err:  # a handler's own error with a huge detail is cut too
        call(session, ECHO.key("demo"), PointCloud(frame="nowhere", points_m=np.zeros((1, 3), np.float32)), PointCloud)
    assert err.value.code == ErrorCode.BAD_REQUEST


def test_a_query_whose_caller_gave_up_is_not_run(router, session):
    """The caller's deadline travels with the query (schemas/codec.py): one that arrives, or waits
    in the queue, past it is answered `timeout` and its handler never runs."""
    ran = []
    svc = Service("testsvc", ServiceConfig(), client_of(router))
    svc.query(ECHO, lambda c: ran.append(c) or c)
    with running(svc, session):
        late = codec.deadline_attachment(2.0, sent_unix_s=time.time() - 10.0)
        replies = list(session.get(ECHO.key("demo"), payload=codec.encode(cloud()), attachment=late, timeout=5.0))
        assert len(replies) == 1 and replies[0].err is not None
        assert codec.decode(replies[0].err.payload.to_bytes(), ErrorReply).code == ErrorCode.TIMEOUT
        assert not ran
        assert call(session, ECHO.key("demo"), cloud(), PointCloud).frame == "base" and len(ran) == 1


def test_an_exclusive_query_answers_busy_at_once_while_one_runs(router, session):
    import threading
    release = threading.Event()
    started = threading.Event()
    seen_deadline = []

    def hold(c: PointCloud) -> PointCloud:
        from services.common.service import query_deadline
        seen_deadline.append(query_deadline())
        started.set()
        release.wait(10)
        return c

    svc = Service("testsvc", ServiceConfig(), client_of(router))
    svc.query(SLOW, hold, exclusive=True)
    with running(svc, session):
        first: dict = {}
        worker = threading.Thread(target=lambda: first.update(reply=call(session, SLOW.key("demo"), cloud(), PointCloud, 8.0)))
        worker.start()
        assert started.wait(5)
        t0 = time.monotonic()
        with pytest.raises(RemoteError) as err:
            call(session, SLOW.key("demo"), cloud(), PointCloud, 8.0)
        assert err.value.code == ErrorCode.BUSY and time.monotonic() - t0 < 2.0  # at once, not after the first
        release.set()
        worker.join(10)
        assert first["reply"].frame == "base"
        assert seen_deadline[0] is not None and 0 < seen_deadline[0] - time.monotonic() < 8.0
        assert call(session, SLOW.key("demo"), cloud(), PointCloud, 8.0).frame == "base"  # free again at once
