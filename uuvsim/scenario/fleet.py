"""``[fleet]``: the followers, their offsets and starts, and the graph."""

from __future__ import annotations

from dataclasses import dataclass

from uuvsim.scenario.base import (
    LEADER_ID,
    ScenarioError,
    Vec2,
    Vec5,
)


@dataclass(frozen=True)
class Follower:
    """Follower UUV_i: its offset Delta_i from the leader (eq. 3) and optional start pose."""

    id: int
    offset: Vec5
    #: Initial eta; when omitted it is drawn (seeded) from the fleet's start box.
    initial_eta: Vec5 | None = None


@dataclass(frozen=True)
class FleetConfig:
    followers: tuple[Follower, ...]
    #: Directed edges [j, i]: UUV_i hears UUV_j (paper section 2.2). Node 0 is the leader.
    edges: tuple[tuple[int, int], ...]
    #: Box the initial positions are drawn from, on the surface (z = 0), at rest (paper sec. 4).
    initial_x: Vec2 = (-20.0, -5.0)
    initial_y: Vec2 = (40.0, 60.0)
    initial_psi: float = 0.0


def check_fleet(fleet: FleetConfig) -> None:
    ids = [f.id for f in fleet.followers]
    if not ids:
        raise ScenarioError("fleet.followers: at least one follower is needed")
    for n, i in enumerate(ids):
        if i <= LEADER_ID:
            raise ScenarioError(f"fleet.followers[{n}].id: follower ids start at 1, got {i}")
    if len(set(ids)) != len(ids):
        raise ScenarioError(f"fleet.followers: duplicate follower id in {ids}")
    nodes = {LEADER_ID, *ids}
    for n, (j, i) in enumerate(fleet.edges):
        if j not in nodes or i not in nodes:
            raise ScenarioError(f"fleet.edges[{n}]: edge [{j}, {i}] names a vehicle that "
                                f"does not exist (nodes are {sorted(nodes)})")
        if i == j:
            raise ScenarioError(f"fleet.edges[{n}]: self-loop [{j}, {i}]")
        if i == LEADER_ID:
            raise ScenarioError(f"fleet.edges[{n}]: the virtual leader hears nobody")
    if len(set(fleet.edges)) != len(fleet.edges):
        raise ScenarioError("fleet.edges: duplicate edge")
    reached, frontier = {LEADER_ID}, [LEADER_ID]
    while frontier:
        j = frontier.pop()
        for s, i in fleet.edges:
            if s == j and i not in reached:
                reached.add(i)
                frontier.append(i)
    missing = sorted(nodes - reached)
    if missing:
        raise ScenarioError(f"fleet.edges: no directed spanning tree rooted at the leader: "
                            f"followers {missing} are not reachable from node 0")
    for name in ("initial_x", "initial_y"):
        lo, hi = getattr(fleet, name)
        if lo > hi:
            raise ScenarioError(f"fleet.{name}: lower bound {lo} above upper bound {hi}")
