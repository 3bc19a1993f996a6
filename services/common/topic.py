"""The listener side: ``TopicLog(session, keys.ARM_STATE, robot)`` keeps every sample of one topic.

Decoded, in arrival order, each with its arrival time on ``time.monotonic()``. Whoever needs a
sample waits for it (:meth:`TopicLog.wait_for`, :meth:`TopicLog.wait_until`), so nothing sleeps a
fixed time hoping the sample has come. For tests, benchmarks and the deploy harness: they watch
what the services publish as any client would.
"""
from __future__ import annotations

import threading
import time
from typing import Callable, Generic, TypeVar

import zenoh

from schemas import codec
from schemas.base import Message
from schemas.keys import TopicSpec

Msg = TypeVar("Msg", bound=Message)


class TopicLog(Generic[Msg]):
    """Every sample of ``spec`` published for ``robot`` since it was made."""

    def __init__(self, session: zenoh.Session, spec: TopicSpec[Msg], robot: str) -> None:
        self.spec = spec
        self.items: list[Msg] = []
        self.arrived_s: list[float] = []          # time.monotonic() at each item's arrival
        self._changed = threading.Condition()
        self._subscriber = session.declare_subscriber(spec.key(robot), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        item = codec.decode(sample.payload.to_bytes(), self.spec.message)
        with self._changed:
            self.items.append(item)
            self.arrived_s.append(time.monotonic())
            self._changed.notify_all()

    def first(self, test: Callable[[Msg], bool], after_s: float = float("-inf")) -> tuple[float, Msg] | None:
        """(arrival time, item) of the first item that arrived after ``after_s`` and passes ``test``."""
        with self._changed:
            return next(((at, item) for at, item in zip(self.arrived_s, self.items) if at > after_s and test(item)),
                        None)

    def wait_for(self, test: Callable[[Msg], bool], timeout_s: float, since: int = 0) -> Msg:
        """The first item from index ``since`` on that passes ``test``, waiting up to ``timeout_s``
        for it to arrive; :class:`TimeoutError` when none does."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            checked = since
            while True:
                for item in self.items[checked:]:
                    if test(item):
                        return item
                checked = max(checked, len(self.items))
                left = deadline - time.monotonic()
                if left <= 0:
                    last = self.items[-1] if self.items else None
                    raise TimeoutError(f"no matching {self.spec.name} sample within {timeout_s} s; last: {last}")
                self._changed.wait(left)

    def wait_until(self, test: Callable[[Msg], bool], timeout_s: float) -> Msg:
        """The latest item or a later one that passes ``test``: a state the publisher is in now."""
        with self._changed:
            latest = max(0, len(self.items) - 1)
        return self.wait_for(test, timeout_s, since=latest)

    def wait_count(self, count: int, timeout_s: float) -> None:
        """Until ``count`` items have arrived; :class:`TimeoutError` when they do not in time."""
        with self._changed:
            if not self._changed.wait_for(lambda: len(self.items) >= count, timeout_s):
                raise TimeoutError(f"fewer than {count} {self.spec.name} samples within {timeout_s} s")

    def close(self) -> None:
        self._subscriber.undeclare()

    def __enter__(self) -> TopicLog[Msg]:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
