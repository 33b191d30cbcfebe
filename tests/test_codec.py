"""The wire codec: every kind round-trips exactly; anything else raises CodecError only."""

import contextlib
import dataclasses

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uuvsim import codec

rng = np.random.default_rng(0)
PACKET = codec.Packet(sender=2, sent_step=40, interval=5, eta=rng.normal(size=(16, 5)),
                      nu=rng.normal(size=(15, 5)))
EXAMPLES = [
    codec.State(eta=rng.normal(size=5), nu=rng.normal(size=5)),
    codec.Command(tau=rng.normal(size=5)),
    codec.Tx(packet=PACKET),
    codec.Tx(packet=None),
    codec.Tx(packet=dataclasses.replace(PACKET, leader=dataclasses.replace(PACKET, sender=0))),
    codec.Inbox(packets=(PACKET, PACKET)),
    codec.Inbox(packets=()),
    codec.Clock(t_s=12.4),
    codec.Telemetry(triggered=True, interval=3, fallback=False, budget_hits=2,
                    outer_iterations=11, rejected_packets=1, lost_link=True,
                    tau=rng.normal(size=5),
                    nu_ref=rng.normal(size=5), disturbance=rng.normal(size=5),
                    solve_ms=np.array([4.2, 0.3]), costs=np.array([5e-4, 6e-4, np.nan])),
    codec.PlantTruth(ids=(1, 2), eta=rng.normal(size=(2, 5)), nu=rng.normal(size=(2, 5)),
                     tau=rng.normal(size=(2, 5)), tau_d=rng.normal(size=(2, 5)),
                     current=rng.normal(size=(2, 3)),
                     silent=(2,), late=(), clamped=(1,)),
    codec.ChannelReport(totals=codec.ChannelTotals(sent=10, delivered=8, collided=1),
                        in_flight=3, delivered=(codec.Delivery(0, 1, 3),),
                        events=(codec.LinkEvent(0, 1, 4, "delivered", 3, 12.5, 61.0),
                                codec.LinkEvent(2, 3, 4, "lost", 0))),
    codec.Health(rejected=(4, 0, 0, 1, 0, 0, 0)),
    codec.Control(action="kill", target=3, value=0, text=""),
]


def test_every_kind_has_an_example():
    assert {type(e) for e in EXAMPLES} == set(codec.KINDS.values())


@pytest.mark.parametrize("body", EXAMPLES, ids=lambda b: type(b).__name__)
def test_round_trip(body):
    raw = codec.encode("vehicle", 3, 17, body)
    message = codec.decode(raw)
    assert (message.role, message.id, message.step) == ("vehicle", 3, 17)
    assert _equal(message.body, body)
    assert codec.decode(raw, expect=type(body)).kind == body.KIND


def test_equal_sees_a_difference():
    other = codec.Command(tau=EXAMPLES[1].tau + 1e-12)
    assert not _equal(EXAMPLES[1], other)


def _payload(**changes):
    table = msgpack.unpackb(codec.encode("ocean", 1, 0, EXAMPLES[0]))
    table.update(changes)
    return msgpack.packb(table, use_bin_type=True)


def _array(values, shape):
    return {"shape": list(shape), "data": np.asarray(values, dtype="<f8").tobytes()}


@pytest.mark.parametrize("raw, match", [
    (_payload(v=codec.SCHEMA_VERSION - 1), "schema version"),   # another version of the codec
    (_payload(kind="teleport"), "unknown kind"),
    (_payload(role="pirate"), "unknown role"),
    (_payload(step=-1), "negative step"),
    (_payload(id=True), "id: expected an integer"),
    (_payload(eta=_array([np.nan, 0, 0, 0, 0], (5,))), "non-finite"),
    (_payload(eta=_array([np.inf, 0, 0, 0, 0], (5,))), "non-finite"),
    (_payload(eta=_array(np.zeros(6), (6,))), "shape"),
    (_payload(eta=_array(np.zeros(5), (5, 1))), "dimensions"),
    (_payload(eta={"shape": [5], "data": b"\x00" * 39}), "bytes of data"),
    (_payload(extra=1), "unknown fields"),
    (_payload(nu=None), "expected an array"),
    (b"\xc1", "not msgpack"),
    (msgpack.packb([1, 2, 3]), "map at the top level"),
    (b"\x00" * (codec.MAX_MESSAGE_BYTES + 1), "exceeds the limit"),
])
def test_rejections(raw, match):
    with pytest.raises(codec.CodecError, match=match):
        codec.decode(raw)


def test_wrong_kind_for_the_stream():
    raw = codec.encode("ocean", 1, 0, EXAMPLES[0])
    with pytest.raises(codec.CodecError, match="was expected"):
        codec.decode(raw, expect=codec.Command)


def test_oversize_array_is_rejected():
    big = codec.Inbox(packets=(codec.Packet(1, 0, 1, np.zeros((900, 5)), np.zeros((1, 5))),))
    with pytest.raises(codec.CodecError, match="exceed the limit"):
        codec.decode(codec.encode("channel", 1, 0, big))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2048))
def test_random_bytes_raise_only_codec_errors(raw):
    with contextlib.suppress(codec.CodecError):
        codec.decode(raw)


json_like = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**63 - 1) | st.floats()
    | st.text(max_size=20) | st.binary(max_size=64),
    lambda children: st.lists(children, max_size=5)
    | st.dictionaries(st.text(max_size=8), children, max_size=5),
    max_leaves=30)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["v", "kind", "role", "id", "step", "eta", "nu", "tau",
                                        "packet", "packets", "shape", "data"]) | st.text(),
                       json_like, max_size=8),
       st.sampled_from(sorted(codec.KINDS)))
def test_random_maps_raise_only_codec_errors(table, kind):
    table = {"v": codec.SCHEMA_VERSION, "kind": kind, "role": "vehicle", "id": 1, "step": 0,
             **table}
    with contextlib.suppress(codec.CodecError):
        codec.decode(msgpack.packb(table, use_bin_type=True))


def _paths(value, prefix=()):
    """Every place in a packed message map a value sits at, as a tuple of keys and indices."""
    yield prefix
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(value, list):
        for n, v in enumerate(value):
            yield from _paths(v, (*prefix, n))


def _replaced(value, path, new):
    if not path:
        return new
    head, rest = path[0], path[1:]
    if isinstance(value, dict):
        return {**value, head: _replaced(value[head], rest, new)}
    return [_replaced(v, rest, new) if n == head else v for n, v in enumerate(value)]


# wrong types, shapes, sizes, steps and roles in the places a valid message has values
_WRONG = (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats()
          | st.text(max_size=12) | st.binary(max_size=80)
          | st.sampled_from(["ocean", "leader", "channel", "vehicle", "supervisor", "", "x" * 99])
          | st.lists(st.integers(-3, 40), max_size=4)
          | st.fixed_dictionaries({"shape": st.lists(st.integers(-2, 20), max_size=3),
                                   "data": st.binary(max_size=200)}))


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(range(len(EXAMPLES))), st.data())
def test_valid_looking_messages_with_one_wrong_value_raise_only_codec_errors(n, data):
    """Structured fuzzing: a valid message of every kind, one of its values (the envelope, a
    field, an array's shape or bytes, an item of a list) replaced by a value of the wrong
    type, shape, size or range."""
    table = msgpack.unpackb(codec.encode("vehicle", 1, 5, EXAMPLES[n]), raw=False)
    paths = [p for p in _paths(table) if p]
    path = data.draw(st.sampled_from(paths))
    mutated = _replaced(table, path, data.draw(_WRONG))
    with contextlib.suppress(codec.CodecError):
        message = codec.decode(msgpack.packb(mutated, use_bin_type=True))
        # what decodes must be a well-formed body of its kind
        assert type(message.body) in codec.KINDS.values() and message.step >= 0


def _equal(a, b) -> bool:
    """Deep equality of two bodies, arrays compared exactly (NaN equal to NaN where both are)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, np.ndarray):
        return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))
    if dataclasses.is_dataclass(a):
        return all(_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, tuple):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def test_a_relay_inside_a_relay_is_refused():
    inner = dataclasses.replace(PACKET, sender=0)
    nested = dataclasses.replace(PACKET, leader=dataclasses.replace(inner, leader=inner))
    raw = codec.encode("vehicle", 2, 40, codec.Tx(packet=nested))
    with pytest.raises(codec.CodecError, match="carries no relay of its own"):
        codec.decode(raw)


_FLOATS = st.floats() | st.sampled_from([np.nan, np.inf, -np.inf])


@st.composite
def _array_maps(draw):
    """Array maps near the valid ones: a shape, its data (or a few floats more or fewer), and
    now and then a wrong key, a wrong dimension's type or a huge one."""
    dims = draw(st.lists(st.integers(0, 6), min_size=1, max_size=3))
    count = max(0, int(np.prod(dims)) + draw(st.sampled_from([0, 0, 0, 0, -1, 1])))
    values = draw(st.lists(_FLOATS, min_size=count, max_size=count))
    value = {"shape": dims, "data": np.array(values, dtype="<f8").tobytes()}
    fault = draw(st.sampled_from([None] * 3 + ["negative", "bool", "huge", "key", "bytes"]))
    if fault == "negative":
        value["shape"] = [-d for d in dims]
    elif fault == "bool":
        value["shape"] = [True] + dims[1:]
    elif fault == "huge":
        value["shape"] = [2**60] + [0] * (len(dims) - 1)
    elif fault == "key":
        value["x"] = 1
    elif fault == "bytes":
        value["data"] = value["data"][:-1]
    return value


@settings(max_examples=500, deadline=None)
@given(_array_maps(), st.sampled_from([(None, 5), (5,), (2,), (None, 3), (None, None), (None,)]),
       st.booleans())
def test_the_array_fast_path_decides_as_the_checked_path(value, shape, finite):
    """codec's per-field array decoder takes a shortcut for well-formed arrays: on any array
    map it must return the same array, or fail with the same error, as the full check."""
    meta = {"shape": shape, "finite": finite}
    outcomes = []
    for decode in (codec._array_unpacker(meta), lambda v, w: codec._unpack_array(v, meta, w)):
        try:
            outcomes.append(decode(value, "f"))
        except codec.CodecError as err:
            outcomes.append(str(err))
    fast, checked = outcomes
    if isinstance(checked, str):
        assert fast == checked
    else:
        assert isinstance(fast, np.ndarray) and fast.shape == checked.shape
        assert np.array_equal(fast, checked, equal_nan=True) and fast.flags.writeable
