"""Control-message codec: versioned msgpack maps (never pickle).

Every request and reply is a msgpack map with `"v": SCHEMA_VERSION`. Bytes travel as msgpack
bin. A payload that does not decode, is not a map, or has the wrong version raises `BadMessage`,
which services count and answer with an error reply; it never crashes them.
"""

from __future__ import annotations

from typing import Any

import msgpack

SCHEMA_VERSION = 1


class BadMessage(ValueError):
    """A payload that cannot be accepted; `kind` names why, for per-kind counting."""

    def __init__(self, kind: str, detail: str):
        super().__init__(f"{kind}: {detail}")
        self.kind = kind


def encode(body: dict[str, Any]) -> bytes:
    return msgpack.packb({"v": SCHEMA_VERSION, **body}, use_bin_type=True)


def decode(payload: bytes, max_bytes: int | None = None) -> dict[str, Any]:
    if max_bytes is not None and len(payload) > max_bytes:
        raise BadMessage("oversized", f"{len(payload)} bytes > limit {max_bytes}")
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except (msgpack.exceptions.ExtraData, msgpack.exceptions.FormatError, msgpack.exceptions.StackError,
            ValueError, TypeError) as err:
        raise BadMessage("undecodable", str(err)) from err
    if not isinstance(body, dict):
        raise BadMessage("not_a_map", f"payload decodes to {type(body).__name__}")
    if body.get("v") != SCHEMA_VERSION:
        raise BadMessage("wrong_version", f"schema version {body.get('v')!r}, expected {SCHEMA_VERSION}")
    return body


def ok(result: Any) -> bytes:
    return encode({"ok": True, "result": result})


def error(message: str, kind: str = "bad_request") -> bytes:
    return encode({"ok": False, "error": message, "kind": kind})
