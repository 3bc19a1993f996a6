"""``python -m schemas.export [DIR]``: JSON Schema of every message, one file each, plus an index.

A file ``<name>.json`` (``hitl.PointCloud`` -> ``PointCloud.json``) describes the whole msgpack
payload: the envelope ``{schema, version, body}`` with ``schema`` and ``version`` fixed and
``body`` the message's fields. ``index.json`` lists every message and every query and publication
key with its request and reply schema, so a client in another language needs nothing else.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import schemas  # noqa: F401  (fills the registry)
from schemas import keys
from schemas.base import REGISTRY, Message
from schemas.errors import ErrorReply

EXPORT_DIR = Path(__file__).resolve().parent / "json"


def file_name(message_type: type[Message]) -> str:
    return message_type.schema_name.split(".")[-1] + ".json"


def payload_schema(message_type: type[Message]) -> dict[str, Any]:
    """The JSON Schema of one payload: envelope + body."""
    body = message_type.model_json_schema(mode="validation", ref_template="#/$defs/{model}")
    defs = body.pop("$defs", {})
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": file_name(message_type),
        "title": message_type.schema_name,
        "description": (message_type.__doc__ or "").strip() + "\n\nEncoded as one msgpack map; numpy arrays as "
                       "{dtype, shape, data} maps with little-endian C-order bytes in data.",
        "type": "object",
        "required": ["schema", "version", "body"],
        "additionalProperties": False,
        "properties": {
            "schema": {"type": "string", "const": message_type.schema_name},
            # "integer": JSON Schema's const alone would let 1.0 stand for 1; the decoder does not.
            "version": {"type": "integer", "const": message_type.schema_version},
            "body": body,
        },
        "$defs": defs,
    }


def index() -> dict[str, Any]:
    return {
        "encoding": "msgpack map {schema, version, body}; see README 'The wire'",
        "key_layout": f"{keys.PREFIX}/<robot>/<service>/<name>; liveliness token {keys.PREFIX}/<robot>/<service>/alive",
        "default_robot": keys.DEFAULT_ROBOT,
        "messages": {name: {"version": cls.schema_version, "file": file_name(cls)} for name, cls in sorted(REGISTRY.items())},
        "queries": [{"key": f"{keys.PREFIX}/<robot>/{q.service}/{q.name}", "request": q.request.schema_name,
                     "reply": q.reply.schema_name, "error": ErrorReply.schema_name, "doc": q.doc} for q in keys.QUERIES],
        "publications": [{"key": f"{keys.PREFIX}/<robot>/{t.service}/{t.name}", "message": t.message.schema_name,
                          "doc": t.doc} for t in keys.TOPICS],
    }


def render() -> dict[str, str]:
    """File name -> file text, for everything ``export`` writes."""
    files = {file_name(cls): json.dumps(payload_schema(cls), indent=2, sort_keys=True) + "\n" for cls in REGISTRY.values()}
    files["index.json"] = json.dumps(index(), indent=2, sort_keys=True) + "\n"
    return files


def export(directory: Path = EXPORT_DIR) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    files = render()
    for stale in set(p.name for p in directory.glob("*.json")) - set(files):
        (directory / stale).unlink()
    written = []
    for name, text in files.items():
        (directory / name).write_text(text)
        written.append(directory / name)
    return written


if __name__ == "__main__":
    out = export(Path(sys.argv[1]) if len(sys.argv) > 1 else EXPORT_DIR)
    print(f"wrote {len(out)} files to {out[0].parent}")
