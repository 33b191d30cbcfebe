"""The wire format: every message kind, declared once, with encode and a validating decode.

A message is a msgpack map ``{"v": SCHEMA_VERSION, "kind": ..., "role": ..., "id": ...,
"step": ..., <fields>}``; numeric arrays travel as ``{"shape": [...], "data": <little-endian
float64 bytes>}`` (docs/architecture.md section 5). :func:`decode` checks the version, the
kind, every field's type, array shapes, finiteness and sizes, and raises :class:`CodecError`
for anything else: a receiver counts and drops such a message and never crashes on it.

Each kind is a frozen dataclass; an array field declares its shape in ``field(metadata=...)``
(``None`` for a free dimension). Nothing here imports zenoh.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import types
import typing
from dataclasses import dataclass, field

import msgpack
import numpy as np

#: 2: Telemetry.costs and Packet.leader (a process of another version is refused, not misread);
#: 7: Health.rejected by cause, the control stream keyed by its sender; 8: Telemetry.lost_link;
#: 9: ChannelTotals' medium (offered_s, busy_s, elapsed_s) and medium-access counts;
#: 10: Telemetry.outer_iterations.
SCHEMA_VERSION = 10
#: Largest encoded message sent or accepted (bytes). Zenoh (eclipse-zenoh 1.10.2, loopback)
#: fragments a message above about 48 KB, and a fragmented one sent with BLOCK through the
#: router stalled the receiving client's link until the router closed it 5 s later (measured,
#: one message each: 49152, 55000 to 262154 bytes stalled it; 8000 to 49500 arrived, as did one
#: of 50000). So nobody sends more than this, no receiver takes more, and the run's router
#: drops a bigger one that reaches it in fragments (uuvsim.bus.ROUTER_MAX_MESSAGE_BYTES): one
#: member cannot knock out another's session. The largest honest message measured is 5.3 kB.
MAX_MESSAGE_BYTES = 40 * 1024
#: Largest number of elements in one array, and of items in one list (a channel report lists
#: every packet copy settled in a step: a fleet of tens of followers reaches hundreds).
MAX_ARRAY_ELEMENTS = 4096
MAX_LIST_ITEMS = 2048
MAX_STR_CHARS = 256
#: The roles a sender may have.
ROLES = ("ocean", "leader", "channel", "vehicle", "supervisor")
#: Why a receiver dropped a message (issue 21), counted by cause in health and the summary:
#: ``malformed`` (not a valid message of its stream), ``spoofed`` (its envelope names a sender
#: the key it came on does not: the key is what the router authenticated), ``early`` (stamped
#: for a step whose state is not out yet: nothing can be pre-placed), ``stale`` (a step the
#: receiver is done with), ``conflicting`` (a second, different message of a sender and step
#: already taken: the first valid one wins), ``duplicate`` (an exact copy of one taken),
#: ``implausible`` (well formed, but no honest sender sends it: vehicle.neighbours).
REJECT_CAUSES = ("malformed", "spoofed", "early", "stale", "conflicting", "duplicate",
                 "implausible")
_FLOAT64_LE = np.dtype("<f8")
_all = np.logical_and.reduce


class CodecError(ValueError):
    """A message that cannot be decoded or does not follow its schema."""


class SpoofedError(CodecError):
    """A message whose envelope names a sender that the key it came on does not allow (the key
    is what the router authenticated): counted as ``spoofed``, not ``malformed``."""


def _array(*shape: int | None, finite: bool = True):
    """An ndarray field of float64 with the given shape (None: any length)."""
    return field(metadata={"shape": shape, "finite": finite})


# --- message kinds ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Packet:
    """A prediction broadcast by UUV_j at step ``sent_step`` (paper eqs. 6-7).

    ``eta``: predicted eta_j(s | t), s = 0..N, NED (m, rad); ``nu``: predicted nu_j(s | t),
    s = 0..N-1, body frame (m/s, rad/s); ``interval``: the H* it chose (steps). ``leader``: with
    ``controller.relay_leader``, the newest packet of the virtual leader the sender holds, as the
    leader sent it (its own stamp), relayed inside this one; it carries no relay of its own.
    """

    sender: int
    sent_step: int
    interval: int
    eta: np.ndarray = _array(None, 5)
    nu: np.ndarray = _array(None, 5)
    leader: Packet | None = None


@dataclass(frozen=True)
class State:
    """ocean -> vehicle i: the measured state at the start of step ``step``."""

    KIND: typing.ClassVar[str] = "state"
    eta: np.ndarray = _array(5)
    nu: np.ndarray = _array(5)


@dataclass(frozen=True)
class Command:
    """vehicle i -> ocean: the thrust tau (N, N m, body frame) to hold over step ``step``."""

    KIND: typing.ClassVar[str] = "command"
    tau: np.ndarray = _array(5)


@dataclass(frozen=True)
class Tx:
    """vehicle/leader j -> channel: its broadcast at step ``step``, or None ("nothing sent")."""

    KIND: typing.ClassVar[str] = "tx"
    packet: Packet | None


@dataclass(frozen=True)
class Inbox:
    """channel -> vehicle i: the packets due for i at step ``step`` (possibly none)."""

    KIND: typing.ClassVar[str] = "inbox"
    packets: tuple[Packet, ...]


@dataclass(frozen=True)
class Clock:
    """ocean -> everyone: step ``step`` has begun at sim time ``t_s``."""

    KIND: typing.ClassVar[str] = "clock"
    t_s: float


@dataclass(frozen=True)
class Telemetry:
    """vehicle i -> supervisor: what the controller did at step ``step``.

    ``triggered``: a trigger step (outer NMPC solved, packet broadcast); ``interval``: the
    current H; ``fallback``: the outer or inner solver failed and the shifted previous solution
    was used; ``tau``: commanded thrust; ``nu_ref``: the outer loop's velocity reference;
    ``disturbance``: the FESO estimate as a body force (N, N m); ``solve_ms``: outer and inner
    solve times; ``costs``: at a trigger, [V^1, V^{H*}, V^{H_max}] of rule (20) (NaN: not
    solved, or not a trigger; inf: a failed solve); ``budget_hits``: the variants of this
    trigger whose Gauss-Newton iterations were spent before it converged (vehicle.outer);
    ``outer_iterations``: the outer solver's iterations at this trigger, over every variant
    solved (0 at other steps); ``rejected_packets``: packets of this step's inbox the vehicle
    dropped as ones the protocol cannot produce (vehicle.neighbours); ``lost_link``: it held no
    fresh prediction of anyone it hears (controller.lost_link in force).
    """

    KIND: typing.ClassVar[str] = "telemetry"
    triggered: bool
    interval: int
    fallback: bool
    budget_hits: int
    outer_iterations: int
    rejected_packets: int
    lost_link: bool
    tau: np.ndarray = _array(5)
    nu_ref: np.ndarray = _array(5)
    disturbance: np.ndarray = _array(5)
    solve_ms: np.ndarray = _array(2)
    costs: np.ndarray = _array(3, finite=False)


@dataclass(frozen=True)
class PlantTruth:
    """ocean -> supervisor: the true state of every plant at the start of step ``step``.

    Rows follow ``ids``. ``tau`` is the thrust applied over step ``step`` and ``tau_d`` the
    total disturbance then, as the nominal model sees it (body frame, N and N m); ``current``
    the ocean current at each vehicle then (NED, m/s); ``clamped`` the vehicles whose command
    for the step the thrusters saturated at tau_max.
    """

    KIND: typing.ClassVar[str] = "plant"
    ids: tuple[int, ...]
    eta: np.ndarray = _array(None, 5)
    nu: np.ndarray = _array(None, 5)
    tau: np.ndarray = _array(None, 5)
    tau_d: np.ndarray = _array(None, 5)
    current: np.ndarray = _array(None, 3)
    #: Vehicles that sent no command for this step (dead or late), and those of them alive
    #: but past the deadline.
    silent: tuple[int, ...]
    late: tuple[int, ...]
    clamped: tuple[int, ...]


@dataclass(frozen=True)
class Delivery:
    """One packet delivered by the channel: from ``sender`` to ``receiver`` after ``delay``."""

    sender: int
    receiver: int
    delay: int


#: What became of one packet on one link (channel.core, channel.physical): delivered; lost
#: (the loss draw, an outage, the range limit, bit errors, a burst); collided with another
#: reception; lost because the receiver was transmitting (half-duplex); late (it would have
#: arrived after T_max steps); stale (the uniform model: older than T_max when due); superseded
#: (its sender's newer packet replaced it before it went on air).
OUTCOMES = ("delivered", "lost", "collided", "half-duplex", "late", "stale", "superseded")
#: The ChannelTotals field (and summary key) that counts each outcome.
OUTCOME_FIELDS = {o: o.replace("-", "_") for o in OUTCOMES}


@dataclass(frozen=True)
class LinkEvent:
    """The fate of the packet ``sender`` sent at ``sent_step`` on the link to ``receiver``:
    one of OUTCOMES, its delay (steps; 0 unless delivered), and with the acoustic model the
    range (m) and the SNR (dB) it met."""

    sender: int
    receiver: int
    sent_step: int
    outcome: str
    delay: int
    range_m: float | None = None
    snr_db: float | None = None


@dataclass(frozen=True)
class ChannelTotals:
    """The channel's running counts since the start of the run: packet copies per link by
    outcome; transmissions (one per broadcast that went on air) and their bytes; the sum and
    the largest of the delays delivered (steps); with compact frames, the largest difference
    between a packet and what its receivers rebuild from its frame, over positions (m) and
    angles (rad) of eta (uuvsim.compact)."""

    sent: int = 0
    delivered: int = 0
    lost: int = 0
    collided: int = 0
    half_duplex: int = 0
    late: int = 0
    stale: int = 0
    superseded: int = 0
    transmissions: int = 0
    bytes_sent: int = 0
    delay_sum: int = 0
    delay_max: int = 0
    rebuilt_error_m: float = 0.0
    rebuilt_error_rad: float = 0.0
    #: The acoustic model's medium: seconds of frames handed to the modems (offered), seconds
    #: the medium was busy somewhere (the union of every frame on air), and the seconds of the
    #: run these cover; reservation frames sent elsewhere than in their reserved slots, CSMA
    #: senses that found the medium busy.
    offered_s: float = 0.0
    busy_s: float = 0.0
    elapsed_s: float = 0.0
    rescheduled: int = 0
    backoffs: int = 0

    @property
    def dropped(self) -> int:
        """Copies that did not arrive, whatever the cause."""
        return (self.lost + self.collided + self.half_duplex + self.late + self.stale
                + self.superseded)


@dataclass(frozen=True)
class ChannelReport:
    """channel -> supervisor: what the channel decided at step ``step``: the packets that went
    into the inboxes of step + 1 (``delivered``), every packet copy whose fate was settled
    (``events``), and the running totals."""

    KIND: typing.ClassVar[str] = "channel"
    totals: ChannelTotals
    in_flight: int
    delivered: tuple[Delivery, ...]
    events: tuple[LinkEvent, ...] = ()


@dataclass(frozen=True)
class Health:
    """any process -> supervisor: how many received messages it has rejected so far, one count
    per cause of :data:`REJECT_CAUSES` (in that order), the CPU time (user + system, s) it has
    used so far, and the Zenoh id of its session."""

    KIND: typing.ClassVar[str] = "health"
    rejected: tuple[int, ...]
    cpu_s: float = 0.0
    zid: str = ""


@dataclass(frozen=True)
class Control:
    """supervisor <-> processes: an action and its arguments (uuvsim.topics: FAULT_DONE, ...)."""

    KIND: typing.ClassVar[str] = "control"
    action: str
    target: int
    value: int
    text: str


KINDS: dict[str, type] = {cls.KIND: cls for cls in
                          (State, Command, Tx, Inbox, Clock, Telemetry, PlantTruth,
                           ChannelReport, Health, Control)}


@dataclass(frozen=True)
class Message:
    """A decoded message: its envelope and its body (one of the kinds above)."""

    role: str
    id: int
    step: int
    body: typing.Any
    #: A digest of the bytes it came as: two copies of one message have the same digest.
    digest: bytes = dataclasses.field(default=b"", compare=False, repr=False)

    @property
    def kind(self) -> str:
        return self.body.KIND


# --- encoding ---------------------------------------------------------------------------------


@functools.cache
def _field_names(cls) -> tuple[str, ...]:
    """The field names of a message dataclass (dataclasses.fields is slow on every value)."""
    return tuple(f.name for f in dataclasses.fields(cls))


_PLAIN = frozenset({int, float, str, bool, type(None)})


def _pack_value(value):
    if type(value) in _PLAIN:
        return value
    if isinstance(value, np.ndarray):
        arr = np.ascontiguousarray(value, dtype=_FLOAT64_LE)
        return {"shape": list(arr.shape), "data": arr.tobytes()}
    if isinstance(value, tuple | list):
        return [_pack_value(v) for v in value]
    if dataclasses.is_dataclass(value):
        return {name: _pack_value(getattr(value, name)) for name in _field_names(type(value))}
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    return value


def encode(role: str, sender_id: int, step: int, body) -> bytes:
    """The msgpack bytes of ``body`` (an instance of one of KINDS) with its envelope."""
    if type(body) not in KINDS.values():
        raise TypeError(f"not a message kind: {type(body).__name__}")
    payload = {"v": SCHEMA_VERSION, "kind": body.KIND, "role": role, "id": int(sender_id),
               "step": int(step)}
    payload.update(_pack_value(body))
    raw = msgpack.packb(payload, use_bin_type=True)
    if len(raw) > MAX_MESSAGE_BYTES:
        raise ValueError(f"a {body.KIND} message of {len(raw)} bytes exceeds the limit "
                         f"{MAX_MESSAGE_BYTES} (uuvsim.codec.MAX_MESSAGE_BYTES)")
    return raw


# --- decoding ---------------------------------------------------------------------------------


def _expect_int(value, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise CodecError(f"{where}: expected an integer, got {type(value).__name__}")
    if not -(2**53) <= value <= 2**53:
        raise CodecError(f"{where}: integer out of range")
    return value


_ARRAY_KEYS = frozenset({"shape", "data"})


def _unpack_array(value, meta, where: str) -> np.ndarray:
    if not isinstance(value, dict) or value.keys() != _ARRAY_KEYS:
        raise CodecError(f"{where}: expected an array map with 'shape' and 'data'")
    shape, data = value["shape"], value["data"]
    if not isinstance(shape, list) or not isinstance(data, bytes):
        raise CodecError(f"{where}: 'shape' must be a list and 'data' bytes")
    want = meta["shape"]
    if len(shape) != len(want):
        raise CodecError(f"{where}: expected {len(want)} dimensions, got {len(shape)}")
    dims = [_expect_int(d, f"{where}.shape") for d in shape]
    for got, exp in zip(dims, want, strict=True):
        if got < 0 or (exp is not None and got != exp):
            raise CodecError(f"{where}: shape {dims} does not match {list(want)}")
    count = math.prod(dims)
    if count > MAX_ARRAY_ELEMENTS:
        raise CodecError(f"{where}: {count} elements exceed the limit {MAX_ARRAY_ELEMENTS}")
    if len(data) != 8 * count:
        raise CodecError(f"{where}: {len(data)} bytes of data for shape {dims}")
    arr = np.frombuffer(data, dtype=_FLOAT64_LE).reshape(dims).astype(float)
    if meta["finite"] and not _all(np.isfinite(arr), axis=None):
        raise CodecError(f"{where}: non-finite values")
    return arr


def _array_unpacker(meta):
    """:func:`_unpack_array` for one field, with a fast path for a well-formed array: a value
    it does not plainly accept goes to :func:`_unpack_array`, which decides and names the fault
    (the fast path's checks are each as strict or stricter)."""
    want, finite = tuple(meta["shape"]), meta["finite"]

    def unpack(value, where):
        if type(value) is dict and value.keys() == _ARRAY_KEYS:
            shape, data = value["shape"], value["data"]
            if type(shape) is list and type(data) is bytes and len(shape) == len(want):
                count = 1
                for got, exp in zip(shape, want, strict=True):
                    if (type(got) is not int or not 0 <= got <= MAX_ARRAY_ELEMENTS
                            or (exp is not None and got != exp)):
                        break
                    count *= got
                else:
                    if count <= MAX_ARRAY_ELEMENTS and len(data) == 8 * count:
                        arr = np.frombuffer(data, dtype=_FLOAT64_LE).reshape(shape).astype(float)
                        if not finite or _all(np.isfinite(arr), axis=None):
                            return arr
        return _unpack_array(value, meta, where)
    return unpack


def _check_bool(value, where: str) -> bool:
    if not isinstance(value, bool):
        raise CodecError(f"{where}: expected a boolean")
    return value


def _check_float(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise CodecError(f"{where}: expected a number")
    if not math.isfinite(value):
        raise CodecError(f"{where}: non-finite value")
    return float(value)


def _check_str(value, where: str) -> str:
    if not isinstance(value, str) or len(value) > MAX_STR_CHARS:
        raise CodecError(f"{where}: expected a string of at most {MAX_STR_CHARS} characters")
    return value


_SCALARS = {bool: _check_bool, int: _expect_int, float: _check_float, str: _check_str}


def _unpacker(tp, meta) -> typing.Callable[[typing.Any, str], typing.Any]:
    """The function ``(value, where) -> field value`` that decodes and checks a field of type
    ``tp`` (with its field metadata): the type is looked at once per field, not per message."""
    if tp is np.ndarray:
        return _array_unpacker(meta)
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        inner = _unpacker([a for a in typing.get_args(tp) if a is not type(None)][0], meta)
        return lambda value, where: None if value is None else inner(value, where)
    if dataclasses.is_dataclass(tp):
        def unpack_map(value, where):
            if not isinstance(value, dict):
                raise CodecError(f"{where}: expected a map")
            return _unpack_fields(tp, value, where, frozenset())
        return unpack_map
    if origin is tuple:
        unpack = _unpacker(typing.get_args(tp)[0], {})

        def unpack_tuple(value, where):
            if not isinstance(value, list):
                raise CodecError(f"{where}: expected a list")
            if len(value) > MAX_LIST_ITEMS:
                raise CodecError(f"{where}: {len(value)} items exceed the limit "
                                 f"{MAX_LIST_ITEMS}")
            return tuple(unpack(v, f"{where}[{n}]") for n, v in enumerate(value))
        return unpack_tuple
    if tp in _SCALARS:
        return _SCALARS[tp]
    raise TypeError(f"unsupported field type {tp!r}")  # a schema bug, not bad input


@functools.cache
def _schema(cls) -> tuple[tuple, frozenset]:
    """((name, unpacker) per field, field names) of a message dataclass, made once: resolving
    the hints of postponed annotations is slow, and every received message needs them."""
    hints = typing.get_type_hints(cls)
    fields = dataclasses.fields(cls)
    return (tuple((f.name, _unpacker(hints[f.name], f.metadata)) for f in fields),
            frozenset(f.name for f in fields))


def _unpack_fields(cls, table: dict, where: str, envelope: frozenset):
    fields, names = _schema(cls)
    extra = table.keys() - names - envelope
    if extra:
        raise CodecError(f"{where}: unknown fields {sorted(map(str, extra))}")
    if cls is Packet and isinstance(table.get("leader"), dict) and table["leader"].get(
            "leader") is not None:
        raise CodecError(f"{where}.leader: a relayed packet carries no relay of its own")
    kwargs = {}
    for name, unpack in fields:
        if name not in table:
            raise CodecError(f"{where}: missing field {name!r}")
        kwargs[name] = unpack(table[name], f"{where}.{name}")
    return cls(**kwargs)


_ENVELOPE = frozenset({"v", "kind", "role", "id", "step"})


def decode(raw: bytes, expect: type | None = None) -> Message:
    """Decodes and validates ``raw``; ``expect`` restricts the kind. Raises CodecError."""
    if not isinstance(raw, bytes | bytearray | memoryview):
        raise CodecError(f"expected bytes, got {type(raw).__name__}")
    if len(raw) > MAX_MESSAGE_BYTES:
        raise CodecError(f"message of {len(raw)} bytes exceeds the limit {MAX_MESSAGE_BYTES}")
    try:
        table = msgpack.unpackb(bytes(raw), raw=False, strict_map_key=True, use_list=True)
    except Exception as err:  # msgpack raises many types for bad input
        raise CodecError(f"not msgpack: {type(err).__name__}: {err}") from None
    if not isinstance(table, dict):
        raise CodecError("expected a map at the top level")
    version = table.get("v")
    if version != SCHEMA_VERSION:
        raise CodecError(f"schema version {version!r}, expected {SCHEMA_VERSION}")
    kind = table.get("kind")
    cls = KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise CodecError(f"unknown kind {kind!r}")
    if expect is not None and cls is not expect:
        raise CodecError(f"kind {kind!r} where {expect.KIND!r} was expected")
    role = table.get("role")
    if role not in ROLES:
        raise CodecError(f"unknown role {role!r}")
    sender = _expect_int(table.get("id"), "id")
    step = _expect_int(table.get("step"), "step")
    if step < 0:
        raise CodecError(f"negative step {step}")
    body = _unpack_fields(cls, table, kind, _ENVELOPE)
    return Message(role=role, id=sender, step=step, body=body,
                   digest=hashlib.blake2b(raw, digest_size=16).digest())

