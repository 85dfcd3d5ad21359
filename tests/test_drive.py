"""The live page's drive: the bench's rider as BENCH_RIDER frames the plant follows, the page's
fault rules and their windows, the ride written back as a scenario, the HMI's own state."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

import can_dbc
from firmware.boards.hmi import HmiBoard, HmiState
from firmware.hal.can_port import CanPort
from hil.drive.control import RiderInput, ride_scenario, windowed
from hil.faults.bus import FaultBus
from hil.faults.record import FaultRecord
from hil.faults.rules import resolve
from hil.running.boards import BOARD_NAMES
from hil.scenarios import files
from plant.board import PlantBoard
from plant.rider import BenchRider

DB = can_dbc.default_database()
BENCH = DB.get_message_by_name("BENCH_RIDER")


def bench_frame(stamp: float, lean=0.0, handlebar=0.0, force=0.0, duration=0.0, count=0):
    data = BENCH.encode({"Lean": lean, "Handlebar": handlebar, "PushForce": force,
                         "PushDuration": duration, "PushCount": count})
    return can.Message(timestamp=stamp, arbitration_id=BENCH.frame_id, data=data, is_extended_id=False)


def test_the_bench_rider_steps_at_a_frames_arrival_and_a_repeat_changes_nothing():
    sc = files.load("default")
    rider = BenchRider(sc.scooter_params(), sc.handlebar_profile())
    before = rider.params.rider_lean
    assert rider.follow({"Lean": 2.0, "Handlebar": 10.0, "PushForce": 0.0, "PushDuration": 0.0,
                         "PushCount": 0}, 1.25)
    lean = rider.params.rider_lean
    # The scenario's profile before the frame, the frame's value from it on: its later points
    # (the lean of 1.5 deg at 3.5 s) are gone, as on a bench where the page took the rider over.
    assert lean(1.0) == before(1.0) == 0.0 and lean(1.25) == lean(4.0) == math.radians(2.0)
    assert rider.handlebar(1.2) == 0.0 and rider.handlebar(1.25) == rider.handlebar(6.0) == math.radians(10.0)
    assert not rider.follow({"Lean": 2.0, "Handlebar": 10.0, "PushForce": 0.0, "PushDuration": 0.0,
                             "PushCount": 0}, 1.35)  # the 100 ms repetition
    assert rider.params.pushes == sc.pushes
    assert rider.follow({"Lean": 2.0, "Handlebar": 10.0, "PushForce": 300.0, "PushDuration": 0.2,
                         "PushCount": 1}, 2.0)
    push = rider.params.pushes[-1]
    assert (push.t_start, push.duration, push.force_n) == (2.0, 0.2, 300.0)
    assert rider.params.push_force(2.1)[0] == 300.0 and rider.params.push_force(2.2)[0] == 0.0


def test_the_plant_takes_bench_frames_from_the_bus_at_their_arrival_time():
    sc = files.load("default")
    plant = PlantBoard(DB, 0.002, sc.scooter_params(), (0.0,) * 6, handlebar=sc.handlebar_profile())
    plant.tick(0.0, [bench_frame(0.0, lean=1.0)])  # held: from the release on
    assert plant.rider.params.rider_lean(0.0) == pytest.approx(math.radians(1.0))
    plant.release_time = 1.0  # as if released at board time 1 s
    plant.tick(1.502, [bench_frame(1.5012, lean=-3.0, count=1, force=-200.0, duration=0.5)])
    lean = plant.plant.params.rider_lean  # the integrator's parameters, not only the rider's
    assert lean(0.5) == pytest.approx(math.radians(1.0))
    assert lean(0.5011) == pytest.approx(math.radians(1.0))
    assert lean(0.5013) == pytest.approx(math.radians(-3.0))
    assert plant.plant.params.pushes[-1].t_start == pytest.approx(0.5012)
    assert plant.plant.params.pushes[-1].force_n == -200.0


def test_a_ride_saved_from_the_page_gives_the_plant_the_inputs_the_frames_gave_it():
    """The saved scenario's profiles and pushes are what the plant's BenchRider made of the same
    frames: a replay in lockstep gets the inputs of the real-time ride."""
    base = files.load("default")
    inputs = [RiderInput(0.0, 0.0, 5.0), RiderInput(2.0, 1.5, 5.0), RiderInput(2.7, 1.5, -8.0),
              RiderInput(3.2, 1.5, -8.0, (400.0, 0.15)), RiderInput(3.9, -2.0, -8.0)]
    rider = BenchRider(base.scooter_params(), base.handlebar_profile())
    for i in inputs:
        rider.follow({"Lean": i.lean_deg, "Handlebar": i.handlebar_deg,
                      "PushForce": i.push[0] if i.push else 0.0,
                      "PushDuration": i.push[1] if i.push else 0.0,
                      "PushCount": sum(1 for j in inputs[:inputs.index(i) + 1] if j.push)}, i.t_s)
    ride = ride_scenario(base, inputs)
    params = ride.scooter_params()
    for t in np.linspace(0.0, 8.0, 801):
        assert params.rider_lean(t) == pytest.approx(rider.params.rider_lean(t), abs=1e-12), t
        assert ride.handlebar_profile()(t) == pytest.approx(rider.handlebar(t), abs=1e-12), t
    assert params.pushes == rider.params.pushes
    assert ride.name == "default_ride"


@pytest.mark.parametrize(("typed", "taken"), [
    ("drop message=PLANT_SENSORS duration_s=0.3",
     "drop message=PLANT_SENSORS start_s=2.5 end_s=2.8"),
    ("kill board=motor-left duration_s=2", "kill board=motor-left start_s=2.5 restart_at_s=4.5"),
    ("delay message=MASTER_TORQUE_CMD_L delay_ms=3 start_s=4", "delay message=MASTER_TORQUE_CMD_L "
     "delay_ms=3 start_s=4"),  # a window of its own is kept
    ("corrupt message=MOTOR_L_STATUS", "corrupt message=MOTOR_L_STATUS start_s=2.5"),
])
def test_a_page_rule_gets_its_window_from_the_click(typed, taken):
    assert windowed(typed, 2.5) == taken


def test_a_rule_added_to_a_running_fault_layer_acts_from_then_on():
    class Bus(can.BusABC):
        def __init__(self):
            self.sent = []
            super().__init__(channel="test")

        def send(self, msg, timeout=None):
            self.sent.append(msg)

        def _recv_internal(self, timeout):
            return None, False

    now = [0.0]
    inner, record = Bus(), FaultRecord(None)
    bus = FaultBus(inner, "master", [], 0, DB, clock=lambda: now[0], release=lambda: 0.0, record=record)
    port = CanPort(DB, "MASTER")
    frame = port.encode("MASTER_TORQUE_CMD_L", {"TorqueCmd": 1.0, "Enable": 1}, 0.0)
    bus.send(frame)
    sc = files.load("default").with_faults(["drop message=MASTER_TORQUE_CMD_L direction=tx start_s=1"])
    bus.add(list(resolve(sc.faults, DB, BOARD_NAMES)))
    now[0] = 0.5
    bus.send(frame)  # before its window
    now[0] = 1.0
    bus.send(frame)
    assert len(inner.sent) == 2 and record.injected[1] == 1
    bus.shutdown()


def test_the_hmi_heartbeat_says_what_the_hmi_shows():
    port = CanPort(DB, "MASTER")
    hmi = HmiBoard(DB)
    state = DB.get_message_by_name("HMI_HEARTBEAT").get_signal_by_name("NodeState")
    assert can_dbc.choice_names(state) == {0: "INIT", 1: "READY", 2: "RUNNING", 3: "FAULT"}

    def shown(now, **signals):
        frames = [port.encode("MASTER_HMI", {"Speed": 0.0, "Pitch": 0.0, "FaultCode": 0,
                                             "Warnings": 0, **signals}, now)] if signals else []
        hmi.tick(now, frames)
        return HmiState(hmi.node_state())

    assert shown(0.0) is HmiState.INIT
    assert shown(0.1, State=1) is HmiState.READY  # calibrating
    assert shown(0.2, State=2) is HmiState.RUNNING
    assert shown(0.3, State=3, FaultCode=1) is HmiState.FAULT


# -- a run driven through the page's control, without a browser ---------------------------------
def _drive(control, actions: list) -> None:
    """Once the scooter is released: each (at scenario time s, action(control))."""
    import time

    while control.scenario_time() is None:
        time.sleep(0.02)
    for at, action in actions:
        while (now := control.scenario_time()) is not None and now < at:
            time.sleep(0.005)
        action(control)


def _injections(run_dir, rule: int) -> list[str]:
    """The lines of a run's faults.log that one rule wrote (an injection each)."""
    return [line for line in (run_dir / "faults.log").read_text().splitlines() if f" rule {rule} " in line]


def _pitch_gap_deg(a_dir, b_dir, until_s: float) -> tuple[float, float]:
    """RMS and largest difference of the true pitch of two runs up to ``until_s`` (deg)."""
    from hil.evidence.states import read_states

    a, b = np.array(read_states(a_dir / "states.csv")), np.array(read_states(b_dir / "states.csv"))
    keep = b[:, 0] <= until_s
    gap = np.interp(b[keep, 0], a[:, 0], a[:, 1]) - b[keep, 1]
    return math.degrees(float(np.sqrt(np.mean(gap ** 2)))), math.degrees(float(np.abs(gap).max()))


@pytest.mark.realtime
def test_a_run_driven_from_the_page_is_on_record_and_its_saved_ride_replays_in_lockstep(tmp_path, reaper):
    """The rider's inputs reach the plant as BENCH_RIDER frames (bus.log), the page's faults
    are rules of the run (faults.log, summary.json), a kill from the page starts a replacement
    that comes back, a typed rule that does not parse is refused in one line, the tester
    answers, and ride.toml rides the same ride in lockstep."""
    import threading

    from hil.drive.control import RunControl
    from hil.evidence import run_folder
    from hil.running.lockstep import run_lockstep
    from hil.running.plan import RunPlan
    from hil.running.realtime.orchestrator import Orchestrator
    from hil.transport.spec import parse_spec
    from tests.cli import udp_bus

    out = run_folder.claim(tmp_path / "rt")
    sc = files.load("rest_10s").with_overrides(duration_s=5.0)
    plan = RunPlan.build(sc, DB).on(parse_spec(udp_bus())).driven()
    control, said = RunControl(), {}
    actions = [
        (0.5, lambda c: c.set_rider(lean_deg=2.0)),
        (1.0, lambda c: c.push(250.0, 0.2)),
        (1.6, lambda c: said.update(drop=c.fault("drop message=PLANT_SENSORS duration_s=0.3").result(5))),
        (2.2, lambda c: said.update(bad=c.fault("drop message=NO_SUCH p=2").result(5))),
        (2.3, lambda c: said.update(dtc=c.diag("master", "read-dtc").result(10))),
        (3.0, lambda c: said.update(kill=c.fault("kill board=motor-left duration_s=1").result(5))),
    ]
    driver = threading.Thread(target=_drive, args=(control, actions), daemon=True)
    driver.start()
    s = Orchestrator(plan, out, control=control, stream=open(tmp_path / "said.txt", "w")).run()
    driver.join(5)
    assert said["drop"].startswith("fault 1: drop message=PLANT_SENSORS start_s="), said
    assert said["bad"].startswith("refused: ") and "\n" not in said["bad"], said
    assert said["dtc"]["ok"] and said["dtc"]["asked_from"] == "page", said
    assert said["kill"].startswith("fault 2: kill board=motor-left"), said
    # On the bus and in bus.log: the bench's frames (the change, then every 100 ms).
    bench = [line for line in (out / "bus.log").read_text().splitlines() if f" {BENCH.frame_id:03X}#" in line]
    assert len(bench) >= 10
    # ... each of them: the bench's own count is held against bus.log, as a board's is
    assert s["frames_sent_by_message"]["BENCH_RIDER"] == len(bench)
    assert s["frames_not_recorded"] == {}
    # The rules on record as the scenario's are; the drop's frames inside its window.
    rules = {f["rule"]: f for f in s["faults"]}
    start, end = (float(w.split("=")[1]) for w in rules[1]["fault"].split()[2:4])
    assert end - start == pytest.approx(0.3)
    drops = _injections(out, rule=1)
    # Every drop inside the window (faults.log has board time; the window counts from the
    # release), at most its 150 periods' frames. Not all of them: on a loaded host the rule can
    # reach the master after its window has opened (beside a CPU hog: 117 of 150).
    release = s["release_time_s"] if "release_time_s" in s else None
    times = [float(line.split()[0]) for line in drops]
    if release is not None:
        assert all(release + start - 1e-6 <= t < release + end + 1e-6 for t in times), (times, release)
    assert 0 < rules[1]["injected"] <= 151 and len(drops) == rules[1]["injected"], rules[1]
    kill = next(k for k in s["injected_faults"] if k["rule"] == 2)
    assert kill.get("restarted_at_s") is not None, kill  # the replacement came back
    if s["verdict"] == "host overrun":  # the host's doing: the comparison would be of that
        return
    ride = files.load(out / "ride.toml")
    assert [f.text for f in ride.faults] == [rules[1]["fault"], rules[2]["fault"]]
    replay = tmp_path / "lockstep"
    r = run_lockstep(RunPlan.build(ride, DB), run_folder.claim(replay))
    assert r["verdict"] == s["verdict"], (r["verdict"], s["verdict"])
    # The replay dropped every period the real-time run dropped (all 150 of its window; the
    # real-time run fewer when the rule reached the master late).
    replayed = {line.split()[0] for line in _injections(replay, rule=1)}
    assert len(replayed) == 150 and {line.split()[0] for line in drops} <= replayed
    # Up to the blackout the rider's inputs alone: the ride must give them as the plant took
    # them. Measured in 20 runs on a 2-core host, idle or beside a CPU hog: 0.005-0.045 deg RMS,
    # 0.011-0.104 deg max. An input acts from its frame's arrival at the plant (ride.toml has
    # the time the bench sent it, about 1 ms earlier), and a period in which the plant or the
    # master ran late is one the loop ran on an older sample.
    rms, worst = _pitch_gap_deg(out, replay, start)
    print(f"pitch, real time against its lockstep replay, to the blackout ({start} s): RMS {rms:.3f} deg, "
          f"max {worst:.3f} deg")
    assert rms < 0.1 and worst < 0.3
    # A 300 ms sensor blackout amplifies whatever gap its start finds: the master's estimate runs
    # open loop (the scooter reaches 3.4-4.4 deg in it), a gap of 0.01 deg at its start grows
    # tenfold or more. Measured to the kill in the same 20 runs: 0.020-0.245 deg RMS,
    # 0.055-0.773 deg max; on a loaded CI host 0.317 and 1.152. The bound leaves room for a
    # worse host and still catches the same ride replayed wrongly (measured: without the
    # blackout 3.9 deg apart at most, with it 0.1 s late 2.5 deg).
    rms, worst = _pitch_gap_deg(out, replay, 3.0)  # up to the kill
    print(f"... to the kill (3 s): RMS {rms:.3f} deg, max {worst:.3f} deg")
    assert rms < 0.6 and worst < 2.0


def test_a_recorded_log_gets_no_panel_and_a_driven_run_does():
    """watch --log builds its page without a control: nothing on it can drive anything."""
    pytest.importorskip("bokeh")
    from bokeh.document import Document

    from hil.drive.control import RunControl
    from hil.watch.live import LiveView
    from hil.watch.page import make_application

    def page(control):
        doc = Document()
        make_application(LiveView(DB), "t", control=control).handlers[0].modify_document(doc)
        return doc

    assert page(None).select_one({"name": "lean"}) is None
    assert page(None).select_one({"name": "drop-sensors"}) is None
    driven = page(RunControl())
    assert driven.select_one({"name": "lean"}) is not None
    assert driven.select_one({"name": "drop-sensors"}) is not None


def test_the_panel_refuses_what_it_cannot_do_in_one_line_without_a_run():
    from hil.drive.control import RunControl

    control = RunControl()
    assert control.set_rider(lean_deg=1.0) is None and control.push(100.0, 0.1) is None
    assert control.fault("drop message=PLANT_SENSORS").result(1) == "no run is going: nothing to inject into"
    assert control.diag("master", "read-dtc").result(1)["response"] == "no run is going"
    assert control.save() is None
