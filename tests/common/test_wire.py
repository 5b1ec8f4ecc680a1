"""The bulk wire codec: round trips, and every kind of bad message rejected with its kind."""

import ml_dtypes
import msgpack
import numpy as np
import pytest

from services.common import wire


def message(**arrays):
    return wire.Message(kind="trajectory", role="prey", arrays=arrays or {
        "obs": np.arange(12, dtype=np.float16).reshape(3, 4),
        "logp": np.linspace(-1, 1, 3).astype(np.float32),
        "done": np.array([0, 1, 0], dtype=np.uint8),
        "bf": np.ones((2, 2), dtype=ml_dtypes.bfloat16),
    }, param_version=7, opponent_checkpoint="r:predator:0000000003", actor_id="a1", sequence=42, meta={"T": 3})


def test_round_trip_keeps_arrays_dtypes_and_header():
    msg = message()
    out = wire.decode(wire.encode(msg), expect_kind="trajectory")
    assert (out.role, out.param_version, out.opponent_checkpoint, out.actor_id, out.sequence, out.meta) == (
        "prey", 7, "r:predator:0000000003", "a1", 42, {"T": 3})
    for name, a in msg.arrays.items():
        assert out.arrays[name].dtype == a.dtype
        np.testing.assert_array_equal(out.arrays[name], a)


def test_header_is_small():
    # Header overhead for a 4-array message stays well under a kilobyte.
    data = wire.encode(message())
    body = sum(a.nbytes for a in message().arrays.values())
    assert len(data) - body < 600


@pytest.mark.parametrize("mutate, kind", [
    (lambda b: b"XXXX" + b[4:], "bad_magic"),
    (lambda b: b[:10], "truncated"),
    (lambda b: b[:-3], "bad_checksum"),
    (lambda b: b[:-1] + bytes([b[-1] ^ 0xFF]), "bad_checksum"),
    (lambda b: b"PNC1" + (5).to_bytes(4, "little") + b"\xc1\xc1\xc1\xc1\xc1", "bad_header"),
])
def test_corrupted_messages_are_rejected_by_kind(mutate, kind):
    with pytest.raises(wire.WireError) as err:
        wire.decode(mutate(wire.encode(message())))
    assert err.value.kind == kind


def _with_header(**changes):
    data = wire.encode(message())
    n = int.from_bytes(data[4:8], "little")
    header = msgpack.unpackb(data[8 : 8 + n])
    header.update(changes)
    new = msgpack.packb(header)
    return b"PNC1" + len(new).to_bytes(4, "little") + new + data[8 + n :]


def test_wrong_version_kind_and_shape_are_rejected():
    with pytest.raises(wire.WireError) as err:
        wire.decode(_with_header(schema=2))
    assert err.value.kind == "wrong_version"
    with pytest.raises(wire.WireError) as err:
        wire.decode(wire.encode(message()), expect_kind="params")
    assert err.value.kind == "wrong_kind"
    data = wire.encode(message())
    header = msgpack.unpackb(data[8 : 8 + int.from_bytes(data[4:8], "little")])
    header["arrays"][0]["shape"] = [4, 4]
    with pytest.raises(wire.WireError) as err:
        wire.decode(_with_header(arrays=header["arrays"]))
    assert err.value.kind == "bad_shape"


def test_non_finite_values_are_rejected():
    bad = message(obs=np.array([1.0, np.nan], dtype=np.float32))
    with pytest.raises(wire.WireError) as err:
        wire.decode(wire.encode(bad))
    assert err.value.kind == "non_finite"


def test_pytree_round_trip():
    tree = {"actor": {"w": np.ones((2, 3), np.float32), "b": np.zeros(3, np.float32)}, "n": (np.int32(4),)}
    flat = wire.flatten_tree(tree)
    back = wire.unflatten_tree(tree, wire.decode(wire.encode(wire.Message("params", "prey", flat))).arrays)
    np.testing.assert_array_equal(back["actor"]["w"], tree["actor"]["w"])
    with pytest.raises(wire.WireError):
        wire.unflatten_tree({"other": np.zeros(1)}, flat)
