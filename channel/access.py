"""The medium accesses ``reservation`` and ``csma`` of the physical channel (pure: numpy, no
zenoh): the slot maps, reservations and carrier sense, run event by event in time order.
channel.physical describes both (its module docstring) and mixes :class:`MediumAccess` into
:class:`channel.physical.PhysicalChannel`, whose state (the frames waiting, the receptions and
transmissions on the medium, the generators) these methods work on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from uuvsim.codec import Packet

if TYPE_CHECKING:
    from channel.physical import _Reception

#: Tolerance (s) when a time falls on a step boundary.
TIME_EPS = 1e-9
#: What a ``reservation`` frame adds: its sender's next slots, a u16 (12 bits: the offset in
#: slots from this frame's first slot; 4 bits: how many slots).
RESERVATION_BYTES = 2
RESERVATION_OFFSET_LIMIT = 4095
RESERVATION_SLOTS_LIMIT = 15
#: A ``reservation`` or ``csma`` slot (by default) fits a settled plan's frame: the held moves
#: of an interval of H_max left out, every move sent within +-1 unit (2 bits), no correction,
#: and a reservation (frames of sim2 after its approach: 45-50 bytes, docs/results.md); a longer
#: frame takes more slots.
SETTLED_MOVE_BITS = 2
#: CSMA's binary exponential backoff: a frame first senses the medium 0..2^F - 1 slots after
#: it is made (F the first exponent: nodes that trigger in the same step would otherwise all
#: find it free at once), and after its n-th busy sense, once the sound it hears has passed,
#: 0..2^(n + B) - 1 slots later (B the busy exponent; n + B at most the last). Measured on
#: sim2-acoustic (docs/channel.md): larger windows trade collisions for late frames.
CSMA_FIRST_EXPONENT = 5
CSMA_BUSY_EXPONENT = 2
CSMA_MAX_EXPONENT = 7
#: CSMA's slot (s) by default with ``csma_backoff = "ordered"``: longer than twice the sound's
#: time between any two of sim2's nodes (5 m offsets: at most about 10 m, 7 ms), so that a node
#: hears the one a place before it before its own place comes; 12, 15 and 18 ms delivered
#: alike on sim2-acoustic-csma over 300 s (docs/channel.md).
CSMA_ORDERED_SLOT_S = 0.015
#: CSMA's slot (s) by default with ``csma_backoff = "random"``: of the slots measured on
#: sim2-acoustic over 300 s (30, 10, 5 and 2 ms, each with its best exponents), 5 ms delivered
#: most (docs/channel.md): about the sound's time over sim2's 5-10 m spacing.
CSMA_SLOT_S = 0.005
#: A reservation is drawn at random among this many free runs, the earliest ones (AIS's
#: candidate set has at least 4 slots): the first free one, taken by every node alike, keeps
#: nodes that trigger in the same step in the same slot, where none of them ever hears the
#: others' reservations. A fresh draw for every frame rather than AIS's keeping of a slot for
#: 3-7 frames: two nodes that collided keep colliding while they keep their slots (neither hears
#: the other), and the nodes that missed both reservations pile in; 8 rather than 4 parts the
#: nodes that choose at once where sim2's fleet turns its corner (docs/results.md).
RESERVATION_CANDIDATES = 8


@dataclass
class _Frame:
    """A broadcast handed to a ``reservation`` or ``csma`` modem and not on air yet."""

    sender: int
    packet: Packet             # what its receivers rebuild
    n_bytes: int
    airtime: float
    #: When it goes on air (reservation: its slot's start) or next senses the medium (csma).
    time: float
    #: reservation: its first slot and how many it takes; csma: the busy senses so far.
    slot: int = 0
    slots: int = 1
    attempts: int = 0
    #: csma ordered: the end of sound (s) its place counts from.
    quiet: float = 0.0


class MediumAccess:
    """The ``reservation`` and ``csma`` decisions of a PhysicalChannel (see the module
    docstring: a mixin over the channel's own state)."""

    def slots_for(self, airtime: float) -> int:
        """How many ``reservation`` slots a frame of ``airtime`` (s) takes, its guard included."""
        return max(1, math.ceil((airtime + self.cfg.guard_s) / self.slot_s - TIME_EPS))

    def _deadline(self, sent_step: int) -> float:
        """The latest time (s) a frame stamped ``sent_step`` may end and still be on time."""
        return (sent_step + self.t_max) * self.dt

    def _free(self, j: int, first: int, n: int) -> bool:
        """Whether slots first..first+n-1 are free in ``j``'s slot map (no claim of another)."""
        claims = self._claims[j]
        return all(claims.get(x, (j,))[0] == j for x in range(first, first + n))

    def _claimed_when(self, j: int, first: int, n: int) -> float:
        """When ``j`` last heard a claim of slots first..first+n-1 (-inf: never)."""
        claims = self._claims[j]
        return max((claims[x][1] for x in range(first, first + n) if x in claims),
                   default=-math.inf)

    def _pick(self, j: int, first: int, last: int, n: int) -> int:
        """A run of n slots starting in first..last for ``j``: one of the first
        :data:`RESERVATION_CANDIDATES` free in its map, drawn at random; where none is free,
        the least recently claimed (the first of those)."""
        candidates = range(first, max(first, last) + 1)
        free = [x for x in candidates if self._free(j, x, n)][:RESERVATION_CANDIDATES]
        if free:
            return free[int(self.mac_rngs[j].integers(len(free)))]
        return min(candidates, key=lambda x: self._claimed_when(j, x, n))

    def _first_slot(self, frame: _Frame) -> int:
        """The first slot of a waiting ``reservation`` frame: its sender's reservation where
        the sender's map still has it free, else (counted as rescheduled; or with no
        reservation to honour) a free run chosen as a reservation is, within T_max of the
        stamp."""
        j, n = frame.sender, frame.slots
        first = self._slot_at(frame.time)
        last = self._last_start(frame.packet.sent_step, n)
        reserved = self._reserved.pop(j, None)
        if reserved is not None and reserved[0] >= first:
            if self._free(j, reserved[0], n):
                return reserved[0]
            self._count(rescheduled=1)
        return self._pick(j, first, last, n)

    def _last_start(self, stamp: int, n: int) -> int:
        """The last slot a run of n slots may start in and still end within T_max steps of
        ``stamp``."""
        return math.floor((self._deadline(stamp) - n * self.slot_s) / self.slot_s + TIME_EPS)

    def _next_reservation(self, frame: _Frame) -> tuple[int, int] | None:
        """What the ``reservation`` frame going on air reserves for its sender's next one:
        a run of as many slots chosen by _pick from the step of its next broadcast (the stamp
        plus the interval) on, ending by T_max steps after that. None where it cannot be
        carried."""
        j, n = frame.sender, frame.slots
        p = frame.packet
        stamp = p.sent_step + p.interval
        first = max(self._slot_at(stamp * self.dt), frame.slot + n)
        choice = self._pick(j, first, self._last_start(stamp, n), n)
        if choice - frame.slot > RESERVATION_OFFSET_LIMIT or n > RESERVATION_SLOTS_LIMIT:
            return None
        self._reserved[j] = (choice, n)
        return choice, n

    def _slot_at(self, t: float) -> int:
        """The first slot starting at or after time ``t`` (s)."""
        return math.ceil(t / self.slot_s - TIME_EPS)

    def _run_access(self, k: int, until: float) -> None:
        """Runs ``reservation`` or ``csma`` up to ``until`` (s), in time order: every waiting
        frame whose time comes goes on air (or senses the medium), and every copy whose end
        comes is taken into its receiver's slot map; a copy ending when a frame starts is
        heard first. ``k``: the step whose positions are known (ranges)."""
        while True:
            frame = min((f for f in self._waiting.values() if f.time < until - TIME_EPS),
                        key=lambda f: (f.time, f.sender), default=None)
            t = math.inf if frame is None else frame.time
            heard = [r for r in self._receptions
                     if not r.heard and r.end <= min(t, until) + TIME_EPS]
            for r in sorted(heard, key=lambda r: (r.end, r.sender, r.receiver)):
                self._hear(r)
            if frame is None:
                if self._ordered:   # every sound ended by now, before its copies are pruned
                    for j in self.nodes:
                        self._quiet_at(j, until)
                return
            if self.cfg.mac == "reservation":
                del self._waiting[frame.sender]
                reserved = self._next_reservation(frame)
                self._launch(k, frame.sender, frame.packet, frame.n_bytes, frame.time,
                             frame.airtime, reserved)
            else:
                self._sense(k, frame)

    def _hear(self, r: _Reception) -> None:
        """Takes the reservation of copy ``r`` into its receiver's slot map where its modem
        decoded it (_decoded)."""
        r.heard = True
        if r.reserved is None or not self._decoded(r):
            return
        first, n = r.reserved
        claims = self._claims[r.receiver]
        for x in range(first, first + n):
            claims[x] = (r.sender, r.end)
        now = math.floor(r.end / self.slot_s)
        for x in [x for x in claims if x < now]:   # past slots
            del claims[x]

    def _decoded(self, r: _Reception) -> bool:
        """Whether ``r``'s receiver decoded it, once every sound that can overlap it is on
        air: in range, not lost, not overlapped by another sound or its own frame, and no bit
        error (a copy the graph does not carry draws its bit errors here, once)."""
        deaf, collided = self._overlaps(r)
        if r.lost or deaf or collided:
            return False
        return r.edge or self._heard_rng(r.sender, r.receiver).random() >= r.error_rate

    def _sense(self, k: int, frame: _Frame) -> None:
        """CSMA: ``frame``'s sender senses the medium at its time; free: on air (``ordered``:
        unless some sound ended since it took its place: its place after that end); busy: a
        backoff. Dropped as late where the next sense would end after T_max steps."""
        j, t = frame.sender, frame.time
        # the sound at j now: every copy arriving at j (its modem's receptions, kept while they
        # last), from any node in range, on the graph or not
        busy_until = max((r.end for r in self._receptions
                          if r.receiver == j and r.audible and r.start <= t + TIME_EPS
                          and t < r.end - TIME_EPS),
                         default=-math.inf)
        if busy_until == -math.inf:
            quiet = self._quiet_at(j, t) if self._ordered else -math.inf
            if quiet <= frame.quiet + TIME_EPS:
                del self._waiting[j]
                self._launch(k, j, frame.packet, frame.n_bytes, t, frame.airtime)
                return
            frame.quiet, frame.time = quiet, self._place(j, quiet, t)
        else:
            self._count(backoffs=1)
            frame.attempts += 1
            if self._ordered:   # its place once the sound has passed (and its sender is known)
                frame.quiet, frame.time = -math.inf, busy_until
            else:
                window = 2 ** min(frame.attempts + CSMA_BUSY_EXPONENT, CSMA_MAX_EXPONENT)
                frame.time = busy_until + int(self.mac_rngs[j].integers(window)) * self.slot_s
        if frame.time + frame.airtime > self._deadline(frame.packet.sent_step) + TIME_EPS:
            del self._waiting[j]
            self._drop(frame, "late", k + 1)

    def _quiet_at(self, j: int, t: float) -> float:
        """CSMA ordered: the last end of sound at ``j`` by time ``t`` (s), of a frame it heard
        (in range, on the graph or not) or of its own (0 before any); and, in time order, the
        sender of each it decoded (_decoded) or sent. Every sound that can overlap one ending
        by ``t`` is on air by then."""
        ends = self._ends[j]
        past = sorted((e for e in ends if e[0] <= t + TIME_EPS), key=lambda e: (e[0], e[1]))
        for end, sender, r in past:
            self._quiet[j] = max(self._quiet[j], end)
            if r is not None and not self._decoded(r):
                continue
            self._last_sender[j] = sender
        if past:
            self._ends[j] = [e for e in ends if e[0] > t + TIME_EPS]
        return self._quiet[j]

    def _place(self, j: int, quiet: float, t: float) -> float:
        """CSMA ordered: when ``j`` senses after the medium went quiet at ``quiet`` (s): at its
        place p after the sender of the last frame it decoded, p = (its index - that sender's
        - 1) mod N (the next in the fleet's order first, the sender itself last; before any,
        its index), at quiet + (p + m N) slots, m the first cycle at or after ``t``."""
        n = len(self.nodes)
        last = self._last_sender[j]
        after = self.nodes.index(last) if last in self.nodes else -1
        place = (self.nodes.index(j) - after - 1) % n
        start = quiet + self.cfg.guard_s
        cycles = max(0, math.ceil(((t - start) / self.slot_s - place) / n - TIME_EPS))
        return start + (place + cycles * n) * self.slot_s

    def _drop(self, frame: _Frame, outcome: str, k: int) -> None:
        """Settles every graph copy of a frame that never went on air (superseded, or late)."""
        for i in self.listeners[frame.sender]:
            self._count(sent=1)
            self._settle(frame.sender, i, frame.packet.sent_step, outcome, k)
