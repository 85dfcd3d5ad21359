"""The node <-> orchestrator protocol and the typed summary: what one side writes, the other
reads back whole; the boards report their own fields."""

from __future__ import annotations

import json

import pytest

import can_dbc
from firmware.boards.master import MasterReport
from hil import scenarios as sm
from hil.evidence.summary import KEY_ORDER
from hil.running.boards import Peripherals, build_board
from hil.running.realtime import protocol
from plant.board import PlantReport

HOST = protocol.HostFigures(
    periods=1260, deadline_misses=1, skipped_periods=0, misses_per_10k=7.94,
    lateness_p50_ms=0.026, lateness_p99_ms=0.56, lateness_max_ms=1.545, late_wakeups=0,
    longest_stall_ms=1.545, longest_stall_at_s=0.9, longest_gap_ms=3.477, longest_gap_at_s=1.2,
    host_overruns=0, overruns=[], frames_received=5000, tx_errors=0)
REPORT = dict(
    board="plant", host=HOST, stopped_by=None, scheduling="SCHED_FIFO 10",
    timeout_limit=protocol.TimeoutLimitReport("MOTOR_L_DRIVE", 20.0, 18.0),
    rejected_frames=0, lost_frames=0, receive_errors={"undecodable": 0}, sent={"PLANT_SENSORS": 1260},
    journal_errors=0, faults={2: {"matched": 3, "injected": 1, "first_at_s": 0.5}},
    gc_collections=0, dropped_own_frames=4055, cpu_s=1.27, cpu_in_loop_s=0.75)
PLANT = PlantReport(release_time_s=0.506, fell=False, fall_time_s=None)
# node-<board>.json's keys, as users and benchmarks read them
NODE_JSON_KEYS = [
    "board", "periods", "deadline_misses", "skipped_periods", "misses_per_10k", "lateness_p50_ms",
    "lateness_p99_ms", "lateness_max_ms", "late_wakeups", "longest_stall_ms", "longest_stall_at_s",
    "longest_gap_ms", "longest_gap_at_s", "host_overruns", "overruns", "frames_received", "tx_errors",
    "stopped_by", "scheduling", "timeout_limit", "rejected_frames", "lost_frames", "receive_errors",
    "sent", "journal_errors", "faults", "gc_collections", "dropped_own_frames", "cpu_s", "cpu_in_loop_s",
    "can_controller"]  # the board's emulated CAN controller (hil.canbus.realtime), since the bus model


@pytest.mark.parametrize("event", [
    protocol.Ready("master", 1234, "SCHED_OTHER", "no CAP_SYS_NICE"),
    protocol.Released(0.5060000000012224),  # a float the orchestrator passes on to every node
    protocol.Finished(fell=True, t=3.25),
    protocol.Status("hmi", 10, 0, 0, 0.7, 0, 3, "error-active (TEC 0, REC 0)"),
    protocol.Killed(rule=2, at_s=1.006059, due_s=1.0, aimed_at_s=0.975, last_release_late_ms=0.2,
                    longest_gap_ms=100.3),
    protocol.Killed(rule=3, at_s=3.1, due_s=3.0, aimed_at_s=None, last_release_late_ms=0.0,
                    longest_gap_ms=2.5),
    protocol.Joined(1.575),
    protocol.NodeReport(**REPORT, own=PLANT),
])
def test_every_event_reads_back_as_written(event):
    line = protocol.encode(event)
    assert line.startswith(protocol.PREFIX + " " + event.kind + " ") and line.endswith("\n")
    assert protocol.decode(line) == event


def test_lines_that_are_not_the_protocols_are_ignored_and_garbled_ones_named():
    assert protocol.decode("motor-left: stopped by SIGTERM\n") is None
    for line in ('@escooter status {"board": "hmi"}\n',  # fields missing
                 '@escooter released not-json\n',
                 '@escooter teleport {"t": 1}\n'):  # no such event
        assert protocol.decode(line) == protocol.Garbled(line)


def test_a_node_report_keeps_the_fields_of_the_board_that_has_them():
    # The plant's report says fall_time_s: null while it has not fallen; the master's has no
    # plant fields at all (the report file is what benchmarks and users read).
    plant = protocol.NodeReport(**REPORT, own=PLANT)
    assert list(plant.to_json()) == NODE_JSON_KEYS + ["release_time_s", "fell", "fall_time_s"]
    assert plant.to_json()["fall_time_s"] is None and plant.to_json()["periods"] == 1260
    master = protocol.NodeReport(**{**REPORT, "board": "master"}, own=MasterReport("BALANCE", "NONE"))
    assert list(master.to_json()) == NODE_JSON_KEYS + ["state", "fault"]
    motor = protocol.NodeReport(**{**REPORT, "board": "motor-left"})
    assert list(motor.to_json()) == NODE_JSON_KEYS
    # JSON turns the fault rules' int keys into strings; the report reads them back as ints,
    # and each part as its own type.
    for report in (plant, master, motor):
        back = protocol.NodeReport.from_json(json.loads(json.dumps(report.to_json())))
        assert back == report and list(back.faults) == [2] and type(back.own) is type(report.own)
    # A field no part has is no report: garbled, named.
    line = protocol.encode(master).replace('"fault":"NONE"', '"fault":"NONE","colour":"red"')
    assert protocol.decode(line) == protocol.Garbled(line)


def test_each_board_reports_its_own_figures_and_opens_only_its_own_peripherals():
    sc, db = sm.load("default"), can_dbc.default_database()
    opened = []
    io = Peripherals(make_display=lambda: opened.append("display"),
                     make_states=lambda: opened.append("states"))
    own = {}
    for name in ("plant", "master", "motor-left", "hmi"):
        own[name] = build_board(name, sc, db, io).report()
    assert opened == ["states", "display"]  # the plant's sink, the HMI's display, nobody else's
    assert own["master"] == MasterReport("BOOT", "NONE")
    assert own["plant"] == PlantReport(None, False, None)
    assert own["motor-left"] is None and own["hmi"] is None
    # every report a board gives is one the protocol carries
    assert {type(o) for o in own.values() if o is not None} == set(protocol.BOARD_REPORTS)


def test_a_lockstep_summary_keeps_summary_jsons_key_order(lockstep_run):
    summary = lockstep_run("default").summary
    assert list(summary) == [k for k in KEY_ORDER if k in summary]
    assert list(summary)[:2] == ["fell", "max_abs_pitch_rad"] and list(summary)[-1] == "control_rate_hz"
    assert summary["total_sim_time_s"] > summary["sim_time_s"]  # calibration included
