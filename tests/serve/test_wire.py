"""tracegen.serve.wire: arrays and traces survive msgpack and JSON exactly; malformed arrays are refused
with the field named."""

import io
import re

import numpy as np
import pytest

from tracegen.serve.wire import (
    JSON,
    MSGPACK,
    WireError,
    decode_array,
    dumps,
    encode_array,
    loads,
    trace_from_wire,
    trace_to_wire,
)
from tracegen.trace import Trace, TraceMeta


@pytest.mark.parametrize("media", [MSGPACK, JSON])
@pytest.mark.parametrize("dtype", ["uint8", "uint16", "float32", "float64", "bool"])
def test_arrays_round_trip_bit_exactly_in_both_encodings(media, dtype):
    a = (np.random.default_rng(0).standard_normal((3, 4, 2)) * 100).astype(dtype)
    body = {"a": encode_array(a, binary=True)}  # what the client sends
    out = decode_array(loads(dumps(body, media), media)["a"], "a")
    assert out.dtype == a.dtype and out.shape == a.shape and np.array_equal(out, a)


def test_json_answers_carry_arrays_as_nested_lists_that_decode_exactly():
    a = np.random.default_rng(1).standard_normal((2, 3)).astype(np.float32)
    raw = dumps({"a": a}, JSON)
    assert raw.startswith(b'{"a":[[')
    assert np.array_equal(decode_array(loads(raw, JSON)["a"], "a").astype(np.float32), a)


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ({"dtype": "object", "shape": [1], "data": b"x"}, "dtype 'object'"),
        ({"dtype": "float32", "shape": [2, 2], "data": b"\0" * 12}, "do not hold shape"),
        ({"dtype": "float32", "shape": [2]}, "lacks ['data']"),
        ({"dtype": "uint8", "shape": [2], "data": "%%%"}, "not valid base64"),
        ("text", "expected an array"),
        ([[1, 2], [3]], "regular shape"),
    ],
)
def test_malformed_arrays_name_the_field(value, message):
    with pytest.raises(WireError, match=re.escape(message)) as info:
        decode_array(value, "depth")
    assert str(info.value).startswith("depth") and info.value.status == 422


def test_declared_array_beyond_the_byte_limit_is_413_before_decoding():
    with pytest.raises(WireError) as info:
        decode_array({"dtype": "float64", "shape": [10**6], "data": b""}, "depth", max_bytes=1000)
    assert info.value.status == 413


@pytest.mark.parametrize(
    ("raw", "media", "status"),
    [(b"\xc1\xc1", MSGPACK, 400), (b"{nope", JSON, 400), (b"[1, 2]", JSON, 400), (b"{}", "text/plain", 415)],
)
def test_undecodable_bodies_get_400_and_unknown_media_415(raw, media, status):
    with pytest.raises(WireError) as info:
        loads(raw, media)
    assert info.value.status == status


@pytest.mark.parametrize("media", [MSGPACK, JSON])
def test_a_trace_survives_the_wire_with_its_metadata(media):
    rng = np.random.default_rng(2)
    uvz = np.concatenate([rng.uniform(0, 1, (4, 5, 2)), rng.uniform(0.5, 1, (4, 5, 1))], -1)
    meta = TraceMeta(image_size=(48, 40), K=np.eye(3) * 50 + np.diag([0, 0, -49]), extra={"seed": 3})
    trace = Trace(uvz, np.ones(5, bool), rng.uniform(size=(4, 5)) > 0.3, True, meta)
    back = trace_from_wire(loads(dumps({"t": trace_to_wire(trace)}, media), media)["t"])
    assert np.array_equal(back.uvz, trace.uvz) and np.array_equal(back.visible, trace.visible)
    assert np.array_equal(back.meta.K, meta.K) and back.meta.extra == {"seed": 3}
    assert back.meta.image_size == (48, 40) and back.has_depth
    buf = io.BytesIO()
    np.save(buf, back.uvz)  # a plain float32 array, nothing pickled
    assert back.uvz.dtype == np.float32
