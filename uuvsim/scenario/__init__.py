"""Scenarios: TOML files loaded into frozen, typed dataclasses by a strict loader.

Every parameter of a run lives in its scenario file, once. An unknown key, a value of the wrong
type or a bad value raises :class:`ScenarioError`, whose message names the file, the key and the
problem. ``load("sim2")`` finds a scenario shipped with the package; ``load("my/run.toml")`` a
file of the user's; ``load(..., settings={"controller.hbar": 2.0})`` lays the command line's
``--set KEY=VALUE`` over it. A run writes the scenario it ran, resolved, as ``scenario.json``
(:func:`write_json`), which ``load`` reads back as it reads a TOML file.

One schema module per subsystem (``controller``, ``plant``, ``channel``, ``ocean``, ``leader``,
``fleet``, ``faults``; ``run`` the whole, checked together) and the loader (``loader``); their
public names are all here.
"""

from uuvsim.scenario.base import (
                                  JOINT_TOLERANCE_M,
                                  LEADER_ID,
                                  SOLVERS,
                                  ScenarioError,
                                  Solver,
                                  Vec2,
                                  Vec3,
                                  Vec5,
)
from uuvsim.scenario.channel import AcousticConfig, ChannelConfig
from uuvsim.scenario.controller import ControllerConfig, FesoConfig, TuningConfig
from uuvsim.scenario.faults import Fault
from uuvsim.scenario.fleet import FleetConfig, Follower
from uuvsim.scenario.leader import LeaderConfig, Segment
from uuvsim.scenario.loader import (
                                  SET_SOURCE,
                                  from_dict,
                                  load,
                                  parse_setting,
                                  resolve,
                                  shipped,
                                  to_dict,
                                  with_faults,
                                  with_overrides,
                                  write_json,
)
from uuvsim.scenario.ocean import (
                                  TIDAL_PERIODS_S,
                                  Current,
                                  DepthProfileCurrent,
                                  DoubleGyreCurrent,
                                  GaussMarkovCurrent,
                                  Harmonic,
                                  OceanConfig,
                                  TidalCurrent,
                                  UniformCurrent,
                                  VortexCurrent,
)
from uuvsim.scenario.plant import PlantConfig
from uuvsim.scenario.run import Scenario

__all__ = [
    "JOINT_TOLERANCE_M", "LEADER_ID", "SET_SOURCE", "SOLVERS", "TIDAL_PERIODS_S",
    "AcousticConfig", "ChannelConfig", "ControllerConfig", "Current", "DepthProfileCurrent",
    "DoubleGyreCurrent", "Fault", "FesoConfig", "FleetConfig", "Follower", "GaussMarkovCurrent",
    "Harmonic", "LeaderConfig", "OceanConfig", "PlantConfig", "Scenario", "ScenarioError",
    "Segment", "Solver", "TidalCurrent", "TuningConfig", "UniformCurrent", "Vec2", "Vec3",
    "Vec5", "VortexCurrent", "from_dict", "load", "parse_setting", "resolve", "shipped",
    "to_dict", "with_faults", "with_overrides", "write_json",
]
