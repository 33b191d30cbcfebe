"""Who takes part in step k, and what each vehicle fault does to it: the one home of the rules
that the processes (the ocean and the channel, through uuvsim.node.Membership; the supervisor
carries the faults out by signal, supervisor.run.fleet) and the in-process runner
(:meth:`Members.fault`) both follow. Pure: no zenoh.

Every vehicle of the scenario is a member from the run's first step. One that leaves (its
process exits or is killed, or it misses a deadline: hung) is no member until it joins again;
one that (re)joins takes part from :func:`join_step` of the step it asked at, JOIN_MARGIN steps
later, so that the channel hears of it before its first packet. What each fault does
(docs/running.md, "Faults"):

- ``kill``: it leaves (KILLED); its plant drifts under ``plant.silent_thrust``;
- ``restart``: it leaves, and joins again (RESTARTED) as a new process, a fresh controller from
  the true state with no neighbour information;
- ``stop``: a member hangs past the deadline: one deadline miss, it leaves (HUNG) while its
  controller is frozen;
- ``cont``: a hung vehicle joins again (FELL_BEHIND), its controller starting over as one that
  fell behind (DrmpcController.rejoin).

A channel ``outage`` acts on links, not on members (channel.core).
"""

from __future__ import annotations

from dataclasses import dataclass

from uuvsim import topics

#: The faults that act on a vehicle, in the order the command line lists them.
VEHICLE_FAULTS = ("kill", "restart", "stop", "cont")
#: Membership events.
LEFT, JOINED = "left", "joined"
#: What a fault does to the vehicle's controller (FaultEffect.controller).
NEW_CONTROLLER, REJOIN = "new", "rejoin"


def join_step(asked_at: int) -> int:
    """The step a vehicle that asks to (re)join at step ``asked_at`` takes part from."""
    return asked_at + topics.JOIN_MARGIN


@dataclass(frozen=True)
class Change:
    """A membership event: vehicle ``target`` left at ``step`` (LEFT) or takes part again from
    it (JOINED); ``cause``: topics.EXITED, KILLED, HUNG, RESTARTED or FELL_BEHIND."""

    step: int
    event: str
    target: int
    cause: str


@dataclass(frozen=True)
class FaultEffect:
    """What one vehicle fault did: its membership changes, what becomes of its controller
    (NEW_CONTROLLER, REJOIN, or None: untouched), and whether it was a deadline miss."""

    changes: tuple[Change, ...] = ()
    controller: str | None = None
    deadline_miss: bool = False


class Members:
    """The members of a run: each vehicle's join step, those that left since, and those of
    them that left hung (a deadline miss: alive, and may come back)."""

    def __init__(self, ids, start_step: int = 0):
        self.join_step: dict[int, int] = {i: start_step for i in ids}
        self.left: set[int] = set()
        self.hung: set[int] = set()

    def leave(self, i: int, k: int, cause: str) -> Change | None:
        """Vehicle i leaves at step k; the change to announce, or None if it was no member
        (nor about to join) already, or is not of this run."""
        if i not in self.join_step or i in self.left:
            return None
        self.left.add(i)
        if cause == topics.HUNG:
            self.hung.add(i)
        return Change(k, LEFT, i, cause)

    def join(self, i: int, step: int, cause: str) -> Change:
        """Vehicle i takes part again from ``step`` (a :func:`join_step`)."""
        self.join_step[i] = step
        self.left.discard(i)
        self.hung.discard(i)
        return Change(step, JOINED, i, cause)

    def member(self, i: int, k: int) -> bool:
        """Whether vehicle i takes part in step k."""
        start = self.join_step.get(i)
        return start is not None and k >= start and i not in self.left

    def at(self, k: int) -> set[int]:
        """The vehicles that take part in step k."""
        return {i for i in self.join_step if self.member(i, k)}

    def fault(self, action: str, i: int, k: int) -> FaultEffect:
        """Carries out the vehicle fault ``action`` on i at step k, as the processes do (the
        module's docstring). The faults of a step land before its joins, as the ocean holds the
        clock for them before it opens the step: a stop hangs a vehicle that took part in the
        step before."""
        if action in ("kill", "restart"):
            left = self.leave(i, k, topics.KILLED)
            self.hung.discard(i)
            changes = () if left is None else (left,)
            if action == "kill":
                return FaultEffect(changes)
            return FaultEffect((*changes, self.join(i, join_step(k), topics.RESTARTED)),
                               NEW_CONTROLLER)
        if action == "stop":
            if not self.member(i, max(k - 1, 0)):
                return FaultEffect()
            return FaultEffect((self.leave(i, k, topics.HUNG),), deadline_miss=True)
        if action == "cont":
            if i not in self.hung:
                return FaultEffect()
            return FaultEffect((self.join(i, join_step(k), topics.FELL_BEHIND),), REJOIN)
        raise ValueError(f"unknown vehicle fault {action!r} (one of "
                         f"{', '.join(VEHICLE_FAULTS)})")
