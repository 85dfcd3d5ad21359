"""The boards' documented reactions, driven frame by frame through their CAN ports."""

import io

import can
import pytest

import can_dbc
from firmware.app.master_control import MasterControl
from firmware.app.sensor_loss import SensorLossConfig
from firmware.boards.hmi import HmiBoard
from firmware.boards.master import FaultCode, MasterBoard, MasterState, MasterWarning
from firmware.boards.motor import FAULT_COMMAND_TIMEOUT, MotorBoard
from firmware.config import MasterConfig
from firmware.diag import dtc as dtcs
from firmware.hal.calibration import imu_sample
from firmware.hal.can_port import CanPort
from firmware.hal.display import LogDisplay, TerminalDisplay

DB = can_dbc.default_database()
T = 0.002


class Peer:
    """Encodes frames as another node would send them."""

    def __init__(self, node):
        self.port = CanPort(DB, node)

    def __call__(self, name, **signals):
        return self.port.encode(name, signals, 0.0)


def decoded(frames, name):
    m = DB.get_message_by_name(name)
    return [m.decode(f.data) for f in frames if f.arbitration_id == m.frame_id]


def sense(plant, side="L", speed_counts=2048, current_a=0.0, temp_c=25.0):
    """PLANT_MOTOR_x_SENSE as the plant's ADC would fill it."""
    lsb = 3.3 / 4096
    return plant(f"PLANT_MOTOR_{side}_SENSE", HallSpeed=speed_counts,
                 PhaseCurrent=round((1.65 + 0.025 * current_a) / lsb),
                 WindingTemp=round((0.5 + 0.010 * temp_c) / lsb))


def test_motor_slave_drives_a_current_and_reports_what_it_measures():
    master, plant = Peer("MASTER"), Peer("PLANT")
    motor = MotorBoard(DB, "L", T)
    out = motor.tick(0.0, [master("MASTER_TORQUE_CMD_L", TorqueCmd=12.0, Enable=1),
                           sense(plant, current_a=7.5)])
    drive = decoded(out, "MOTOR_L_DRIVE")[-1]
    # The setpoint is the command over the datasheet Kt = 1.2 N m/A: 10 A, gates on.
    assert drive["CurrentSetpoint"] == pytest.approx(10.0) and drive["GateEnable"] == "ON"
    # The status is what the slave measures, not what it commanded: 7.5 A -> 9 N m.
    status = decoded(out, "MOTOR_L_STATUS")[-1]
    assert status["Current"] == pytest.approx(7.5, abs=0.2) and status["Faults"] == 0
    assert status["TorqueApplied"] == pytest.approx(1.2 * 7.5, abs=0.05)
    assert status["Temperature"] == pytest.approx(25.0, abs=1)


def test_motor_slave_ramps_down_on_command_timeout_and_stops_on_emergency():
    master, plant = Peer("MASTER"), Peer("PLANT")
    motor = MotorBoard(DB, "L", T)
    assert motor._watchdog.limit_s == pytest.approx(0.020)  # DBC: 10 cycles of 2 ms
    motor.tick(0.0, [master("MASTER_TORQUE_CMD_L", TorqueCmd=48.0, Enable=1), sense(plant)])
    # The last command was at 0; from 22 ms on it is missing: fault bit 2, the 40 A setpoint
    # ramps down at 2000 A/s (4 A per period), the gates switch off at zero.
    setpoints, gates, faults = [], [], []
    for k in range(1, 30):
        out = motor.tick(k * T, [sense(plant)])
        drive, status = decoded(out, "MOTOR_L_DRIVE")[-1], decoded(out, "MOTOR_L_STATUS")[-1]
        setpoints.append(drive["CurrentSetpoint"])
        gates.append(drive["GateEnable"])
        faults.append(status["Faults"])
    assert setpoints[:10] == pytest.approx([40.0] * 10)  # up to 20 ms: still within the timeout
    assert not any(f & FAULT_COMMAND_TIMEOUT for f in faults[:10])
    assert setpoints[10:20] == pytest.approx([36.0 - 4 * j for j in range(10)])
    assert all(f & FAULT_COMMAND_TIMEOUT for f in faults[10:])
    assert gates[18] == "ON" and gates[19] == "OFF" and setpoints[-1] == 0.0
    # Commands again, then EMERGENCY: gates off at once even with Enable = 1.
    for k in range(30, 40):
        motor.tick(k * T, [master("MASTER_TORQUE_CMD_L", TorqueCmd=10.0, Enable=1), sense(plant)])
    out = motor.tick(40 * T, [master("EMERGENCY", FaultCode=1, MasterState=3),
                              master("MASTER_TORQUE_CMD_L", TorqueCmd=10.0, Enable=1)])
    assert decoded(out, "MOTOR_L_DRIVE")[-1]["GateEnable"] == "OFF"
    last = decoded(motor.shutdown(41 * T), "MOTOR_L_STATUS")[-1]
    assert last["TorqueApplied"] == 0.0


def _master_inputs(plant, motor_l, motor_r, gyro=1525):
    return [plant("PLANT_SENSORS", AccelFwd=2048, AccelUp=2420, Gyro=gyro, Handlebar=2048),
            motor_l("MOTOR_L_STATUS", TorqueApplied=0, WheelSpeed=0, Current=0, Temperature=25, Faults=0),
            motor_r("MOTOR_R_STATUS", TorqueApplied=0, WheelSpeed=0, Current=0, Temperature=25, Faults=0)]


def test_master_state_machine_and_sensor_timeout():
    plant, ml, mr = Peer("PLANT"), Peer("MOTOR_L"), Peer("MOTOR_R")
    master = MasterBoard(DB, MasterConfig(calibration_s=0.1))
    out = master.tick(0.0, [])
    assert master.state == MasterState.BOOT
    assert decoded(out, "MASTER_TORQUE_CMD_L")[0]["Enable"] == "OFF"
    k = 1
    master.tick(k * T, _master_inputs(plant, ml, mr))
    assert master.state == MasterState.CALIBRATE
    while master.state == MasterState.CALIBRATE:
        k += 1
        out = master.tick(k * T, _master_inputs(plant, ml, mr))
    assert master.state == MasterState.BALANCE and k * T == pytest.approx(0.1 + T, abs=T)
    # 1525 counts -> gyro offset (1525 * 3.3/4096 - 1.23) V / 2.5 mV/(deg/s), averaged exactly.
    expected = (1525 * 3.3 / 4096 - 1.23) / 0.0025 * 3.141592653589793 / 180
    assert master.control.estimator.gyro_offset == pytest.approx(expected, rel=1e-12)
    out = master.tick((k + 1) * T, _master_inputs(plant, ml, mr))
    assert decoded(out, "MASTER_TORQUE_CMD_L")[0]["Enable"] == "ON"
    # Sensors go quiet (motors keep reporting). The DBC's timeout of PLANT_SENSORS is 10
    # cycles (20 ms): SENSOR_LOSS on the HMI from the 11th silent period, torque on (the
    # default strategy, torque_off, predicts for its first 100 ms).
    last_sensor = (k + 1) * T
    warned_after = None
    for j in range(k + 2, k + 40):
        out = master.tick(j * T, _master_inputs(plant, ml, mr)[1:])
        assert decoded(out, "MASTER_TORQUE_CMD_L")[0]["Enable"] == "ON"
        if master.warnings & MasterWarning.SENSOR_LOSS and warned_after is None:
            warned_after = j * T - last_sensor
    assert warned_after == pytest.approx(0.022, abs=1e-9)  # > 20 ms: the first period after


def _silent_master(strategy: str, silent_periods: int, then_sensors: int = 0):
    """A master balancing from rest, then ``silent_periods`` without PLANT_SENSORS (motors
    still reporting), then ``then_sensors`` periods with them: (time since the last sample,
    Enable, TorqueCmd, state, frames) per tick from the first silent one."""
    plant, ml, mr = Peer("PLANT"), Peer("MOTOR_L"), Peer("MOTOR_R")
    config = MasterConfig(calibration_s=0.1, sensor_loss=SensorLossConfig(strategy))
    master = MasterBoard(DB, config)
    k = 0
    while master.state != MasterState.BALANCE:
        master.tick(k * T, _master_inputs(plant, ml, mr))
        k += 1
    master.tick(k * T, _master_inputs(plant, ml, mr, gyro=1700))  # moving at ~0.5 rad/s; the last sample
    ticks = []
    for j in range(1, silent_periods + then_sensors + 1):
        inputs = _master_inputs(plant, ml, mr, gyro=1700)
        out = master.tick((k + j) * T, inputs if j > silent_periods else inputs[1:])
        cmd = decoded(out, "MASTER_TORQUE_CMD_L")[0]
        ticks.append((round(j * T, 9), cmd["Enable"], cmd["TorqueCmd"], master.state, out))
    return master, ticks


@pytest.mark.parametrize("strategy,torque_off_after,fault_after", [
    ("latch", None, 0.102),  # 5 timeouts of 20 ms, FAULT the first period past them
    ("predict", None, 0.452),  # the permanent-loss limit, 450 ms
    ("hold", None, 0.452),
    ("torque_off", 0.102, 0.452),  # 100 ms of prediction, then torque off until the limit
])
def test_each_sensor_loss_strategy_acts_at_its_limits(strategy, torque_off_after, fault_after):
    master, ticks = _silent_master(strategy, 300)
    faulted = [t for t, _, _, state, _ in ticks if state == MasterState.FAULT]
    assert faulted[0] == pytest.approx(fault_after, abs=1e-9) and fault_after < 0.5
    assert master.fault == FaultCode.SENSOR_TIMEOUT
    emergency = [decoded(out, "EMERGENCY") for t, *_, out in ticks if t == faulted[0]][0]
    assert emergency and emergency[0]["FaultCode"] == "SENSOR_TIMEOUT"
    before = [(t, enable) for t, enable, _, state, _ in ticks if state != MasterState.FAULT]
    off = [t for t, enable in before if enable == "OFF"]
    if torque_off_after is None:
        assert off == []
    else:
        assert off[0] == pytest.approx(torque_off_after, abs=1e-9) and off[-1] == before[-1][0]
    assert all(enable == "OFF" for t, enable, *_ in ticks if t >= fault_after - 1e-9)


@pytest.mark.parametrize("strategy", ["predict", "hold", "torque_off"])
def test_sensors_back_within_the_limit_resume_the_balance_without_a_latch(strategy):
    master, ticks = _silent_master(strategy, 150, then_sensors=5)  # 300 ms silent
    assert master.state == MasterState.BALANCE and master.fault == FaultCode.NONE
    assert not master.warnings & MasterWarning.SENSOR_LOSS
    # The first sample back is rejected by the E2E check (its counter jumped over the 150
    # lost) and resynchronises it; from the second one the balance goes on.
    assert [enable for _, enable, *_ in ticks[-4:]] == ["ON"] * 4
    assert ticks[-1][2] != 0.0  # a torque again


def test_hold_balances_on_the_last_estimate_while_the_filter_predicts():
    """hold: the control law sees the estimate of the last sample, every period; the filter
    goes on integrating the last rate underneath (predict would hand that to the law)."""
    seen = []
    control = MasterControl(MasterConfig())
    original = control.controller.step
    control.controller.step = lambda dt, theta, theta_dot, *a: (seen.append((theta, theta_dot)),
                                                               original(dt, theta, theta_dot, *a))[1]
    sample = imu_sample(2048, 2420, 1700, 2048)
    control.step(T, sample, 0.0, 0.0)
    held = (control.estimator.theta, control.estimator.theta_dot)
    for _ in range(10):
        control.hold_step(T, 0.0, 0.0)
    assert seen[1:] == [held] * 10
    assert control.estimator.theta == pytest.approx(held[0] - 10 * T * held[1], rel=1e-3) or \
        control.estimator.theta == pytest.approx(held[0] + 10 * T * held[1], rel=1e-3)


def test_master_faults_on_motor_fault_bits_and_motion_during_calibration():
    plant, ml, mr = Peer("PLANT"), Peer("MOTOR_L"), Peer("MOTOR_R")
    master = MasterBoard(DB)
    master.tick(0.0, _master_inputs(plant, ml, mr))
    hot = ml("MOTOR_L_STATUS", TorqueApplied=0, WheelSpeed=0, Current=0, Temperature=130, Faults=0x2)
    master.tick(T, [plant("PLANT_SENSORS", AccelFwd=2048, AccelUp=2420, Gyro=1525, Handlebar=2048),
                    hot, mr("MOTOR_R_STATUS", TorqueApplied=0, WheelSpeed=0, Current=0,
                            Temperature=25, Faults=0)])
    assert master.fault == FaultCode.MOTOR_FAULT
    moving = MasterBoard(DB)
    moving.tick(0.0, _master_inputs(plant, ml, mr))
    moving.tick(T, _master_inputs(plant, ml, mr, gyro=1800))  # ~1.5 rad/s while "held still"
    assert moving.fault == FaultCode.CALIBRATION_MOVED


def test_hmi_shows_speed_pitch_state_and_who_is_alive():
    master, motor = Peer("MASTER"), Peer("MOTOR_L")
    log = io.StringIO()
    hmi = HmiBoard(DB, display=LogDisplay(log, interval_s=1.0))
    hmi.tick(0.0, [master("MASTER_HMI", Speed=2.5, Pitch=-1.25, State=2, FaultCode=0, Warnings=0),
                   master("MASTER_HEARTBEAT", NodeState=2, AliveCounter=0),
                   motor("MOTOR_L_HEARTBEAT", NodeState=2, AliveCounter=0)])
    screen = hmi.screen(0.0)
    assert "9.0 km/h" in screen[0] and "-1.25 deg" in screen[0] and "BALANCE" in screen[1]
    assert "MASTER+" in screen[2] and "MOTOR_L+" in screen[2] and "MOTOR_R-" in screen[2]
    hmi.tick(0.1, [])
    assert len(log.getvalue().splitlines()) == 1  # no change, interval not over: no new line
    hmi.tick(0.2, [master("MASTER_HMI", Speed=0.0, Pitch=0.0, State=3, FaultCode=1, Warnings=0)])
    lines = log.getvalue().splitlines()
    assert len(lines) == 2 and "FAULT" in lines[1] and "SENSOR_TIMEOUT" in lines[1]


def test_terminal_display_redraws_in_place():
    out = io.StringIO()
    d = TerminalDisplay(out)
    d.show(0.0, ["a", "b", "c"], True)
    d.show(0.1, ["d", "e", "f"], False)
    text = out.getvalue()
    assert text.count("\x1b[3F") == 1  # cursor back up over the 3 lines drawn before
    assert text.endswith("\x1b[2Kd\n\x1b[2Ke\n\x1b[2Kf\n")


def test_a_value_the_firmware_cannot_take_is_counted_not_raised():
    # State is 4 bits on the wire but the master has 4 states: 7 decodes, and must not crash
    # the HMI's loop (nor change what it shows).
    master = Peer("MASTER")
    log = io.StringIO()
    hmi = HmiBoard(DB, display=LogDisplay(io.StringIO()), log=log)
    hmi.tick(0.0, [master("MASTER_HMI", Speed=1.0, Pitch=0.5, State=2, FaultCode=0, Warnings=0)])
    frame = master("MASTER_HMI", Speed=9.0, Pitch=9.0, State=7, FaultCode=0, Warnings=0)
    for k in range(1, 4):
        hmi.tick(0.1 * k, [frame])
    assert hmi.port.stats.bad_values == 3 and hmi.state.name == "BALANCE" and hmi.speed_m_s == 1.0
    assert log.getvalue().count("a value the firmware cannot take") == 1  # the first, then counted


def test_a_frame_with_the_wrong_length_is_counted_apart_from_e2e():
    plant = Peer("PLANT")
    master = MasterBoard(DB)
    good = _master_inputs(plant, Peer("MOTOR_L"), Peer("MOTOR_R"))[0]
    short = can.Message(arbitration_id=good.arbitration_id, data=good.data[:2], is_extended_id=False)
    ext = can.Message(arbitration_id=good.arbitration_id, data=good.data, is_extended_id=True)
    master.tick(0.0, [short, ext])
    stats = master.port.stats
    assert stats.wrong_dlc == 1 and stats.rejected == 0 and stats.accepted == 0


def test_a_non_finite_torque_is_a_fault_never_a_frame(monkeypatch):
    plant, ml, mr = Peer("PLANT"), Peer("MOTOR_L"), Peer("MOTOR_R")
    log = io.StringIO()
    master = MasterBoard(DB, MasterConfig(calibration_s=0.05), log=log)
    k = 0
    while master.state != MasterState.BALANCE:
        master.tick(k * T, _master_inputs(plant, ml, mr))
        k += 1
    monkeypatch.setattr(master.control.controller.pitch, "step", lambda *a: float("nan"))
    out = master.tick(k * T, _master_inputs(plant, ml, mr))
    assert master.fault == FaultCode.NON_FINITE
    assert "NON_FINITE: the balance law returned nan" in log.getvalue(), log.getvalue()
    left, right = decoded(out, "MASTER_TORQUE_CMD_L")[0], decoded(out, "MASTER_TORQUE_CMD_R")[0]
    assert (left["TorqueCmd"], left["Enable"], right["TorqueCmd"]) == (0.0, "OFF", 0.0)
    assert master.port.stats.tx_nonfinite == 0  # stopped before the CAN port had to clean up
    assert decoded(out, "EMERGENCY")[0]["FaultCode"] == "NON_FINITE"
    # and its DTC (no fault rule can make the law non-finite: tests/test_dtc_catalogue.py)
    rec = master.diag.memory.records[dtcs.BY_NAME["NON_FINITE"].number]
    assert rec.status & dtcs.CONFIRMED
    assert rec.snapshot is not None and rec.snapshot.torque_nm == 0.0  # the last sent: the NaN never was
