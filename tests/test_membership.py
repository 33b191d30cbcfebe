"""The membership and fault rules both runners follow (uuvsim.membership)."""

from __future__ import annotations

import typing

import pytest

from uuvsim import membership, topics
from uuvsim.membership import JOINED, LEFT, Change, Members
from uuvsim.scenario import Fault


def test_a_vehicle_that_leaves_takes_part_again_only_from_its_join_step():
    m = Members([1, 2, 3])
    assert m.at(0) == {1, 2, 3}
    assert m.leave(2, 10, topics.EXITED) == Change(10, LEFT, 2, topics.EXITED)
    assert m.leave(2, 11, topics.EXITED) is None    # its departure is announced once
    assert m.leave(9, 10, topics.EXITED) is None    # not of this run
    assert m.at(10) == {1, 3}
    step = membership.join_step(10)
    assert step == 10 + topics.JOIN_MARGIN
    assert m.join(2, step, topics.RESTARTED) == Change(step, JOINED, 2, topics.RESTARTED)
    assert not m.member(2, step - 1) and m.member(2, step)
    # one that left before it took part again is about to join: its departure counts
    m.join(3, 40, topics.RESTARTED)
    assert m.leave(3, 30, topics.EXITED) is not None and not m.member(3, 50)


def test_a_stop_hangs_a_member_once_and_cont_brings_it_back_from_its_join_step():
    m = Members([1, 2])
    stop = m.fault("stop", 1, 20)
    assert stop.deadline_miss and stop.changes == (Change(20, LEFT, 1, topics.HUNG),)
    assert m.fault("stop", 1, 25) == membership.FaultEffect()     # already hung: nothing
    cont = m.fault("cont", 1, 30)
    back = membership.join_step(30)
    assert cont.controller == membership.REJOIN
    assert cont.changes == (Change(back, JOINED, 1, topics.FELL_BEHIND),)
    assert not m.member(1, back - 1) and m.member(1, back)
    assert m.fault("cont", 2, 30) == membership.FaultEffect()     # never stopped: nothing


def test_kill_and_restart_leave_as_killed_and_restart_joins_a_new_controller():
    m = Members([1, 2])
    kill = m.fault("kill", 2, 10)
    assert kill.changes == (Change(10, LEFT, 2, topics.KILLED),) and kill.controller is None
    assert m.fault("kill", 2, 12).changes == ()                  # gone already
    restart = m.fault("restart", 2, 15)
    assert restart.controller == membership.NEW_CONTROLLER
    assert restart.changes == (Change(membership.join_step(15), JOINED, 2, topics.RESTARTED),)
    # a stopped vehicle that is killed is no longer hung: a cont then does nothing
    m.fault("stop", 1, 40)
    m.fault("kill", 1, 41)
    assert m.fault("cont", 1, 42) == membership.FaultEffect() and not m.member(1, 100)


def test_a_vehicle_fault_the_rules_do_not_know_is_refused_by_name():
    with pytest.raises(ValueError, match="unknown vehicle fault 'outage'"):
        Members([1]).fault("outage", 1, 0)


def test_the_scenario_s_fault_actions_are_the_vehicle_faults_and_the_channel_s_outage():
    actions = typing.get_args(typing.get_type_hints(Fault)["action"])
    assert set(actions) == {*membership.VEHICLE_FAULTS, "outage"}
