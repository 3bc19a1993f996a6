"""The codec: messages to msgpack bytes and back.

Every payload is a msgpack map, the envelope::

    {"schema": "hitl.PointCloud", "version": 1, "body": {...the message's fields...}}

Arrays inside the body travel as ``{"dtype", "shape", "data"}`` maps (``schemas/arrays.py``).
Decoding checks, in this order, and raises :class:`DecodeError` with a clear message at the first
failure: payload size against the limit, msgpack syntax, the envelope's shape, the schema name,
the version, then every field (types, ranges, dtypes, shapes, finiteness).
"""
from __future__ import annotations

from typing import Any, TypeVar

import msgpack
from pydantic import ValidationError

from schemas.base import Message
from schemas.errors import DecodeError

M = TypeVar("M", bound=Message)

#: Default largest payload a decoder accepts (bytes). Services take theirs from config.
DEFAULT_MAX_PAYLOAD_BYTES = 64 * 1024 * 1024

#: The Zenoh encoding label every payload carries (the schema name and version are appended).
MEDIA_TYPE = "application/msgpack"


def encode(message: Message) -> bytes:
    """One message as envelope bytes."""
    body = message.model_dump(mode="python")
    return msgpack.packb({"schema": message.schema_name, "version": message.schema_version, "body": body},
                         use_bin_type=True)


def encoding_label(message_type: type[Message]) -> str:
    """The Zenoh encoding string, e.g. ``application/msgpack;hitl.PointCloud/1``."""
    return f"{MEDIA_TYPE};{message_type.schema_name}/{message_type.schema_version}"


def unpack_envelope(payload: bytes, max_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES) -> dict[str, Any]:
    """Size, syntax and envelope checks; returns the envelope map."""
    if len(payload) > max_bytes:
        raise DecodeError(f"payload of {len(payload)} bytes exceeds the limit of {max_bytes} bytes",
                          size_bytes=len(payload), max_bytes=max_bytes)
    if not payload:
        raise DecodeError("empty payload; expected a msgpack envelope {schema, version, body}")
    try:
        envelope = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except msgpack.ExtraData:
        raise DecodeError("payload has trailing bytes after the msgpack envelope") from None
    except (ValueError, msgpack.UnpackException, TypeError) as exc:
        raise DecodeError(f"payload is not valid msgpack: {exc}") from None
    if not isinstance(envelope, dict) or set(envelope) != {"schema", "version", "body"}:
        got = sorted(map(str, envelope)) if isinstance(envelope, dict) else type(envelope).__name__
        raise DecodeError("payload must be a map with exactly the keys schema, version, body", got=got)
    if not isinstance(envelope["body"], dict):
        raise DecodeError("envelope body must be a map of the message's fields", got=type(envelope["body"]).__name__)
    return envelope


def decode(payload: bytes | bytearray | memoryview, message_type: type[M], *,
           max_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES) -> M:
    """Envelope bytes to a validated message of ``message_type``, or :class:`DecodeError`."""
    envelope = unpack_envelope(bytes(payload), max_bytes)
    if envelope["schema"] != message_type.schema_name:
        raise DecodeError(f"expected schema {message_type.schema_name!r}, got {envelope['schema']!r}",
                          expected=message_type.schema_name, got=envelope["schema"])
    if envelope["version"] != message_type.schema_version:
        raise DecodeError(f"schema {message_type.schema_name!r}: expected version {message_type.schema_version}, "
                          f"got {envelope['version']!r}", expected=message_type.schema_version, got=envelope["version"])
    return validate_body(envelope["body"], message_type)


def validate_body(body: dict[str, Any], message_type: type[M]) -> M:
    """Field validation with pydantic, its errors turned into one readable :class:`DecodeError`."""
    try:
        return message_type.model_validate(body)
    except ValidationError as exc:
        raise DecodeError(f"invalid {message_type.schema_name}: {_summary(exc)}", errors=_errors(exc)) from None


def _summary(exc: ValidationError) -> str:
    parts = [f"{'.'.join(map(str, e['loc'])) or '(body)'}: {e['msg']}" for e in exc.errors()[:5]]
    more = exc.error_count() - len(parts)
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


def _errors(exc: ValidationError) -> list[dict[str, Any]]:
    return [{"field": ".".join(map(str, e["loc"])), "message": e["msg"], "type": e["type"]} for e in exc.errors()[:20]]
