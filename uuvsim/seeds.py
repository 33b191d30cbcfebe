"""The run's random streams: every generator is seeded from (the scenario's seed, a purpose,
ids), with one purpose number per use, all of them here. A run is then a pure function of
(scenario, seed) whatever the order things are drawn in, and a new use never changes the draws
of another.
"""

from __future__ import annotations

import numpy as np

#: ocean.plant: each follower's plant parameters (ids: the follower).
PERTURBATION = 1
#: ocean.plant: a follower's start drawn in the start box (ids: the follower).
INITIAL_STATE = 2
#: ocean.current: each component of the scenario's current (ids: its index). 3 until issue 23,
#: the links' number: the streams differed only because the virtual leader never receives
#: (SeedSequence pads with zeros, so component n's [seed, 3, n] was link (n, 0)'s [seed, 3, n,
#: 0]); a number of its own since (the currents' runs changed once, blessed with it).
CURRENT = 13
#: channel: each link j -> i (ids: j, i).
LINKS = 3
#: channel.physical: each node's own draws, the ALOHA jitter (ids: the node).
NODES = 4
#: channel.physical: the medium access of "reservation" and "csma": each node's choices and
#: backoffs (ids: the node), and whether a frame the graph does not carry was decoded by a
#: node's modem for its slot map (ids: sender, receiver).
MAC = 12
#: supervisor.studies.margin: the perturbed starts of the trigger-margin measurement (no ids).
MARGIN_STARTS = 11


def rng(seed: int, purpose: int, *ids: int) -> np.random.Generator:
    """The independent generator of (seed, purpose, ids)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, purpose, *ids])))
