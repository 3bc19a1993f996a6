"""Who is alive: a watch on the liveliness tokens of other services.

Tokens vanish at once when a process dies (its TCP link closes) and, for a host that loses power
or network, at Zenoh's lease timeout (DESIGN.md). A driver uses this to stop the arm when the
service commanding it is gone; the orchestrator to report a dead service within a second.
"""
from __future__ import annotations

import threading
from typing import Callable

import zenoh

from schemas import keys


#: How long after one service's token goes the news of others lost with it is waited for (s)
#: [choice: a lost link or router takes every token behind it at once, and their news arrives
#: within milliseconds]: the orchestrator and ``hitl pick`` tell a lost link from one death by it.
LOST_TOGETHER_S = 0.1

class ServiceWatch:
    """Tracks which services of one robot hold their tokens; calls ``on_lost(name)`` when a watched
    one disappears. Callbacks run on a Zenoh thread: keep them short."""

    def __init__(self, session: zenoh.Session, robot: str, watched: set[str] | None = None,
                 on_lost: Callable[[str], None] | None = None) -> None:
        self.watched = watched
        self._on_lost = on_lost
        self._alive: set[str] = set()
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._subscriber = session.liveliness().declare_subscriber(keys.alive_pattern(robot), self._on_sample,
                                                                   history=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        name = keys.service_of_alive_key(str(sample.key_expr))
        lost = False
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(name)
            else:
                lost = name in self._alive
                self._alive.discard(name)
            self._changed.notify_all()
        if lost and self._on_lost and (self.watched is None or name in self.watched):
            self._on_lost(name)

    def alive(self) -> set[str]:
        with self._lock:
            return set(self._alive)

    def wait_for(self, names: set[str], timeout_s: float) -> set[str]:
        """Block until every service in ``names`` is alive; returns those still missing."""
        with self._lock:
            self._changed.wait_for(lambda: names <= self._alive, timeout_s)
            return names - self._alive

    def close(self) -> None:
        self._subscriber.undeclare()
