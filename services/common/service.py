"""The service runtime: what every service process is made of.

A service is a name, a typed config and a set of handlers. :class:`Service` opens the Zenoh
session, holds the liveliness token ``hitl/<robot>/<service>/alive``, answers its health query,
declares one queryable per :class:`~schemas.keys.QuerySpec` and one publisher per
:class:`~schemas.keys.TopicSpec`, and closes all of it cleanly on SIGTERM or SIGINT.

Queries are taken from a FIFO channel by one worker thread per queryable, so a slow handler never
blocks Zenoh's own threads (DESIGN.md pitfalls). Every query is answered: with the typed reply, or
with an encoded :class:`~schemas.errors.ErrorReply` through ``reply_err`` (bad_request for input
that does not decode, the handler's own :class:`~schemas.errors.HitlError` code, internal for any
other exception). Each query logs one line with its outcome and duration.

A query carries its caller's deadline (``schemas/codec.py``, ``deadline_attachment``): one whose
caller has already given up is answered ``timeout`` and not run, and a handler can read the
deadline of the query it serves (:func:`query_deadline`) to stop when nobody waits any more. A
query registered ``exclusive`` runs one at a time, and a second one is answered ``busy`` at once
instead of waiting in the queue (a task, an arm motion).
"""
from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
import traceback
from collections import Counter
from typing import Any, Callable, Generic

import zenoh

from schemas import codec, keys
from schemas.base import Message
from schemas.errors import ErrorCode, ErrorReply, HitlError, bounded
from schemas.keys import QuerySpec, Req, Rep, TopicSpec, Msg
from schemas.service import Health, HealthRequest
from services import __version__
from services.common.config import ServiceConfig
from services.common.shm import ShmPayloads, zenoh_shm_enabled
from services.common.zerror import zenoh_message

Handler = Callable[[Any], Message]

_local = threading.local()


def query_deadline() -> float | None:
    """The ``time.monotonic()`` at which the caller of the query this thread is handling stops
    waiting, or None (no query, or one without a deadline)."""
    return getattr(_local, "deadline", None)


#: How long ``close()`` waits for a worker to finish the query it is handling (s).
WORKER_JOIN_TIMEOUT_S = 5.0


class Publisher(Generic[Msg]):
    """A typed publisher: ``put(message)`` encodes and publishes on the spec's key."""

    def __init__(self, spec: TopicSpec[Msg], key: str, shm: ShmPayloads) -> None:
        self.spec = spec
        self.key = key
        self._shm = shm
        self._encoding = zenoh.Encoding(codec.encoding_label(spec.message))
        self._publisher: zenoh.Publisher | None = None

    def _declare(self, session: zenoh.Session) -> None:
        if self.spec.control:
            # Zenoh's real-time queue goes ahead of frames and bursts on the same links (measured: a
            # 30-frame burst held the arm state up to 0.5 s at the default priority); a stale state
            # is worth less than the next one, so a congested link drops it.
            self._publisher = session.declare_publisher(self.key, encoding=self._encoding, priority=zenoh.Priority.REAL_TIME,
                                                        congestion_control=zenoh.CongestionControl.DROP, express=True)
            return
        # BLOCK: the default drops large puts under load, and a lost frame matters here.
        self._publisher = session.declare_publisher(self.key, encoding=self._encoding,
                                                    congestion_control=zenoh.CongestionControl.BLOCK, express=True)

    def put(self, message: Msg) -> None:
        if not isinstance(message, self.spec.message):
            raise TypeError(f"{self.key} publishes {self.spec.message.__name__}, got {type(message).__name__}")
        if self._publisher is None:
            raise RuntimeError(f"publisher {self.key} used before the service started")
        self._publisher.put(self._shm.payload(codec.encode(message)))

    def _undeclare(self) -> None:
        if self._publisher is not None:
            self._publisher.undeclare()
            self._publisher = None


#: How long a starting service looks for another holder of its token (the router answers at once).
TOKEN_CHECK_TIMEOUT_S = 1.0


class Service:
    """One service process. Register handlers, then ``run()`` (or ``start()`` / ``close()``)."""

    def __init__(self, name: str, config: ServiceConfig, zenoh_config: zenoh.Config, *,
                 version: str = __version__) -> None:
        self.name = keys.check_chunk(name, "service name")
        self.config = config
        self.version = version
        self.log = logging.getLogger(f"hitl.{name}")
        self._zenoh_config = zenoh_config
        self.shm = ShmPayloads(config.shm, zenoh_shm_enabled(zenoh_config))
        """Where large replies and publications are allocated (shared memory, or plain bytes)."""
        self._handlers: list[tuple[QuerySpec, Handler]] = []
        self._exclusive: set[str] = set()
        self._runners: list[threading.Thread] = []
        self._runners_lock = threading.Lock()
        self._publishers: list[Publisher] = []
        self._session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._workers: list[threading.Thread] = []
        self._stop = threading.Event()
        self._after_start: list[Callable[[Service], None]] = []
        self._before_close: list[Callable[[Service], None]] = []
        self._started_at_s = time.time()
        self.bytes_in: Counter[str] = Counter()
        self.bytes_out: Counter[str] = Counter()
        """Request and reply bytes of the queries answered, by key (what crossed to and from here)."""
        self.query(keys.health(self.name), self._health)

    # -- building ---------------------------------------------------------------------------
    def query(self, spec: QuerySpec[Req, Rep], handler: Callable[[Req], Rep], *, exclusive: bool = False) -> None:
        """Answer ``spec`` with ``handler(request) -> reply``. Raise a HitlError for a typed error.
        ``exclusive``: one at a time; while one runs, another is answered ``busy`` at once."""
        if spec.service != self.name:
            raise ValueError(f"service {self.name!r} cannot serve {spec.service}/{spec.name}")
        if self._session is not None:
            raise RuntimeError("register queries before start()")
        self._handlers.append((spec, handler))
        if exclusive:
            self._exclusive.add(spec.name)

    def publisher(self, spec: TopicSpec[Msg]) -> Publisher[Msg]:
        """A typed publisher on ``spec``; usable once the service has started."""
        if spec.service != self.name:
            raise ValueError(f"service {self.name!r} cannot publish {spec.service}/{spec.name}")
        pub = Publisher(spec, spec.key(self.config.robot), self.shm)
        self._publishers.append(pub)
        if self._session is not None:
            pub._declare(self._session)
        return pub

    def after_start(self, callback: Callable[["Service"], None]) -> None:
        """Call ``callback(service)`` once the session is open (to subscribe, start threads, ...)."""
        self._after_start.append(callback)

    def before_close(self, callback: Callable[["Service"], None]) -> None:
        """Call ``callback(service)`` when the service closes, while its session is still open."""
        self._before_close.append(callback)

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError("the service has not started")
        return self._session

    # -- life -------------------------------------------------------------------------------
    def start(self) -> "Service":
        self.log.info("%s opening its zenoh session (connect: %s)", self.name,
                      self._zenoh_config.get_json("connect/endpoints"))
        self._session = zenoh.open(self._zenoh_config)
        for spec, handler in self._handlers:
            key = spec.key(self.config.robot)
            queryable = self._session.declare_queryable(key, zenoh.handlers.FifoChannel(self.config.queue_depth))
            self._declared.append(queryable)
            worker = threading.Thread(target=self._serve, args=(spec, key, handler, queryable),
                                      name=f"{self.name}:{spec.name}", daemon=True)
            worker.start()
            self._workers.append(worker)
        for pub in self._publishers:
            pub._declare(self._session)
        for callback in self._after_start:
            callback(self)
        # The token comes last: "alive" means every query of the service is being served.
        token = keys.alive_key(self.config.robot, self.name)
        if any(r.ok is not None for r in self._session.liveliness().get(token, timeout=TOKEN_CHECK_TIMEOUT_S)):
            # Zenoh merges equal tokens: while a second holder lives, the first one's death goes unseen.
            # The routers' ACL refuses other principals; a second process of this principal is logged.
            self.log.error("%s: the token %s is already held by another process: its death will be masked "
                           "while this one lives; stop one of them", self.name, token)
        self._declared.append(self._session.liveliness().declare_token(token))
        self.log.info("%s %s up: robot %s, %d queries, %d publications", self.name, self.version,
                      self.config.robot, len(self._handlers), len(self._publishers))
        return self

    def run(self) -> None:
        """Start, serve until SIGTERM or SIGINT, then close. For ``__main__`` of a service."""
        run_until_signal([self], self._stop)

    def stop(self) -> None:
        """Ask ``run()`` to return."""
        self._stop.set()

    def close(self) -> None:
        """Undeclare everything and close the session; safe to call twice."""
        self._stop.set()
        if self._session is None:
            return
        for callback in self._before_close:
            callback(self)
        for pub in self._publishers:
            pub._undeclare()
        for entity in reversed(self._declared):
            entity.undeclare()  # closes each queryable's channel, which ends its worker
        self._declared.clear()
        with self._runners_lock:
            runners = list(self._runners)
        for worker in self._workers + runners:
            worker.join(WORKER_JOIN_TIMEOUT_S)
        self._workers.clear()
        self._runners.clear()
        self._session.close()
        self._session = None
        self.log.info("%s closed", self.name)

    def __enter__(self) -> "Service":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- serving ----------------------------------------------------------------------------
    def _serve(self, spec: QuerySpec, key: str, handler: Handler, queryable: zenoh.Queryable) -> None:
        exclusive = threading.Lock() if spec.name in self._exclusive else None
        since = [0.0]
        for query in queryable:  # ends when the queryable is undeclared
            start = time.perf_counter()
            remaining = codec.remaining_s(query.attachment.to_bytes() if query.attachment is not None else None)
            deadline = None if remaining is None else time.monotonic() + remaining
            if remaining is not None and remaining <= 0:
                with query:  # its caller has given up: running it now would act for nobody
                    self._reply_error(query, key, ErrorReply(
                        code=ErrorCode.TIMEOUT, message=f"not run: its caller stopped waiting {-remaining:.3f} s ago",
                        detail={"service": self.name, "key": key}), start)
                continue
            if exclusive is None:
                with query:  # a query not dropped keeps its caller waiting until the timeout
                    self._answer(spec, key, handler, query, deadline)
                continue
            if not exclusive.acquire(blocking=False):
                with query:
                    self._reply_error(query, key, ErrorReply(
                        code=ErrorCode.BUSY, message=f"{self.name} is busy with another {spec.name} request "
                                                     f"(for {time.monotonic() - since[0]:.1f} s); try again when it ends",
                        detail={"service": self.name, "key": key}), start)
                continue
            since[0] = time.monotonic()
            runner = threading.Thread(target=self._run_exclusive, args=(spec, key, handler, query, deadline, exclusive),
                                      name=f"{self.name}:{spec.name}:run", daemon=True)
            with self._runners_lock:
                self._runners = [r for r in self._runners if r.is_alive()] + [runner]
            runner.start()

    def _run_exclusive(self, spec: QuerySpec, key: str, handler: Handler, query: zenoh.Query, deadline: float | None,
                       lock: threading.Lock) -> None:
        with query:
            # Free before the reply goes: a caller that sends its next request on the reply is not busy.
            self._answer(spec, key, handler, query, deadline, done=lock.release)

    def _answer(self, spec: QuerySpec, key: str, handler: Handler, query: zenoh.Query, deadline: float | None = None,
                done: Callable[[], None] = lambda: None) -> None:
        start = time.perf_counter()
        try:
            _local.deadline = deadline
            try:
                request = self._decode_request(spec, query)
                reply = handler(request)
                if not isinstance(reply, spec.reply):
                    raise TypeError(f"handler of {spec.name} returned {type(reply).__name__}, not {spec.reply.__name__}")
                payload = codec.encode(reply)
            finally:
                _local.deadline = None
                done()
        except HitlError as exc:
            self._reply_error(query, key, exc.to_reply(), start)
            return
        except Exception as exc:  # a bug in a handler must not silence the service: answer `internal`
            self.log.error("%s: handler failed\n%s", key, zenoh_message(traceback.format_exc()))
            error = ErrorReply(code=ErrorCode.INTERNAL, message=f"{type(exc).__name__}: {zenoh_message(exc)}",
                               detail={"service": self.name, "key": key})
            self._reply_error(query, key, error, start)
            return
        query.reply(key, self.shm.payload(payload), encoding=zenoh.Encoding(codec.encoding_label(spec.reply)))
        self.bytes_in[key] += _payload_size(query)
        self.bytes_out[key] += len(payload)
        self.log.info("%s ok %.2f ms (%d B in, %d B out)", key, _ms_since(start), _payload_size(query), len(payload))

    def _decode_request(self, spec: QuerySpec, query: zenoh.Query) -> Message:
        raw = query.payload.to_bytes() if query.payload is not None else b""
        if not raw:
            # An empty payload means "all defaults", so `z_get hitl/demo/refine/health` just works.
            return codec.validate_body({}, spec.request)
        return codec.decode(raw, spec.request, max_bytes=self.config.max_payload_bytes)

    def _reply_error(self, query: zenoh.Query, key: str, error: ErrorReply, start: float) -> None:
        error = bounded(error)  # never echo a huge input back (schemas/errors.py)
        query.reply_err(codec.encode(error), encoding=zenoh.Encoding(codec.encoding_label(ErrorReply)))
        level = logging.WARNING if error.code != ErrorCode.INTERNAL else logging.ERROR
        self.log.log(level, "%s %s %.2f ms: %s", key, error.code.value, _ms_since(start), error.message)

    def _health(self, _: HealthRequest) -> Health:
        now = time.time()
        return Health(service=self.name, version=self.version, machine=socket.gethostname(), pid=os.getpid(),
                      started_at_s=self._started_at_s, uptime_s=now - self._started_at_s,
                      queries=[spec.key(self.config.robot) for spec, _ in self._handlers],
                      publications=[pub.key for pub in self._publishers])


def run_until_signal(services: list[Service], stop: threading.Event | None = None) -> None:
    """Start every service, serve until SIGTERM or SIGINT (or ``stop``), then close them all.

    One process may hold several services: the simulated world is the ``camera``, the ``arm`` and
    the ``sim`` service at once, as a real robot would have a camera driver and an arm driver.
    """
    stop = stop_on_signals(stop)  # before start: a signal right after the token appears must not kill
    try:
        for service in services:
            service.start()
        stop.wait()
    finally:
        for service in reversed(services):
            service.close()


def stop_on_signals(stop: threading.Event | None = None) -> threading.Event:
    """An event that SIGTERM and SIGINT set (instead of killing the process). Main thread only."""
    stop = stop or threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def _ms_since(start: float) -> float:
    return (time.perf_counter() - start) * 1e3


def _payload_size(query: zenoh.Query) -> int:
    return len(query.payload) if query.payload is not None else 0


def setup_logging(level: str = "info") -> None:
    """One line per event: time, logger, level, message."""
    logging.basicConfig(level=level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
