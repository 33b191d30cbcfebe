"""The channel of a scenario's link model (``channel.model``): the paper's uniform delays
(channel.core) or the physical acoustic link (channel.physical, which builds on channel.core)."""

from __future__ import annotations

from channel.core import Channel, UniformChannel
from channel.physical import PhysicalChannel
from uuvsim.scenario import Scenario


def make(scenario: Scenario) -> Channel:
    """The channel of the scenario's link model."""
    if scenario.channel.model == "acoustic":
        return PhysicalChannel(scenario)
    return UniformChannel(scenario)
