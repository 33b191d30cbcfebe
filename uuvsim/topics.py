"""Every stream of the co-simulation, its key expression, its message kind and who may send it.

Keys are namespaced by run id: ``uuvf/<run>/<stream>[/<id>]`` (docs/architecture.md section
5), so parallel runs on one machine never see each other. For a per-vehicle stream the id in
the key is the vehicle the message is about, and the envelope's ``id`` must equal it; a
receiver checks both that and the sender's role (:func:`check`). Nothing here imports zenoh.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from uuvsim import codec
from uuvsim.scenario import LEADER_ID

PREFIX = "uuvf"
_RUN_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


@dataclass(frozen=True)
class Stream:
    name: str
    kind: type
    roles: tuple[str, ...]
    #: True: the key ends in a vehicle id (``state/3``); False: one key for the run.
    per_id: bool
    #: True: the key ends in the sender's role and id (``health/vehicle/3``), so that the
    #: router's access control can tell whose it is.
    by_sender: bool = False


STATE = Stream("state", codec.State, ("ocean",), True)
COMMAND = Stream("cmd", codec.Command, ("vehicle",), True)
TX = Stream("tx", codec.Tx, ("vehicle", "leader"), True)
INBOX = Stream("rx", codec.Inbox, ("channel",), True)
TELEMETRY = Stream("telemetry", codec.Telemetry, ("vehicle",), True)
#: The step the ocean has begun, every step (the leader and the channel pace themselves by it;
#: a vehicle learns the ocean's step from its ``state/i``, stamped with it).
CLOCK = Stream("clock", codec.Clock, ("ocean",), False)
#: While the ocean holds the clock (a fault, a restart), its last step, repeated every
#: ``ocean.node.CLOCK_REPEAT_S``: a vehicle whose session was reset during a hang, and so missed
#: the states since, learns from it that it fell behind. Nothing is sent on it otherwise.
HELD = Stream("held", codec.Clock, ("ocean",), False)
PLANT = Stream("plant", codec.PlantTruth, ("ocean",), False)
CHANNEL = Stream("channel", codec.ChannelReport, ("channel",), False)
#: Every process's running count of rejected messages, under its own role and id.
HEALTH = Stream("health", codec.Health, ("ocean", "leader", "channel", "vehicle"), False,
                by_sender=True)
#: The supervisor's orders to processes and the ocean's membership announcements, under the
#: sender's role and id: the router lets each login put only its own, so the role a receiver
#: acts on is the one the router authenticated, not the one the envelope claims.
CONTROL = Stream("control", codec.Control, ("supervisor", "ocean"), False, by_sender=True)
#: The control stream's actions. The supervisor's: FAULT_DONE (the fault it registered for
#: step ``value`` is carried out: the ocean opens the step) and INCARNATION (vehicle ``target``'s
#: new process is PID ``value``, of role ``text``). The ocean's membership announcements:
#: ANNOUNCE_LEFT and ANNOUNCE_JOIN (vehicle ``target`` left at, or takes part from, step
#: ``value``; the cause in ``text``).
FAULT_DONE, INCARNATION = "done", "incarnation"
ANNOUNCE_LEFT, ANNOUNCE_JOIN = "left", "join"
STREAMS = (STATE, COMMAND, TX, INBOX, TELEMETRY, CLOCK, HELD, PLANT, CHANNEL, HEALTH, CONTROL)
_BY_NAME = {s.name: s for s in STREAMS}
#: Liveliness tokens: ``uuvf/<run>/alive/<role>/<id>/<incarnation>``.
ALIVE = "alive"
#: Queryables: the supervisor answers fault commands; the ocean and channel agree join steps;
#: the supervisor asks the ocean to hold the clock for a vehicle it is about to restart.
SUPERVISOR_QUERY = "supervisor"
JOIN_QUERY = "join"
HOLD_QUERY = "hold"
#: The supervisor registers a fault it will carry out at a step (the ocean holds the clock
#: there until the supervisor's ``control`` "done" for that step).
FAULT_QUERY = "fault"
#: A (re)joining vehicle takes part from this many steps after the ocean's current step (so
#: that the channel hears of it in time).
JOIN_MARGIN = 5
#: A run started with ``supervisor up --paused`` holds its clock at this step (the fleet has
#: done step 0) until ``supervisor resume``: faults can be scheduled before anything moves.
PAUSE_STEP = 1
#: Why a vehicle left or joined the run (``control`` "left" / "joined", summary "membership").
EXITED, KILLED, HUNG = "exited", "killed", "hang past the deadline"
RESTARTED, FELL_BEHIND = "restarted", "fell behind"


def join_query(ident: int) -> str:
    """Vehicle ``ident``'s join query, ``join/<ident>``: keyed by the asker, so that the router
    lets only vehicle ``ident``'s login ask it (uuvsim.access), and nobody asks for another."""
    return f"{JOIN_QUERY}/{ident}"


def query_fields(parameters: str) -> dict[str, str]:
    """The ``key=value`` pairs of a query's parameters (``id=2&cause=restarted``)."""
    return dict(p.split("=", 1) for p in parameters.split("&") if "=" in p)


def check_run_id(run: str) -> str:
    if not _RUN_ID.match(run):
        raise ValueError(f"run id {run!r}: use 1-64 letters, digits, '_', '-' or '.'")
    return run


class Keys:
    """Key expressions of one run."""

    def __init__(self, run: str):
        self.run = check_run_id(run)
        self.base = f"{PREFIX}/{run}"

    def key(self, stream: Stream, ident: int | None = None,
            sender: tuple[str, int] | None = None) -> str:
        """The key of ``stream`` (for vehicle ``ident``; sent by ``sender`` = (role, id))."""
        if stream.per_id != (ident is not None):
            raise ValueError(f"stream {stream.name}: per_id={stream.per_id}, ident={ident}")
        if stream.by_sender != (sender is not None):
            raise ValueError(f"stream {stream.name}: by_sender={stream.by_sender}, "
                             f"sender={sender}")
        if sender is not None:
            return f"{self.base}/{stream.name}/{sender[0]}/{sender[1]}"
        return f"{self.base}/{stream.name}" + (f"/{ident}" if ident is not None else "")

    def all(self, stream: Stream) -> str:
        """The key expression matching every key of ``stream``."""
        if stream.by_sender:
            return f"{self.base}/{stream.name}/*/*"
        return f"{self.base}/{stream.name}" + ("/*" if stream.per_id else "")

    def alive(self, role: str = "*", ident: int | str = "*", incarnation: str = "*") -> str:
        return f"{self.base}/{ALIVE}/{role}/{ident}/{incarnation}"

    def query(self, name: str) -> str:
        return f"{self.base}/{name}"

    def parse(self, key: str) -> tuple[Stream, int | None]:
        """The stream and id of a key of this run; ValueError for anything else (see
        :meth:`sender` for the sender in a ``by_sender`` key)."""
        if not key.startswith(self.base + "/"):
            raise ValueError(f"key {key!r} is not in run {self.run!r}")
        parts = key[len(self.base) + 1:].split("/")
        stream = _BY_NAME.get(parts[0])
        if stream is None:
            raise ValueError(f"key {key!r}: unknown stream")
        if stream.per_id:
            if len(parts) != 2 or not parts[1].isdigit() or len(parts[1]) > 6:
                raise ValueError(f"key {key!r}: expected {stream.name}/<id>")
            return stream, int(parts[1])
        if stream.by_sender:
            self.sender(key)
            return stream, None
        if len(parts) != 1:
            raise ValueError(f"key {key!r}: unexpected suffix")
        return stream, None


    def sender(self, key: str) -> tuple[str, int]:
        """(role, id) at the end of a ``by_sender`` key; ValueError for anything else."""
        parts = key[len(self.base) + 1:].split("/")
        if (len(parts) != 3 or parts[1] not in codec.ROLES or not parts[2].isdigit()
                or len(parts[2]) > 6):
            raise ValueError(f"key {key!r}: expected {parts[0]}/<role>/<id>")
        return parts[1], int(parts[2])


def sender_role(stream: Stream, ident: int | None) -> str | None:
    """The role the router lets put on a per-id ``stream`` key of vehicle ``ident``
    (uuvsim.access): ``tx/0`` is the leader's, every other ``tx/<i>`` vehicle i's; None for a
    stream whose key names its sender (``by_sender``) or that has one role only."""
    if stream is TX and ident is not None:
        return "leader" if ident == LEADER_ID else "vehicle"
    return None


def check(stream: Stream, ident: int | None, message: codec.Message) -> None:
    """Raises CodecError unless ``message`` may travel on ``stream``: its kind, and a sender
    (role and id) that the key it came on, which the router authenticated, allows
    (codec.SpoofedError where it does not)."""
    if not isinstance(message.body, stream.kind):
        raise codec.CodecError(f"{stream.name}: kind {message.kind!r} does not belong here")
    if message.role not in stream.roles:
        raise codec.SpoofedError(f"{stream.name}: role {message.role!r} may not send here "
                               f"(spoofed)")
    role = sender_role(stream, ident)
    if role is not None and message.role != role:
        raise codec.SpoofedError(f"{stream.name}/{ident}: role {message.role!r} where the key "
                               f"is {role!r}'s (spoofed)")
    if ident is not None and message.id != ident:
        raise codec.SpoofedError(f"{stream.name}/{ident}: sender id {message.id} does not "
                               f"match the key (spoofed)")
