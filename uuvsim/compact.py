"""The compact on-the-wire prediction packet of the acoustic link model (pure: numpy, struct).

The uniform channel carries :class:`~uuvsim.codec.Packet` as it is, float64 (its size:
:func:`float64_bytes`). Over the acoustic model a packet goes as a modem frame of a few dozen
bytes, whose length sets its airtime. What is sent (little-endian):

- a 5-byte header: sender (u8), ``sent_step`` modulo 2^16 (u16: the receiver takes the latest
  step at or before its own with that residue, so delays up to 65535 steps are read back
  exactly), ``interval`` (u8), flags (u8; bit 0: a relayed leader packet follows; bit 1:
  "held", the moves of steps 1..H-1, H the interval, are zero and not sent; bit 2: corrections
  of eta follow);
- eta(0 | t): the sender's pose when it sent, 5 x int32: positions in units of
  :data:`POSITION_LSB_M`, angles of :data:`ANGLE_LSB_RAD` (range about +-214 km, +-341 turns);
- nu(0 | t), 5 x int16 in units of :data:`VELOCITY_LSB` (m/s, rad/s; range +-3.2767);
- the plan's moves nu(s) - nu(s-1), s = 1..N-1 (from s = H with the held flag), each quantised
  to an integer in [-127, 127] units of dnu_max / 126 per component (the outer NMPC bounds
  each step's change by dnu_max, eq. 19) with error feedback (each difference is taken from
  the value the receiver rebuilds, so the rounding does not add up: every nu(s) is within half
  a unit of the plan), and packed: a width w_c in bits per component (5 nibbles in 3 bytes;
  w_c = 0 when every move of that component is 0, else the fewest bits that hold its moves in
  two's complement, at most 8), then the moves step by step, w_c bits each, least significant
  bit first, padded to a byte. The packing is lossless: the receiver gets exactly the integers
  a fixed int8 per move would carry, in fewer bytes (a plan that settles has most of its
  moves 0, and the held moves of an interval always are);
- with the corrections flag, a bitmap of ceil(N / 8) bytes, bit s - 1 set when a correction of
  eta(s) follows, and the corrections, 5 x int16 each: positions in :data:`CORRECTION_LSB_M`,
  angles in :data:`CORRECTION_LSB_RAD` (range +-3.2767 m, +-0.32767 rad);
- with the relay flag, the leader's packet in the same form (no relay of its own).

The receiver rebuilds eta(s | t) from eta(0 | t) with the outer loop's own prediction model f1,
eta(s) = eta(s-1) + T J(eta(s-1)) nu(s-1) (eq. 17), plus the correction where one is sent. The
sender runs the same reconstruction and sends a correction wherever the rebuilt eta(s) is more
than :data:`CORRECTION_THRESHOLD_M` or :data:`CORRECTION_THRESHOLD_RAD` off its own, so no
rebuilt pose is ever further off than that (plus half a unit). A follower's prediction obeys f1,
so only the rounding of nu drifts it and it needs few corrections; the leader's reference does
not obey f1 where its path turns a corner (the pitch jumps where the spiral meets the line), and
gets a correction there. For N = 15: 38 bytes plus the moves (at most 73 bytes of them, every
move of every component at 8 bits, and 10 per correction), against 1245 as float64 (measured
sizes: docs/results.md).
"""

from __future__ import annotations

import struct

import numpy as np

from uuvsim import model
from uuvsim.codec import Packet

#: Resolution of the positions of eta(0) (m), its angles (rad), and of nu(0) (m/s, rad/s).
POSITION_LSB_M = 1e-4
ANGLE_LSB_RAD = 1e-6
VELOCITY_LSB = 1e-4
#: The largest |nu| component a packet can carry (m/s or rad/s).
NU_LIMIT = 32767 * VELOCITY_LSB
#: Units of the corrections of eta(s), and how far off a rebuilt eta(s) may be before one is sent.
CORRECTION_LSB_M = 1e-4
CORRECTION_LSB_RAD = 1e-5
CORRECTION_THRESHOLD_M = 5e-3
CORRECTION_THRESHOLD_RAD = 1e-3
#: dnu_max spans this many units of the int8 differences (127 leaves half a unit for the
#: error feedback).
DELTA_STEPS = 126
#: The largest interval (steps) and sender id the header can carry (one byte each).
INTERVAL_LIMIT = 255
ID_LIMIT = 255
_HEADER = struct.Struct("<BHBB")
_POSE = struct.Struct("<5i")
_NU0 = struct.Struct("<5h")
_RELAY = 0x01
_HELD = 0x02
_CORRECTED = 0x04
#: Bytes of the five 4-bit move widths, and the widest move (bits: an int8).
_WIDTH_BYTES = 3
MOVE_BITS = 8
_POSE_LSB = np.array([POSITION_LSB_M] * 3 + [ANGLE_LSB_RAD] * 2)
_CORRECTION_LSB = np.array([CORRECTION_LSB_M] * 3 + [CORRECTION_LSB_RAD] * 2)
_THRESHOLD = np.array([CORRECTION_THRESHOLD_M] * 3 + [CORRECTION_THRESHOLD_RAD] * 2)
_CORRECTION = struct.Struct("<5h")
_INT32 = 2 ** 31 - 1


class CompactError(ValueError):
    """A packet that the compact format cannot carry (a value out of its range)."""


def size(horizon: int, relay: bool = False, corrections: int = 0, moves: int | None = None,
         width: int = MOVE_BITS) -> int:
    """Bytes of a compact packet of horizon N: ``moves`` steps of the plan sent (N - 1 when
    None) with every component at ``width`` bits (0: every move zero), ``corrections``
    corrections of eta, and a relayed leader packet of that shape when ``relay``."""
    moves = horizon - 1 if moves is None else moves
    one = (_HEADER.size + _POSE.size + _NU0.size + _WIDTH_BYTES
           + (model.DOF * width * moves + 7) // 8)
    own = one + (_bitmap(horizon) + _CORRECTION.size * corrections if corrections else 0)
    return own + (one if relay else 0)


def _bitmap(horizon: int) -> int:
    return (horizon + 7) // 8


def _width(column: np.ndarray) -> int:
    """The fewest bits that hold every integer of ``column`` in two's complement (0: all 0)."""
    top = int(max(column.max(initial=0), -column.min(initial=0) - 1))
    return 0 if not column.any() else top.bit_length() + 1


def _pack(moves: np.ndarray, widths: list[int]) -> bytes:
    """The moves (steps x DOF integers) step by step, component c in widths[c] bits."""
    acc, n = 0, 0
    for row in moves:
        for c, w in enumerate(widths):
            if w:
                acc |= (int(row[c]) & ((1 << w) - 1)) << n
                n += w
    return acc.to_bytes((n + 7) // 8, "little")


def _unpack(frame: bytes, at: int, steps: int, widths: list[int]) -> tuple[np.ndarray, int]:
    """The inverse of _pack, from ``frame[at:]``: the moves and the offset after them."""
    n_bytes = (steps * sum(widths) + 7) // 8
    if len(frame) - at < n_bytes:
        raise CompactError(f"frame too short for {steps} moves of {sum(widths)} bits")
    acc = int.from_bytes(frame[at:at + n_bytes], "little")
    out = np.zeros((steps, model.DOF), dtype=np.int64)
    n = 0
    for s in range(steps):
        for c, w in enumerate(widths):
            if w:
                v = acc >> n & ((1 << w) - 1)
                out[s, c] = v - (1 << w) if v >> (w - 1) else v
                n += w
    return out, at + n_bytes


def _pack_widths(widths: list[int]) -> bytes:
    """The five widths as nibbles, component c in nibble c (low nibble first)."""
    v = sum(w << (4 * c) for c, w in enumerate(widths))
    return v.to_bytes(_WIDTH_BYTES, "little")


def _unpack_widths(raw: bytes) -> list[int]:
    v = int.from_bytes(raw, "little")
    widths = [v >> (4 * c) & 0xF for c in range(model.DOF)]
    if any(w > MOVE_BITS for w in widths) or v >> (4 * model.DOF):
        raise CompactError(f"move widths {widths}: at most {MOVE_BITS} bits each")
    return widths


def float64_bytes(packet: Packet) -> int:
    """Bytes of the packet as the uniform model carries it: its arrays as float64 and the same
    5-byte header (plus the relayed leader packet's)."""
    own = _HEADER.size + 8 * (packet.eta.size + packet.nu.size)
    return own + (float64_bytes(packet.leader) if packet.leader is not None else 0)


def _quantise(values: np.ndarray, lsb, limit: int, what: str, sender: int) -> np.ndarray:
    q = np.rint(np.asarray(values) / lsb)
    if np.any(np.abs(q) > limit):
        raise CompactError(f"packet of {sender}: {what} {np.asarray(values).tolist()} out of the "
                           f"compact format's range (+-{limit} x {lsb})")
    return q.astype(np.int64)


def _rebuild_nu(nu0_units: np.ndarray, deltas: np.ndarray, delta_lsb: np.ndarray) -> np.ndarray:
    """nu(s), s = 0..N-1, as the receiver rebuilds it from nu(0) (in units) and the differences."""
    nu0 = np.asarray(nu0_units, dtype=float) * VELOCITY_LSB
    return np.vstack([nu0, nu0 + np.cumsum(deltas * delta_lsb, axis=0)])


class CompactCodec:
    """Encodes and rebuilds the prediction packets of one scenario: horizon N, period T (s)
    and the outer loop's dnu_max (which sets the units of the differences)."""

    def __init__(self, horizon: int, dt: float, dnu_max):
        self.horizon, self.dt = horizon, dt
        self.delta_lsb = np.asarray(dnu_max, dtype=float) / DELTA_STEPS
        #: The shortest frame: no move, no correction.
        self.min_bytes = size(horizon, moves=0)

    def encode(self, packet: Packet) -> bytes:
        """The modem frame of ``packet`` (see the module docstring)."""
        if not 0 <= packet.sender <= ID_LIMIT or not 1 <= packet.interval <= INTERVAL_LIMIT:
            raise CompactError(f"packet of {packet.sender}: sender or interval "
                               f"{packet.interval} out of range")
        if packet.nu.shape[0] != self.horizon or packet.eta.shape[0] != self.horizon + 1:
            raise CompactError(f"packet of {packet.sender}: horizon {packet.nu.shape[0]}, "
                               f"expected {self.horizon}")
        pose = _quantise(packet.eta[0], _POSE_LSB, _INT32, "eta(0)", packet.sender)
        nu0 = _quantise(packet.nu[0], VELOCITY_LSB, 32767, "nu(0)", packet.sender)
        # error feedback: each difference from nu(s - 1) as the receiver rebuilds it
        # (_rebuild_nu: nu(0) plus the running sum of the differences, summed as it sums them)
        nu0_rebuilt, summed = nu0 * VELOCITY_LSB, np.zeros(model.DOF)
        deltas = np.empty((self.horizon - 1, model.DOF), dtype=np.int64)
        for s in range(1, self.horizon):
            deltas[s - 1] = _quantise(packet.nu[s] - (nu0_rebuilt + summed), self.delta_lsb, 127,
                                      f"nu({s}) - nu({s - 1})", packet.sender)
            summed = summed + deltas[s - 1] * self.delta_lsb
        nu = _rebuild_nu(nu0, deltas, self.delta_lsb)
        eta = pose * _POSE_LSB
        bits, corrections = 0, []
        for s in range(1, self.horizon + 1):   # the receiver's f1, corrected where it drifts
            eta = np.array(model.euler_eta(eta, nu[s - 1], self.dt))
            off = packet.eta[s] - eta
            if np.any(np.abs(off) > _THRESHOLD):
                q = _quantise(off, _CORRECTION_LSB, 32767, f"the correction of eta({s})",
                              packet.sender)
                eta = eta + q * _CORRECTION_LSB
                bits |= 1 << (s - 1)
                corrections.append(_CORRECTION.pack(*q))
        held = self._held_moves(packet.interval)
        flags = ((_RELAY if packet.leader is not None else 0)
                 | (_HELD if held and not deltas[:held].any() else 0)
                 | (_CORRECTED if bits else 0))
        sent = deltas[held:] if flags & _HELD else deltas
        widths = [_width(sent[:, c]) for c in range(model.DOF)]
        out = (_HEADER.pack(packet.sender, packet.sent_step % 65536, packet.interval, flags)
               + _POSE.pack(*pose) + _NU0.pack(*nu0) + _pack_widths(widths)
               + _pack(sent, widths))
        if bits:
            out += bits.to_bytes(_bitmap(self.horizon), "little") + b"".join(corrections)
        if packet.leader is not None:
            if packet.leader.leader is not None:
                raise CompactError("a relayed packet carries no relay of its own")
            out += self.encode(packet.leader)
        return out

    def _held_moves(self, interval: int) -> int:
        """How many moves (of steps 1..) a held interval H leaves out: H - 1, within N - 1."""
        return min(interval, self.horizon) - 1

    def decode(self, frame: bytes, step: int) -> Packet:
        """The packet a receiver rebuilds at ``step`` from ``frame``."""
        packet, used = self._decode_one(frame, 0, step, relayed=False)
        if used != len(frame):
            raise CompactError(f"frame of {len(frame)} bytes: {len(frame) - used} left over")
        return packet

    def _decode_one(self, frame: bytes, at: int, step: int,
                    relayed: bool) -> tuple[Packet, int]:
        if len(frame) - at < self.min_bytes:
            raise CompactError(f"frame too short: {len(frame) - at} bytes, expected at least "
                               f"{self.min_bytes}")
        sender, residue, interval, flags = _HEADER.unpack_from(frame, at)
        at += _HEADER.size
        if flags & ~(_RELAY | _HELD | _CORRECTED):
            raise CompactError(f"flags {flags:#x}: unknown bits")
        eta0 = np.array(_POSE.unpack_from(frame, at), dtype=float) * _POSE_LSB
        at += _POSE.size
        nu0_units = np.array(_NU0.unpack_from(frame, at), dtype=np.int64)
        at += _NU0.size
        widths = _unpack_widths(frame[at:at + _WIDTH_BYTES])
        at += _WIDTH_BYTES
        held = self._held_moves(interval) if flags & _HELD else 0
        sent, at = _unpack(frame, at, self.horizon - 1 - held, widths)
        deltas = np.vstack([np.zeros((held, model.DOF), dtype=np.int64), sent])
        nu = _rebuild_nu(nu0_units, deltas, self.delta_lsb)
        bits = 0
        if flags & _CORRECTED:
            nb = _bitmap(self.horizon)
            if len(frame) - at < nb:
                raise CompactError("frame too short for its correction bitmap")
            bits = int.from_bytes(frame[at:at + nb], "little")
            at += nb
            if not bits or bits >> self.horizon:
                raise CompactError(f"correction bitmap {bits:#x}: none, or steps beyond the "
                                   f"horizon")
        if len(frame) - at < _CORRECTION.size * bits.bit_count():
            raise CompactError(f"frame too short for {bits.bit_count()} corrections")
        eta = np.empty((self.horizon + 1, model.DOF))
        eta[0] = eta0
        for s in range(1, self.horizon + 1):
            eta[s] = model.euler_eta(eta[s - 1], nu[s - 1], self.dt)
            if bits >> (s - 1) & 1:
                eta[s] += np.array(_CORRECTION.unpack_from(frame, at)) * _CORRECTION_LSB
                at += _CORRECTION.size
        leader = None
        if flags & _RELAY:
            if relayed:
                raise CompactError("a relayed packet carries no relay of its own")
            leader, at = self._decode_one(frame, at, step, relayed=True)
        sent_step = step - ((step - residue) % 65536)
        return Packet(sender=sender, sent_step=sent_step, interval=interval, eta=eta, nu=nu,
                      leader=leader), at


def check_fits(scenario) -> None:
    """Whether every packet of a run of ``scenario`` (a uuvsim.scenario.Scenario) fits the
    frame's ranges; ValueError naming the scenario key that does not."""
    c = scenario.controller
    if max(c.nu_max) > NU_LIMIT:
        raise ValueError(f"controller.nu_max: the compact packet carries |nu| up to "
                         f"{NU_LIMIT:g}, got {max(c.nu_max)}")
    for where, value in (("controller.h_max", c.h_max),
                         ("leader.broadcast_every", scenario.leader.broadcast_every)):
        if value > INTERVAL_LIMIT:
            raise ValueError(f"{where}: the compact packet carries intervals up to "
                             f"{INTERVAL_LIMIT}, got {value}")
    if max(scenario.follower_ids) > ID_LIMIT:
        raise ValueError(f"fleet.followers: the compact packet carries ids up to {ID_LIMIT}")
