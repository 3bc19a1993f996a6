"""The caller side: ``call(session, key, request, ReplyType, timeout_s)``.

Returns the typed reply, or raises:

* :class:`~schemas.errors.RemoteError` with the service's code, when it answered an error;
* :class:`~schemas.errors.Unavailable` at once, when nobody serves the key (Zenoh returns zero
  replies without waiting);
* :class:`~schemas.errors.CallTimeout`, when a server exists but no answer came in time;
* :class:`~schemas.errors.DecodeError`, when the reply itself does not decode.
"""
from __future__ import annotations

import time
from typing import TypeVar

import zenoh

from schemas import codec
from schemas.base import Message
from schemas.errors import CallTimeout, DecodeError, ErrorCode, ErrorReply, RemoteError, Unavailable
from schemas.keys import QuerySpec
from services.common import shm as shm_payloads
from services.common.zerror import zenoh_message

R = TypeVar("R", bound=Message)

DEFAULT_TIMEOUT_S = 5.0

#: What Zenoh itself puts in the error reply when a query times out.
_ZENOH_TIMEOUT_PAYLOAD = b"Timeout"


def call(session: zenoh.Session, key: str, request: Message, reply_type: type[R],
         timeout_s: float = DEFAULT_TIMEOUT_S, *, max_bytes: int = codec.DEFAULT_MAX_PAYLOAD_BYTES,
         shm: shm_payloads.ShmPayloads | None = None) -> R:
    """Send ``request`` to the queryable at ``key`` and return its typed reply. A large request comes
    from shared memory (``shm``, default: the process's :data:`services.common.shm.DEFAULT`)."""
    start = time.monotonic()
    shm = shm or shm_payloads.DEFAULT
    replies = session.get(key, payload=shm.payload(codec.encode(request)),
                          encoding=zenoh.Encoding(codec.encoding_label(type(request))), timeout=timeout_s,
                          attachment=codec.deadline_attachment(timeout_s))  # so a late query is not run
    for reply in replies:
        if reply.ok is not None:
            return codec.decode(reply.ok.payload.to_bytes(), reply_type, max_bytes=max_bytes)
        raise _error_from(reply.err.payload.to_bytes(), key, timeout_s)
    if time.monotonic() - start >= 0.9 * timeout_s:
        raise CallTimeout(f"no reply from {key} within {timeout_s:g} s", key=key, timeout_s=timeout_s)
    raise Unavailable(f"nobody serves {key}", key=key)


def call_spec(session: zenoh.Session, robot: str, spec: QuerySpec, request: Message,
              timeout_s: float = DEFAULT_TIMEOUT_S) -> Message:
    """``call`` with the key and reply type taken from a :class:`QuerySpec`."""
    if not isinstance(request, spec.request):
        raise TypeError(f"{spec.service}/{spec.name} takes {spec.request.__name__}, got {type(request).__name__}")
    return call(session, spec.key(robot), request, spec.reply, timeout_s)


def _error_from(payload: bytes, key: str, timeout_s: float) -> Exception:
    if payload == _ZENOH_TIMEOUT_PAYLOAD:
        return CallTimeout(f"no reply from {key} within {timeout_s:g} s", key=key, timeout_s=timeout_s)
    try:
        return RemoteError(codec.decode(payload, ErrorReply))
    except DecodeError:
        # An error from something that does not speak our schema (a foreign queryable, zenoh itself).
        text = zenoh_message(payload[:500].decode("utf-8", "replace"))
        return RemoteError(ErrorReply(code=ErrorCode.INTERNAL, message=f"untyped error from {key}: {text}",
                                      detail={"key": key}))
