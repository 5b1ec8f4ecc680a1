"""The bulk wire format: named arrays as raw little-endian buffers behind a small versioned header.

    b"PNC1" | u32 header length (LE) | msgpack header | array bytes, back to back

The header carries the schema version, the message kind, role, behaviour param version, opponent
checkpoint id, actor id, sequence number, free-form metadata, and per array its name, dtype,
shape and byte range; a CRC-32 of the array bytes guards against corruption. Never pickle.

`decode` checks everything before a byte is interpreted: magic, header, schema version, allowed
dtypes, shapes against byte counts, the checksum, and finite float values. Any failure raises
`WireError` with a `kind` so receivers reject, count and log once per kind.
"""

from __future__ import annotations

import dataclasses
import struct
import zlib
from typing import Any

import ml_dtypes
import msgpack
import numpy as np

MAGIC = b"PNC1"
SCHEMA_VERSION = 1
_HEADER_LEN = struct.Struct("<I")
DTYPES = {
    "float32": np.dtype("<f4"),
    "float16": np.dtype("<f2"),
    "bfloat16": np.dtype(ml_dtypes.bfloat16),
    "int32": np.dtype("<i4"),
    "uint32": np.dtype("<u4"),
    "int8": np.dtype("i1"),
    "uint8": np.dtype("u1"),
    "bool": np.dtype("?"),
}
MAX_HEADER_BYTES = 1 << 20


class WireError(ValueError):
    def __init__(self, kind: str, detail: str):
        super().__init__(f"{kind}: {detail}")
        self.kind = kind


@dataclasses.dataclass
class Message:
    kind: str  # "trajectory" | "params"
    role: str
    arrays: dict[str, np.ndarray]
    param_version: int = 0
    opponent_checkpoint: str = ""
    actor_id: str = ""
    sequence: int = 0
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)


def _dtype_name(a: np.ndarray) -> str:
    if a.dtype == DTYPES["bfloat16"]:
        return "bfloat16"
    for name, dt in DTYPES.items():
        if name != "bfloat16" and (a.dtype.kind, a.dtype.itemsize) == (dt.kind, dt.itemsize):
            return name
    raise WireError("bad_dtype", f"dtype {a.dtype} cannot travel")


def encode(msg: Message) -> bytes:
    specs, chunks, offset, crc = [], [], 0, 0
    for name, value in msg.arrays.items():
        a = np.asarray(value)
        # JAX runs in 32 bits here: 64-bit leaves (Python floats and ints in a pytree, e.g. a
        # normaliser's epsilon) travel as 32-bit values.
        if a.dtype == np.float64:
            a = a.astype(np.float32)
        elif a.dtype == np.int64:
            if a.size and (a.max() > np.iinfo(np.int32).max or a.min() < np.iinfo(np.int32).min):
                raise WireError("bad_dtype", f"{name}: int64 values beyond int32")
            a = a.astype(np.int32)
        dtype = _dtype_name(a)
        data = np.ascontiguousarray(a, dtype=DTYPES[dtype]).reshape(-1).view(np.uint8)  # no copy yet
        specs.append({"name": name, "dtype": dtype, "shape": list(a.shape), "offset": offset, "nbytes": len(data)})
        chunks.append(data)
        crc = zlib.crc32(data, crc)
        offset += len(data)
    header = msgpack.packb({
        "schema": SCHEMA_VERSION, "kind": msg.kind, "role": msg.role, "param_version": int(msg.param_version),
        "opponent_checkpoint": msg.opponent_checkpoint, "actor_id": msg.actor_id, "sequence": int(msg.sequence),
        "meta": msg.meta, "arrays": specs, "crc32": crc,
    }, use_bin_type=True)
    # One join: the body is copied once (a trajectory is ~31 MB), its checksum taken chunk by chunk.
    return b"".join([MAGIC, _HEADER_LEN.pack(len(header)), header, *chunks])


def decode(payload: bytes, expect_kind: str | None = None, check_finite: bool = True) -> Message:
    view = memoryview(payload)
    if len(view) < 8 or bytes(view[:4]) != MAGIC:
        raise WireError("bad_magic", "not a pounce bulk message")
    (header_len,) = _HEADER_LEN.unpack(view[4:8])
    if header_len > MAX_HEADER_BYTES or 8 + header_len > len(view):
        raise WireError("truncated", f"header of {header_len} bytes does not fit in {len(view)}")
    try:
        header = msgpack.unpackb(view[8 : 8 + header_len], raw=False)
    except Exception as err:  # msgpack raises several unrelated types
        raise WireError("bad_header", str(err)) from err
    if not isinstance(header, dict):
        raise WireError("bad_header", "header is not a map")
    if header.get("schema") != SCHEMA_VERSION:
        raise WireError("wrong_version", f"schema {header.get('schema')!r}, expected {SCHEMA_VERSION}")
    if expect_kind is not None and header.get("kind") != expect_kind:
        raise WireError("wrong_kind", f"{header.get('kind')!r} where {expect_kind!r} was expected")
    body = view[8 + header_len :]
    if zlib.crc32(body) != header.get("crc32"):
        raise WireError("bad_checksum", "array bytes do not match the header checksum (truncated or corrupted)")
    arrays = {}
    try:
        for spec in header["arrays"]:
            dt = DTYPES.get(spec["dtype"])
            if dt is None:
                raise WireError("bad_dtype", f"dtype {spec['dtype']!r}")
            shape = tuple(int(d) for d in spec["shape"])
            if any(d < 0 for d in shape):
                raise WireError("bad_shape", f"{spec['name']}: {shape}")
            nbytes = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
            start = int(spec["offset"])
            if nbytes != spec["nbytes"] or start < 0 or start + nbytes > len(body):
                raise WireError("bad_shape", f"{spec['name']}: shape {shape} does not match its bytes")
            a = np.frombuffer(body[start : start + nbytes], dtype=dt).reshape(shape)
            if check_finite and (a.dtype.kind == "f" or a.dtype == DTYPES["bfloat16"]):
                if not np.all(np.isfinite(a.astype(np.float32))):
                    raise WireError("non_finite", f"{spec['name']} holds NaN or inf")
            arrays[spec["name"]] = a
        return Message(
            kind=str(header["kind"]), role=str(header["role"]), arrays=arrays,
            param_version=int(header["param_version"]), opponent_checkpoint=str(header["opponent_checkpoint"]),
            actor_id=str(header["actor_id"]), sequence=int(header["sequence"]), meta=dict(header.get("meta") or {}),
        )
    except WireError:
        raise
    except (KeyError, TypeError, ValueError) as err:
        raise WireError("bad_header", f"malformed header: {err}") from err


# --- pytrees (params) -------------------------------------------------------------------------


def flatten_tree(tree) -> dict[str, np.ndarray]:
    """A pytree -> {path: array}, paths from jax's key paths (stable across processes)."""
    import jax

    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in leaves}


def unflatten_tree(template, arrays: dict[str, np.ndarray]):
    """Fills `template`'s structure from {path: array}; every path and shape must match."""
    import jax

    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    out = []
    for path, leaf in leaves:
        key = jax.tree_util.keystr(path)
        if key not in arrays:
            raise WireError("bad_shape", f"missing array {key}")
        if tuple(arrays[key].shape) != tuple(np.shape(leaf)):
            raise WireError("bad_shape", f"{key}: {arrays[key].shape} where {np.shape(leaf)} was expected")
        out.append(np.asarray(arrays[key], dtype=np.asarray(leaf).dtype))
    if len(arrays) != len(leaves):
        raise WireError("bad_shape", f"{len(arrays)} arrays for {len(leaves)} leaves")
    return jax.tree_util.tree_unflatten(treedef, out)
