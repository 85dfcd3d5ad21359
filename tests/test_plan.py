"""The run plan: built and checked once, the fault layer stacked in one place, handed to a node
whole (not as text to parse again)."""

from __future__ import annotations

import io
import pickle

import pytest

import can_dbc
from hil import scenarios as sm
from hil.errors import ScenarioError
from hil.faults.bus import FaultBus
from hil.faults.record import FaultRecord
from hil.running.plan import RunPlan
from hil.running.realtime import protocol
from hil.transport.inproc import InProcessBus
from hil.transport.spec import parse_spec

DB = can_dbc.default_database()
RULES = ["drop message=PLANT_SENSORS board=master p=0.1 start_s=1.0",
         "kill board=motor-left start_s=2.0 restart_at_s=2.5",
         "stall board=hmi start_s=1.0 duration_ms=40.0"]


def plan_of(*rules, external=()):
    return RunPlan.build(sm.load("rest_10s").with_faults(list(rules)), DB, external=external)


def test_a_plan_places_every_rule_once_and_schedules_the_task_faults():
    plan = plan_of(*RULES)
    assert [(t.board, t.direction, t.rule.index) for t in plan.faults.targets] == [("master", "rx", 1)]
    assert plan.faults.targets[0].frame_ids == {DB.get_message_by_name("PLANT_SENSORS").frame_id}
    assert [(o.board, o.down_s, o.up_s) for o in plan.faults.outages] == [("motor-left", 2.0, 2.5)]
    assert [(s.board, s.start_s, s.duration_s) for s in plan.faults.stalls] == [("hmi", 1.0, 0.04)]
    # where something of the plan happens, a fault record is kept; elsewhere nothing is opened
    assert [b for b in plan.emulated if plan.faults.acts_at(b)] == ["master", "hmi"]
    assert plan.emulated == ("plant", "master", "motor-left", "motor-right", "hmi")


def test_the_fault_layer_is_stacked_only_where_a_rule_acts():
    plan = plan_of(*RULES)
    record = FaultRecord(None)
    master = plan.faults.layer(InProcessBus(channel="plan-a"), "master", DB, clock=lambda: 0.0,
                               release=lambda: None, record=record)
    bare = InProcessBus(channel="plan-a")
    motor = plan.faults.layer(bare, "motor-right", DB, clock=lambda: 0.0, release=lambda: None,
                              record=record)
    try:
        assert isinstance(master, FaultBus) and motor is bare  # no wrapper that does nothing
    finally:
        master.shutdown()
        bare.shutdown()


def test_a_rule_that_does_not_fit_or_needs_an_external_board_is_refused_as_the_plan_is_built():
    with pytest.raises(ScenarioError, match=r"fault 1 \(drop message=MOTOR_L_DRIVE board=master\): "
                                            r"master does not receive MOTOR_L_DRIVE"):
        plan_of("drop message=MOTOR_L_DRIVE board=master")
    with pytest.raises(ScenarioError, match="acts on what it receives inside master, which is external"):
        plan_of("drop message=PLANT_SENSORS", external=("master",))
    assert plan_of("drop message=MASTER_TORQUE_CMD_L", external=("master",)).emulated == (
        "plant", "motor-left", "motor-right", "hmi")


def test_a_node_receives_the_plan_its_orchestrator_checked():
    plan = plan_of(*RULES).on(parse_spec("udp_multicast:[ff01::e5c0:9:9]:45000"))
    line = protocol.plan_line(plan)
    assert line.startswith("plan ") and "\n" not in line
    received = protocol.read_plan(io.StringIO(line + "\nstart 12.5\n"))
    # the same plan, field for field, and its DBC loaded on the receiving side
    assert received == plan and received.db is not None
    assert received.faults.targets == plan.faults.targets and received.bus == plan.bus
    assert len(pickle.dumps(plan)) < 20_000  # the DBC travels as its path, not as objects
    with pytest.raises(ValueError, match="expects its plan first"):
        protocol.read_plan(io.StringIO("start 12.5\n"))


def test_a_plan_is_one_variant():
    with pytest.raises(ValueError, match="one per variants"):
        RunPlan.build(sm.load("paper_fig11"), DB)
    assert len([RunPlan.build(v, DB) for v in sm.load("paper_fig11").variants()]) == 3
