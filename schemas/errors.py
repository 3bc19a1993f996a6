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
        return ErrorReply(code=self.code, message=self.message, detail=_plain(self.detail))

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


def _plain(value: Any) -> Any:
    """Detail values as msgpack-safe plain data (numbers, strings, lists, maps)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)
