"""The codec: messages to msgpack bytes and back.

Every payload is a msgpack map, the envelope::

    {"schema": "hitl.PointCloud", "version": 1, "body": {...the message's fields...}}

Arrays inside the body travel as ``{"dtype", "shape", "data"}`` maps (``schemas/arrays.py``).
Decoding checks, in this order, and raises :class:`DecodeError` with a clear message at the first
failure: payload size against the limit, msgpack syntax, the envelope's shape, the schema name,
the version, then every field (types, ranges, dtypes, shapes, finiteness).
"""
from __future__ import annotations

import math
import os
import struct
import time
from typing import Any, TypeVar

import msgpack
from pydantic import ValidationError

from schemas.base import Message
from schemas.errors import DecodeError, clip, clipped_repr

M = TypeVar("M", bound=Message)

#: Default largest payload a decoder accepts (bytes). Services take theirs from config.
DEFAULT_MAX_PAYLOAD_BYTES = 64 * 1024 * 1024

#: The Zenoh encoding label every payload carries (the schema name and version are appended).
MEDIA_TYPE = "application/msgpack"


#: Binary fields at least this long are packed as msgpack bin 32 (as msgpack itself does from 64 KiB)
#: and spliced in by :func:`_parts` rather than copied through the packer.
_SPLICE_MIN_BYTES = 1 << 16
_BIN32 = struct.Struct(">BI")


def encode(message: Message) -> bytes:
    """One message as envelope bytes."""
    return b"".join(_parts(message))


def _parts(message: Message) -> list[bytes | memoryview]:
    """The envelope bytes in parts, large arrays as views of their own memory: joined they equal
    ``msgpack.packb`` of the envelope byte for byte, but a 4 MB array is copied once (by the join)
    instead of through the packer's growing buffer and then into its bytes (0.4 against 0.6 ms)."""
    large: list[memoryview] = []
    token = os.urandom(12)

    def swap(value: Any) -> Any:  # each large buffer becomes a 16-byte placeholder naming it
        if isinstance(value, dict):
            return {k: swap(v) for k, v in value.items()}
        if isinstance(value, list):
            return [swap(v) for v in value]
        if isinstance(value, memoryview) and value.nbytes >= _SPLICE_MIN_BYTES:
            large.append(value)
            return token + (len(large) - 1).to_bytes(4, "little")
        return value

    body = swap(message.model_dump(mode="python"))
    skeleton = msgpack.packb({"schema": message.schema_name, "version": message.schema_version, "body": body},
                             use_bin_type=True)
    parts: list[bytes | memoryview] = []
    start = 0
    for i, data in enumerate(large):
        at = skeleton.index(b"\xc4\x10" + token + i.to_bytes(4, "little"), start)  # bin 8 of 16 bytes
        parts += [skeleton[start:at], _BIN32.pack(0xC6, data.nbytes), data]
        start = at + 18
    parts.append(skeleton[start:])
    return parts


#: The attachment of a query (a msgpack map) says when the caller stops waiting for its answer:
#: ``{"sent_unix_s": wall clock at sending, "timeout_s": how long it waits}``. A service does not
#: start a query whose caller has given up, and a long task stops when its caller's time is up.
#: Wall clock, because the queue a query waited in is invisible to the service; the two machines'
#: clocks must agree (NTP) to well within the shortest timeout.
def deadline_attachment(timeout_s: float, sent_unix_s: float | None = None) -> bytes:
    return msgpack.packb({"sent_unix_s": time.time() if sent_unix_s is None else sent_unix_s,
                          "timeout_s": float(timeout_s)})


def remaining_s(attachment: bytes | None, now_unix_s: float | None = None) -> float | None:
    """Seconds the caller of a query still waits (<= 0: it has given up), or None where the query
    carries no (readable) deadline. A sending time ahead of this clock counts as "just sent"."""
    if not attachment or len(attachment) > 256:
        return None
    try:
        fields = msgpack.unpackb(attachment, raw=False, strict_map_key=True)
    except (ValueError, msgpack.UnpackException, TypeError):
        return None
    if not isinstance(fields, dict):
        return None
    sent, timeout = fields.get("sent_unix_s"), fields.get("timeout_s")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in (sent, timeout)):
        return None
    now = time.time() if now_unix_s is None else now_unix_s
    return float(timeout) - max(0.0, now - float(sent))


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
        envelope = msgpack.unpackb(payload, raw=False, strict_map_key=True, object_pairs_hook=_map_without_duplicates)
    except msgpack.ExtraData:
        raise DecodeError("payload has trailing bytes after the msgpack envelope") from None
    except _DuplicateKey as exc:
        raise DecodeError(f"a map in the payload has the key {clipped_repr(exc.key)} twice", key=exc.key) from None
    except (ValueError, msgpack.UnpackException, TypeError, RecursionError) as exc:
        raise DecodeError(f"payload is not valid msgpack: {clip(str(exc))}") from None
    if not isinstance(envelope, dict) or set(envelope) != {"schema", "version", "body"}:
        got = sorted(map(str, envelope))[:10] if isinstance(envelope, dict) else type(envelope).__name__
        raise DecodeError("payload must be a map with exactly the keys schema, version, body", got=got)
    if not isinstance(envelope["schema"], str):
        raise DecodeError("envelope schema must be a string", got=type(envelope["schema"]).__name__)
    # An integer, exactly: 1.0 and true equal 1 in Python, but the schema says integer.
    if type(envelope["version"]) is not int:
        raise DecodeError("envelope version must be an integer", got=type(envelope["version"]).__name__)
    if not isinstance(envelope["body"], dict):
        raise DecodeError("envelope body must be a map of the message's fields", got=type(envelope["body"]).__name__)
    return envelope


class _DuplicateKey(Exception):
    def __init__(self, key: Any) -> None:
        super().__init__()
        self.key = key


def _map_without_duplicates(pairs: list[tuple[Any, Any]]) -> dict:
    """msgpack maps may repeat a key (the last one wins by default): the envelope's schema says a
    map has each field once, so a repeated key is refused rather than silently dropped."""
    out = dict(pairs)
    if len(out) != len(pairs):
        seen: set = set()
        for key, _ in pairs:
            if key in seen:
                raise _DuplicateKey(key)
            seen.add(key)
    return out


def decode(payload: bytes | bytearray | memoryview, message_type: type[M], *,
           max_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES) -> M:
    """Envelope bytes to a validated message of ``message_type``, or :class:`DecodeError`."""
    envelope = unpack_envelope(bytes(payload), max_bytes)
    if envelope["schema"] != message_type.schema_name:
        # The name once, clipped: the error must not echo a huge name back (twice, as it once did).
        raise DecodeError(f"expected schema {message_type.schema_name!r}, got {clipped_repr(envelope['schema'])}",
                          expected=message_type.schema_name)
    if envelope["version"] != message_type.schema_version:
        raise DecodeError(f"schema {message_type.schema_name!r}: expected version {message_type.schema_version}, "
                          f"got {clipped_repr(envelope['version'])}", expected=message_type.schema_version)
    return validate_body(envelope["body"], message_type)


def validate_body(body: dict[str, Any], message_type: type[M]) -> M:
    """Field validation with pydantic, its errors turned into one readable :class:`DecodeError`."""
    try:
        return message_type.model_validate(body)
    except ValidationError as exc:
        raise DecodeError(f"invalid {message_type.schema_name}: {_summary(exc)}", errors=_errors(exc)) from None


def _summary(exc: ValidationError) -> str:
    parts = [f"{_loc(e) or '(body)'}: {clip(e['msg'])}" for e in exc.errors(include_input=False)[:5]]
    more = exc.error_count() - len(parts)
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


def _errors(exc: ValidationError) -> list[dict[str, Any]]:
    return [{"field": _loc(e), "message": clip(e["msg"]), "type": e["type"]} for e in exc.errors(include_input=False)[:20]]


def _loc(error: dict) -> str:
    """The field path of one pydantic error; a location may hold a key the sender chose (an unknown
    field's name), so each part is clipped."""
    return ".".join(clip(str(part), 64) for part in error["loc"])
