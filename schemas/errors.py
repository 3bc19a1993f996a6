"""The typed error: what every failed query answers, and the exceptions that carry it in Python.

A service answers a failed query with ``query.reply_err(...)`` whose payload is an encoded
:class:`ErrorReply`, never with silence. On the caller side ``call()`` raises :class:`RemoteError`
(the service said no, with a code), :class:`Unavailable` (nobody serves the key: zero replies at
once) or :class:`CallTimeout` (somebody may serve it, but no answer came in time).
"""
from __future__ import annotations

from enum import StrEnum
from typing import Any

from pydantic import Field

from schemas.base import Message


class ErrorCode(StrEnum):
    BAD_REQUEST = "bad_request"      # the request did not decode or did not validate; fix it and retry
    NOT_FOUND = "not_found"          # a named thing (object, scene, mesh) does not exist
    UNAVAILABLE = "unavailable"      # nobody serves this key, or a service it needs is down
    TIMEOUT = "timeout"              # no answer in time
    BUSY = "busy"                    # the service is doing something that excludes this request
    STOPPED = "stopped"              # the request was cut short by a stop
    UNSAFE = "unsafe"                # refused because it would break a safety limit
    INTERNAL = "internal"            # a bug or unexpected failure in the service; it keeps serving


class ErrorReply(Message):
    schema_name = "hitl.ErrorReply"
    schema_version = 1

    code: ErrorCode = Field(strict=False)
    """What kind of failure; a client branches on this."""
    message: str
    """One human-readable sentence."""
    detail: dict[str, Any] = Field(default_factory=dict)
    """Machine-readable context: the bad field and value, the key, the service."""


class HitlError(Exception):
    """Base of every typed error in the project. ``code`` says what kind it is."""

    code: ErrorCode = ErrorCode.INTERNAL

    def __init__(self, message: str, **detail: Any) -> None:
        super().__init__(message)
        self.message = message
        self.detail = detail

    def to_reply(self) -> ErrorReply:
        return bounded(ErrorReply(code=self.code, message=self.message, detail=_plain(self.detail)))

    def __str__(self) -> str:
        return f"{self.code.value}: {self.message}" + (f" {self.detail}" if self.detail else "")


class BadRequest(HitlError):
    """Raised by a handler (or the codec) for input it refuses; answered as ``bad_request``."""

    code = ErrorCode.BAD_REQUEST


class DecodeError(BadRequest):
    """A payload that is not a valid encoding of the expected message."""


class NotFound(HitlError):
    code = ErrorCode.NOT_FOUND


class Busy(HitlError):
    code = ErrorCode.BUSY


class Unsafe(HitlError):
    code = ErrorCode.UNSAFE


class Stopped(HitlError):
    code = ErrorCode.STOPPED


class Unavailable(HitlError):
    code = ErrorCode.UNAVAILABLE


class CallTimeout(HitlError):
    code = ErrorCode.TIMEOUT


class RemoteError(HitlError):
    """The service answered with a typed error; ``code`` is the code it sent."""

    def __init__(self, reply: ErrorReply) -> None:
        super().__init__(reply.message, **reply.detail)
        self.code = reply.code
        self.reply = reply


#: Longest message of an error reply (characters), and longest string, list or map inside its detail.
#: [choice] an error tells what was wrong, never echoes the input whole: a 60 MB bad schema name
#: must not come back as a 60 MB (or 120 MB) reply. The longest bounded reply is a few KiB.
MAX_ERROR_MESSAGE_CHARS = 1000
MAX_DETAIL_STRING_CHARS = 200
MAX_DETAIL_ITEMS = 20


def clip(text: str, limit: int = MAX_DETAIL_STRING_CHARS) -> str:
    """``text`` cut to ``limit`` characters, saying how much was cut."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text) - limit} more characters)"


def clipped_repr(value: Any, limit: int = MAX_DETAIL_STRING_CHARS) -> str:
    """``repr(value)`` for an error message, at most about ``limit`` characters (without building the
    repr of a huge value first)."""
    if isinstance(value, (str, bytes, bytearray)) and len(value) > limit:
        return f"{value[:limit]!r}... ({len(value) - limit} more)"
    if isinstance(value, (list, tuple, dict)) and len(value) > MAX_DETAIL_ITEMS:
        return f"<{type(value).__name__} of {len(value)} items>"
    return clip(repr(value), limit)


def bounded(reply: ErrorReply) -> ErrorReply:
    """The same error with its message and detail cut to the limits above."""
    detail = _bounded_detail(reply.detail)
    message = clip(reply.message, MAX_ERROR_MESSAGE_CHARS)
    if message is reply.message and detail == reply.detail:
        return reply
    return ErrorReply(code=reply.code, message=message, detail=detail)


def _bounded_detail(value: Any, depth: int = 0) -> Any:
    if depth > 4:
        return "..."
    if isinstance(value, str):
        return clip(value)
    if isinstance(value, (bytes, bytearray, memoryview)):
        return clipped_repr(bytes(value[:MAX_DETAIL_STRING_CHARS + 1]))
    if isinstance(value, dict):
        items = list(value.items())
        out = {clip(str(k), 64): _bounded_detail(v, depth + 1) for k, v in items[:MAX_DETAIL_ITEMS]}
        if len(items) > MAX_DETAIL_ITEMS:
            out["..."] = f"{len(items) - MAX_DETAIL_ITEMS} more"
        return out
    if isinstance(value, (list, tuple)):
        out = [_bounded_detail(v, depth + 1) for v in value[:MAX_DETAIL_ITEMS]]
        if len(value) > MAX_DETAIL_ITEMS:
            out.append(f"... {len(value) - MAX_DETAIL_ITEMS} more")
        return out
    return value


def _plain(value: Any) -> Any:
    """Detail values as msgpack-safe plain data (numbers, strings, lists, maps)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return clipped_repr(value)
