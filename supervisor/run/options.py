"""How ``supervisor up`` runs a scenario: the command line's flags as one object, for the
launcher, the fleet and supervisor.api."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from uuvsim import node


@dataclass(frozen=True)
class RunOptions:
    """The options of a run (``supervisor up``'s flags of the same names)."""

    #: An existing Zenoh router to use (--connect); None: the run's own, on loopback.
    connect: str | None = None
    #: The wall-clock deadline of every lockstep wait (s; --deadline).
    deadline_s: float = node.DEFAULT_DEADLINE_S
    #: Whether to write the Rerun recording run.rrd (--no-record: False).
    record: bool = True
    #: --realtime --speed X: the ocean ticks on the wall clock, X times real time; None:
    #: lockstep.
    realtime: float | None = None
    #: The credentials folder of a standalone router (--credentials), and mutual TLS (--tls
    #: CERT KEY CA) for --connect.
    credentials: Path | None = None
    tls: tuple[Path, Path, Path] | None = None
    #: The names of the processes to start here (--start; None: all of them).
    only: frozenset[str] | None = None
    #: Hold at step topics.PAUSE_STEP until ``supervisor resume`` (--paused).
    paused: bool = False
