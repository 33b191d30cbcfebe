"""Who takes part in step k: the membership rules the processes (the ocean and the channel,
through uuvsim.node.Membership) and the in-process runner both follow (pure: no zenoh).

Every vehicle of the scenario is a member from the run's first step. One that leaves (its
process exits or is killed, or it misses a deadline: hung) is no member until it joins again;
one that (re)joins takes part from :func:`join_step` of the step it asked at, JOIN_MARGIN steps
later, so that the channel hears of it before its first packet. What each fault does
(docs/running.md, "Faults"): ``kill`` leaves; ``restart`` leaves and joins again from the true
state with no neighbour information; ``stop`` leaves as hung (a deadline miss) while its
controller is frozen; ``cont`` joins again, the controller starting over as one that fell
behind.
"""

from __future__ import annotations

from uuvsim import topics


def join_step(asked_at: int) -> int:
    """The step a vehicle that asks to (re)join at step ``asked_at`` takes part from."""
    return asked_at + topics.JOIN_MARGIN


class Members:
    """The members of a run: each vehicle's join step and those that left since."""

    def __init__(self, ids, start_step: int = 0):
        self.join_step: dict[int, int] = {i: start_step for i in ids}
        self.left: set[int] = set()

    def leave(self, i: int) -> bool:
        """Vehicle i leaves; whether it was a member (or about to join) until now, so that its
        departure is to be announced."""
        if i not in self.join_step or i in self.left:
            return False
        self.left.add(i)
        return True

    def join(self, i: int, step: int) -> None:
        """Vehicle i takes part again from ``step`` (a :func:`join_step`)."""
        self.join_step[i] = step
        self.left.discard(i)

    def member(self, i: int, k: int) -> bool:
        """Whether vehicle i takes part in step k."""
        start = self.join_step.get(i)
        return start is not None and k >= start and i not in self.left

    def at(self, k: int) -> set[int]:
        """The vehicles that take part in step k."""
        return {i for i in self.join_step if self.member(i, k)}
