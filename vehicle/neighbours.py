"""Neighbour information of paper section 3.1: the newest packet per sender, aged and extended.

UUV_i keeps, per sender j, only the newest packet received (t_k^ij = max{t_l^j < t_k^i}) and
uses it at step k shifted by its age a = k - sent_step: eta_j(s | k) = eta_j^b(s + a | sent).

Beyond the broadcast horizon eq. 9 pads with zeros; a zero pose in a formation cost would pull
the vehicle towards the NED origin, so instead we extrapolate: the last predicted pose moves on
in a straight line at its last attitude with the last predicted linear body velocity (f1 of eq.
17 with the angular rates set to zero). Rolling the angular rates on as well would be exact on
a helix, but a packet that has aged through an outage would then spin its pose round; on the
paper's paths the straight line is off by about 1 cm after 10 extrapolated steps.

A packet is *fresh* while its age is at most its sender's interval plus T_max: the sender
promised its next packet within ``interval`` steps and the channel delivers within T_max, so an
older one means the sender is silent (crashed, hung or out of range).
"""

from __future__ import annotations

import functools

import numpy as np

from uuvsim import model
from uuvsim.codec import Packet
from uuvsim.path import ReferencePath

#: A packet's predicted velocities may reach this multiple of nu_max (eq. 19's box) before it
#: is taken for one no controller made.
NU_PLAUSIBLE = 2.0


@functools.lru_cache(maxsize=4)
def operating_area(scenario) -> tuple[np.ndarray, np.ndarray]:
    """The box (NED x, y, z, m: lowest and highest corner) that every honest predicted pose of
    a run lies in: the leader's path and the followers' start box (or start poses), widened by
    how far a vehicle moving at NU_PLAUSIBLE times its speed bound goes in the run and one
    horizon beyond it (a current up to the speed bound included). Computed once per scenario
    and process (it samples the leader's path at every step of the run; the in-process runner
    builds every controller of the fleet); the corners are read-only."""
    path = ReferencePath(scenario.leader)
    points = [path.sample(k * scenario.dt_s)[0][:3] for k in range(scenario.steps + 1)]
    fleet = scenario.fleet
    for f in fleet.followers:
        if f.initial_eta is not None:
            points.append(np.asarray(f.initial_eta[:3], dtype=float))
        else:
            points += [np.array([x, y, 0.0]) for x in fleet.initial_x for y in fleet.initial_y]
    c = scenario.controller
    speed = NU_PLAUSIBLE * float(np.linalg.norm(np.asarray(c.nu_max, dtype=float)[:3]))
    reach = speed * (scenario.steps + c.horizon + scenario.channel.t_max) * scenario.dt_s
    points = np.array(points)
    low, high = points.min(axis=0) - reach, points.max(axis=0) + reach
    low.setflags(write=False)
    high.setflags(write=False)
    return low, high


def shifted(packet: Packet, step: int, length: int, dt: float,
            hold: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(eta(s), s = 0..length, nu(s), s = 0..length) of ``packet`` as seen at ``step``; beyond
    its horizon extrapolated (module docstring), or with ``hold`` its last pose held at rest."""
    age = step - packet.sent_step
    if age < 0:
        raise ValueError(f"packet from step {packet.sent_step} used at earlier step {step}")
    n_eta, n_nu = packet.eta.shape[0], packet.nu.shape[0]
    eta = np.empty((length + 1, model.DOF))
    nu = np.empty((length + 1, model.DOF))
    idx = np.arange(length + 1) + age
    if hold:
        eta[:] = packet.eta[np.minimum(idx, n_eta - 1)]
        nu[:] = np.where((idx < n_nu)[:, None], packet.nu[np.minimum(idx, n_nu - 1)], 0.0)
        return eta, nu
    nu[:] = packet.nu[np.minimum(idx, n_nu - 1)]       # its last velocity held beyond
    inside = min(length + 1, max(0, n_eta - age))        # rows still within its horizon
    eta[:inside] = packet.eta[age:age + inside]
    if inside == length + 1:
        return eta, nu
    # Beyond: rolled on straight (pitch and yaw rates zeroed), on floats (5 numbers a stage).
    straight = packet.nu[-1].tolist()
    straight[model.Q] = straight[model.R] = 0.0
    if inside == 0:  # the whole window lies beyond the horizon: roll from its end
        pose = packet.eta[-1].tolist()
        for _ in range(age - (n_eta - 1)):
            pose = model.euler_eta(pose, straight, dt)
    else:
        pose = model.euler_eta(eta[inside - 1].tolist(), straight, dt)
    eta[inside] = pose
    for s in range(inside + 1, length + 1):
        pose = model.euler_eta(pose, straight, dt)
        eta[s] = pose
    return eta, nu


class NeighbourTable:
    """The newest packet of each sender UUV_i hears.

    A packet is taken only if it is one the protocol can produce (:meth:`check`): the codec has
    checked its types and that its numbers are finite, but a member's bug or a process taken
    over can still send a prediction of the wrong length, one stamped after the step it
    arrives at, an interval no rule (20) picks, velocities no plan has (every plan keeps
    |nu| <= nu_max, eq. 19; the check allows NU_PLAUSIBLE times that, for the leader's path
    and the compact frame's rounding), or poses outside the run's operating area
    (:func:`operating_area`). Such a packet is dropped and counted
    (``rejected``), and UUV_i goes on with what it had: nothing a neighbour sends can raise
    here or in :func:`shifted`.
    """

    def __init__(self, senders: tuple[int, ...], t_max: int, horizon: int,
                 max_interval: int, nu_max,
                 area: tuple[np.ndarray, np.ndarray] | None = None):
        self.senders = senders
        #: (lowest, highest) NED position a pose may have (:func:`operating_area`; None: any).
        self.area = area
        self.t_max = t_max
        self.horizon = horizon
        self.nu_bound = NU_PLAUSIBLE * np.asarray(nu_max, dtype=float)
        #: The longest interval a packet may announce (H_max, or the leader's broadcast_every).
        self.max_interval = max_interval
        self.newest: dict[int, Packet] = {}
        #: Packets dropped by :meth:`check`, since the start.
        self.rejected = 0

    def check(self, p: Packet, step: int) -> str | None:
        """Why packet ``p``, delivered at ``step``, cannot be taken, or None if it can."""
        if p.eta.shape != (self.horizon + 1, model.DOF) or p.nu.shape != (self.horizon,
                                                                          model.DOF):
            return (f"prediction of shape {p.eta.shape} / {p.nu.shape}, expected "
                    f"{(self.horizon + 1, model.DOF)} / {(self.horizon, model.DOF)}")
        if not 0 <= p.sent_step < step:
            return f"sent at step {p.sent_step}, delivered at step {step}"
        if not 1 <= p.interval <= self.max_interval:
            return f"interval {p.interval} outside 1..{self.max_interval}"
        if (np.abs(p.nu) > self.nu_bound).any():
            return f"velocities beyond {NU_PLAUSIBLE:g} nu_max"
        if self.area is not None and ((p.eta[:, :3] < self.area[0]).any()
                                      or (p.eta[:, :3] > self.area[1]).any()):
            return "poses outside the operating area"
        return None

    def receive(self, packets, step: int) -> None:
        """Keeps the newest valid packet per sender; ignores senders UUV_i does not hear."""
        for p in packets:
            if p.sender not in self.senders:
                continue
            if self.check(p, step) is not None:
                self.rejected += 1
                continue
            old = self.newest.get(p.sender)
            if old is None or p.sent_step > old.sent_step:
                self.newest[p.sender] = p

    def forget(self) -> None:
        self.newest.clear()

    def fresh(self, sender: int, step: int) -> Packet | None:
        """The newest packet of ``sender`` if it is still fresh at ``step`` (module docstring)."""
        p = self.newest.get(sender)
        if p is None or step - p.sent_step > p.interval + self.t_max:
            return None
        return p
