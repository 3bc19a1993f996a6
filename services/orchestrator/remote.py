"""How the workflow calls the other services: typed calls that end early when the service dies
or the task is cancelled.

A plain ``call()`` to a service that dies mid-request waits out its whole timeout (tens of seconds
for a segmentation). Here every call runs on a helper thread while the caller waits on three
things: the reply, the liveliness of the service it called (``ServiceWatch``), and the task's
cancel event. So a dead service is reported within the liveliness latency (well under a second
on a LAN), and a cancel at once. Services whose tokens go together (every service of the other
machine, when the link to it is lost) are reported as that, not as the death of the first one.
"""
from __future__ import annotations

import threading
import time
from concurrent.futures import Future
from typing import Callable, TypeVar

import zenoh

from schemas.base import Message
from schemas.errors import Stopped, Unavailable
from schemas.keys import QuerySpec
from services.common.client import call
from services.common.watch import LOST_TOGETHER_S, ServiceWatch

R = TypeVar("R", bound=Message)


class Remote:
    def __init__(self, session: zenoh.Session, robot: str) -> None:
        self.session = session
        self.robot = robot
        self._lost: dict[str, threading.Event] = {}
        self._lost_at: dict[str, float] = {}
        self._listeners: list[Callable[[str], None]] = []
        self._lock = threading.Lock()
        self.watch = ServiceWatch(session, robot, None, self._on_lost)

    def on_lost(self, listener: Callable[[str], None]) -> None:
        """Also call ``listener(name)`` whenever a service disappears (on a Zenoh thread)."""
        self._listeners.append(listener)

    def _on_lost(self, name: str) -> None:
        with self._lock:
            self._lost_at[name] = time.monotonic()
            event = self._lost.get(name)
        if event is not None:
            event.set()
        for listener in self._listeners:
            listener(name)

    def loss(self, name: str, during: str) -> Unavailable:
        """What to report of ``name``'s lost token: its death or, when other services' tokens went
        with it, the link to their machine (or the machine) down. Waits ``LOST_TOGETHER_S`` for the
        others' news: not on a Zenoh thread."""
        time.sleep(LOST_TOGETHER_S)
        with self._lock:
            at = self._lost_at.get(name, time.monotonic())
            together = [n for n, t in self._lost_at.items() if n != name and abs(t - at) <= LOST_TOGETHER_S]
        if not together:
            return Unavailable(f"the {name} service died during {during}", service=name)
        names = sorted([name, *together])
        return Unavailable(f"the {', '.join(names[:-1])} and {names[-1]} services were lost at once during {during}: "
                           f"the link to their machine is down (or the machine is)", service=name, lost=names,
                           cause="link_lost")

    def call(self, spec: QuerySpec, request: Message, timeout_s: float, cancel: threading.Event) -> Message:
        """``call()`` of ``spec``, ended early by the death of its service or by ``cancel``."""
        if spec.service not in self.watch.alive():
            raise Unavailable(f"the {spec.service} service is not running", service=spec.service)
        lost = threading.Event()
        with self._lock:
            self._lost[spec.service] = lost
        future: Future = Future()

        def run() -> None:
            try:
                future.set_result(call(self.session, spec.key(self.robot), request, spec.reply, timeout_s))
            except BaseException as exc:  # handed to the waiting caller below
                future.set_exception(exc)

        threading.Thread(target=run, name=f"call:{spec.service}/{spec.name}", daemon=True).start()
        while not future.done():
            if lost.wait(0.02):
                raise self.loss(spec.service, spec.name)
            if cancel.is_set():
                raise Stopped(f"cancelled during {spec.service}/{spec.name}")
        return future.result()

    def close(self) -> None:
        self.watch.close()
