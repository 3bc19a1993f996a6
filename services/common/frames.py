"""A frame crosses the wire once: rings of recent frames by id, and the resolver of by-id requests.

The camera driver keeps the frames it captured in a :class:`FrameRing` and answers
``camera/<cam>/frames`` from it. A request to vision or detect names each frame by itself or by
its id (``schemas.sensing.FrameOrId``); a :class:`FrameSource` turns that into frames: given frames
go into its own ring, ids come from the ring, and the ids it lacks are fetched from upstream in one
query and kept. The vision service fetches from the camera and serves ``vision/frames`` from its
ring; the detect service fetches from ``vision/frames``, on the same machine. So each frame leaves
the camera's machine at most once, and only when a service on the other machine needs it (see the
README, "The wire"). An id that no ring holds any more is answered ``not_found`` naming it.

Every frame a :class:`FrameSource` hands out is checked against :class:`FrameTrust`: it must come
from an expected source (the camera driver's principal) and be recent (its wall-clock capture
stamp); otherwise the request is refused with ``bad_request`` naming the frame and the reason. The
ACL (deploy/) decides who may serve frames at all; this check keeps a stale or foreign frame, given
inline or kept in a ring, out of a plan.
"""
from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Iterable, Sequence

from pydantic import BaseModel, ConfigDict, Field

from schemas import keys
from schemas.driver import FramesRequest, RGBDBurst
from schemas.errors import BadRequest, NotFound
from schemas.keys import QuerySpec
from schemas.sensing import RGBDFrame
from services.common.client import call

if TYPE_CHECKING:
    from services.common.service import Service


@dataclass(frozen=True)
class FrameRingSettings:
    """How many recent frames a ring keeps."""

    capacity: int = 16
    """[choice] Frames kept, oldest dropped first: a task uses a 5-frame burst and one frame of the
    second view (sec. 4.2, 8.3.1), so 16 hold two tasks' frames plus a margin for a retry; at 640x480
    a frame is 2.1 MB (colour + float32 depth), 34 MB in all."""

    def __post_init__(self) -> None:
        if not 1 <= self.capacity <= 1024:
            raise ValueError(f"capacity must be 1 to 1024 frames, got {self.capacity!r}")


class FrameTrust(BaseModel):
    """Which frames a consumer believes: their source and their age."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    sources: tuple[str, ...] = ("camera",)
    """Principals whose frames are accepted (RGBDFrame.source): the camera driver (the simulated
    world serves the camera under the same name)."""
    max_age_s: float = Field(300.0, gt=0, le=86400)
    """[choice] Oldest frame accepted (s since its capture stamp): a task holds view 0's burst through
    the scan, the refinement and the user's confirmation (up to 120 s, then the assisted control
    starts from the same frame), with room for a busy machine."""
    max_ahead_s: float = Field(2.0, ge=0, le=60)
    """[choice] A stamp this far in the future is refused: the machines' clocks agree (NTP) to well
    under a second, and a frame from the future is forged or its clock is wrong."""

    def problem(self, frame: RGBDFrame, now_s: float | None = None) -> str | None:
        """Why this frame is not to be believed, or None."""
        if frame.source not in self.sources:
            return f"frame {frame.frame_id!r} comes from {frame.source!r}, not from {' or '.join(self.sources)}"
        age = (time.time() if now_s is None else now_s) - frame.stamp_s
        if age > self.max_age_s:
            return f"frame {frame.frame_id!r} is {age:.1f} s old (at most {self.max_age_s:g} s)"
        if age < -self.max_ahead_s:
            return f"frame {frame.frame_id!r} is stamped {-age:.1f} s in the future (clock or forgery)"
        return None

    def check(self, frames: Iterable[RGBDFrame]) -> None:
        """BadRequest naming the first frame not to be believed."""
        for frame in frames:
            problem = self.problem(frame)
            if problem is not None:
                raise BadRequest(f"refused: {problem}", field="frames", frame_id=frame.frame_id, source=frame.source)


class FrameRing:
    """The last ``capacity`` frames by id. Thread-safe; counts the frames it answered by id."""

    def __init__(self, settings: FrameRingSettings = FrameRingSettings()) -> None:
        self.capacity = settings.capacity
        self._frames: OrderedDict[str, RGBDFrame] = OrderedDict()
        self._lock = threading.Lock()
        self.served = 0
        """Frames answered by id (what a request did not have to carry)."""

    def put(self, frames: Iterable[RGBDFrame]) -> None:
        with self._lock:
            for frame in frames:
                self._frames[frame.frame_id] = frame
                self._frames.move_to_end(frame.frame_id)
            while len(self._frames) > self.capacity:
                self._frames.popitem(last=False)

    def missing(self, frame_ids: Iterable[str]) -> list[str]:
        """The ids the ring lacks; those it holds become the newest (a fetch to follow keeps them)."""
        with self._lock:
            lacking = []
            for i in dict.fromkeys(frame_ids):
                if i in self._frames:
                    self._frames.move_to_end(i)
                else:
                    lacking.append(i)
            return lacking

    def get(self, frame_ids: Sequence[str]) -> list[RGBDFrame]:
        """The frames in the order asked, or :class:`NotFound` naming every id the ring lacks."""
        with self._lock:
            lost = [i for i in frame_ids if i not in self._frames]
            if lost:
                raise NotFound(f"unknown or expired frame id(s) {', '.join(map(repr, lost))}: the ring keeps the "
                               f"last {self.capacity} frames", frame_ids=lost)
            self.served += len(frame_ids)
            return [self._frames[i] for i in frame_ids]

    def answer(self, request: FramesRequest) -> RGBDBurst:
        """The handler of a ``.../frames`` query."""
        return RGBDBurst(frames=self.get(request.frame_ids))


#: Fetches frames by id from upstream (raises NotFound / Unavailable as the upstream answered).
Fetch = Callable[[list[str]], list[RGBDFrame]]


class FrameSource:
    """A ring filled by the requests' frames and, for ids it lacks, by ``fetch`` (None: only the ring)."""

    def __init__(self, ring: FrameRing, fetch: Fetch | None = None, trust: FrameTrust = FrameTrust()) -> None:
        self.ring = ring
        self._fetch = fetch
        self.trust = trust
        self._fetching = threading.Lock()  # two requests for one missing frame fetch it once
        self.fetched = 0
        """Frames fetched from upstream."""

    def resolve(self, items: Sequence[RGBDFrame | str]) -> list[RGBDFrame]:
        """Each item a frame or a frame id; the frames, in order, each checked against ``trust``."""
        given = [f for f in items if isinstance(f, RGBDFrame)]
        self.trust.check(given)            # before the ring: a refused frame is not kept either
        self.ring.put(given)
        wanted = [f for f in items if isinstance(f, str)]
        if not wanted:
            return list(items)
        if self._fetch is not None and self.ring.missing(wanted):
            with self._fetching:
                missing = self.ring.missing(wanted)
                if missing:
                    frames = self._fetch(missing)
                    self.fetched += len(frames)
                    self.ring.put(frames)
        by_id = dict(zip(wanted, self.ring.get(wanted)))
        self.trust.check(by_id.values())   # fetched from upstream, or kept: still from the source, still fresh
        return [by_id[f] if isinstance(f, str) else f for f in items]

    def answer(self, request: FramesRequest) -> RGBDBurst:
        """The handler of a ``.../frames`` query served from this source (fetching what it lacks)."""
        return RGBDBurst(frames=self.resolve(request.frame_ids))


def camera_of(frame_id: str) -> QuerySpec[FramesRequest, RGBDBurst]:
    """The ring that assigned an id: ``<camera>/...`` comes from ``camera/<camera>/frames``."""
    return keys.camera_frames_by_id(frame_id.split("/", 1)[0])


def fetch_over(service: "Service", upstream: Callable[[str], QuerySpec[FramesRequest, RGBDBurst]],
               timeout_s: float) -> Fetch:
    """A :data:`Fetch` that asks ``upstream(frame_id)`` over the service's session, one query per upstream."""
    def fetch(frame_ids: list[str]) -> list[RGBDFrame]:
        groups: dict[QuerySpec, list[str]] = {}
        for frame_id in frame_ids:
            groups.setdefault(upstream(frame_id), []).append(frame_id)
        found: dict[str, RGBDFrame] = {}
        for spec, group in groups.items():
            burst = call(service.session, spec.key(service.config.robot), FramesRequest(frame_ids=group), RGBDBurst,
                         timeout_s)
            found.update((f.frame_id, f) for f in burst.frames)
        return [found[i] for i in frame_ids if i in found]
    return fetch
