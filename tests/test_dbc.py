"""The CAN matrix: strict load, senders and cycle times, ranges, bus load, E2E rejection."""

from pathlib import Path

import can
import cantools
import pytest

import can_dbc
from firmware.boards.master import FaultCode, MasterBoard, MasterState
from firmware.hal.calibration import GYRO
from firmware.hal.can_port import CanPort, is_protected
from firmware.hal.e2e import crc8_sae_j1850
from hil.canbus.busload import bus_load, frame_bits
from tests.cli import escooter

DB = cantools.database.load_file(str(can_dbc.DBC_PATH), strict=True)
NODES = {"MASTER", "MOTOR_L", "MOTOR_R", "HMI", "PLANT", "TESTER",  # the tester: a diagnostic tool
         "BENCH"}  # the bench: the rider the live page drives


def test_nodes_bitrate_and_classic_11_bit_ids():
    assert {n.name for n in DB.nodes} == NODES
    assert DB.dbc.attributes["Baudrate"].value == 1_000_000
    for m in DB.messages:
        assert not m.is_extended_frame and m.frame_id <= 0x7FF and m.length <= 8
        assert not m.is_fd


# Sent to be watched and recorded (escooter-sil watch, dump, bus.log), received by no board.
WATCHED_ONLY = {"MASTER_YAW_TELEMETRY", "PLANT_TRUTH"}


def test_every_message_has_one_sender_a_cycle_time_and_receivers():
    for m in DB.messages:
        assert len(m.senders) == 1 and m.senders[0] in NODES, m.name
        if can_dbc.is_diag(m):  # sent when a tester asks, never cyclic
            assert not m.cycle_time, m.name
        else:
            assert m.cycle_time and m.cycle_time > 0, m.name
        if m.name in WATCHED_ONLY:
            assert not m.receivers, m.name
        else:
            assert m.receivers and m.receivers <= NODES, m.name


def test_every_ecu_has_its_diagnostic_ids_below_every_control_frame_in_priority():
    """ISO-TP pairs per ECU and one functional request, all losing arbitration to the control
    frames: a tester flooding requests cannot delay a torque command."""
    ecus = can_dbc.ecus(DB)
    assert ecus == ["MASTER", "MOTOR_L", "MOTOR_R", "HMI"]  # the plant is not an ECU
    ids = {n: can_dbc.diag_ids(DB, n) for n in ecus}
    assert ids["MASTER"] == (0x7E0, 0x7E8, 0x7DF) and ids["HMI"] == (0x7E3, 0x7EB, 0x7DF)
    diag = {i for pair in ids.values() for i in pair}
    assert len(diag) == 9
    others = [m.frame_id for m in DB.messages if not can_dbc.is_diag(m)]
    assert min(diag) > max(others)


def test_every_signal_has_scale_offset_unit_and_range():
    for m in DB.messages:
        for s in m.signals:
            assert s.scale is not None and s.offset is not None, (m.name, s.name)
            assert s.unit, (m.name, s.name)
            assert s.minimum is not None and s.maximum is not None and s.minimum < s.maximum


def test_ids_ordered_by_priority():
    ids = {m.name: m.frame_id for m in DB.messages}
    # Emergency first, then the control loop in data-path order, telemetry/HMI, heartbeats last.
    order = ["EMERGENCY", "PLANT_SENSORS", "PLANT_MOTOR_L_SENSE", "MASTER_TORQUE_CMD_L",
             "MOTOR_L_DRIVE", "MOTOR_L_STATUS", "MASTER_TELEMETRY", "MASTER_HMI", "MASTER_HEARTBEAT"]
    assert [ids[n] for n in order] == sorted(ids[n] for n in order)
    assert all(ids[m.name] >= 0x700 for m in DB.messages if m.name.endswith("_HEARTBEAT"))


@pytest.mark.parametrize("msg", DB.messages, ids=lambda m: m.name)
def test_round_trip_at_signal_minimum_and_maximum(msg):
    for pick in (lambda s: s.minimum, lambda s: s.maximum):
        values = {s.name: pick(s) for s in msg.signals}
        data = msg.encode(values, strict=True)
        back = msg.decode(data, decode_choices=False)
        for name, v in values.items():
            scale = msg.get_signal_by_name(name).scale
            assert back[name] == pytest.approx(v, abs=scale / 2 + 1e-12), (msg.name, name)


def test_control_critical_frames_are_e2e_protected():
    protected = {m.name for m in DB.messages if is_protected(m)}
    assert protected == {"PLANT_SENSORS", "PLANT_MOTOR_L_SENSE", "PLANT_MOTOR_R_SENSE",
                         "MASTER_TORQUE_CMD_L", "MASTER_TORQUE_CMD_R", "MOTOR_L_DRIVE",
                         "MOTOR_R_DRIVE", "MOTOR_L_STATUS", "MOTOR_R_STATUS"}
    for name in protected:  # CRC is the last byte, counter 4 bits
        m = DB.get_message_by_name(name)
        assert m.get_signal_by_name("CRC").start == 8 * (m.length - 1)
        assert m.get_signal_by_name("Counter").length == 4


def test_crc8_sae_j1850_check_value():
    assert crc8_sae_j1850(b"123456789") == 0x4B  # the catalogued check value of CRC-8/SAE-J1850


def test_bus_load_at_default_rates_at_most_half():
    # Worst-case stuffing: 8-byte frame 135 bits (7 407 frames/s at 1 Mbit/s), 111 without.
    assert frame_bits(8) == 135 and frame_bits(8, worst_case_stuffing=False) == 111
    assert frame_bits(0) == 55  # 47 + floor(33/4)
    _, vehicle, total = bus_load(DB, 500.0)
    assert vehicle <= 0.50 and total > vehicle  # the I/O frames ride on the emulator's bus only
    _, vehicle_1k, _ = bus_load(DB, 1000.0)
    assert vehicle_1k > vehicle  # control-loop frames follow the rate


def test_bench_io_is_marked_apart_from_the_vehicle_can():
    # The frames that stand for wiring: the plant's sensor samples, each slave's analog inputs,
    # each power stage's drive, the plant's own heartbeat; and the bench's instruments (the true
    # pitch and yaw). Everything else is the scooter's CAN.
    io = {m.name for m in DB.messages if can_dbc.is_io(m)}
    assert io == {"PLANT_SENSORS", "PLANT_MOTOR_L_SENSE", "PLANT_MOTOR_R_SENSE", "MOTOR_L_DRIVE",
                  "MOTOR_R_DRIVE", "PLANT_HEARTBEAT", "PLANT_TRUTH", "BENCH_RIDER"}
    assert {can_dbc.role(m) for m in DB.messages} == {"vehicle", "io"}
    # The plant neither reads what a board reports about itself nor a vehicle frame that
    # could change the physics: its inputs are the drive frames and the bench's rider (both
    # bench I/O), and telemetry to record.
    plant_rx = {m.name for m in DB.messages if "PLANT" in m.receivers}
    assert plant_rx == {"MOTOR_L_DRIVE", "MOTOR_R_DRIVE", "MASTER_TELEMETRY", "BENCH_RIDER"}
    assert all(can_dbc.is_io(m) for m in DB.messages if "PLANT" in m.receivers
               and m.name != "MASTER_TELEMETRY")


def test_timeouts_come_from_the_dbc_in_cycles():
    # SilTimeoutCycles x the cycle time: control-loop frames cycle at the control period.
    sensors, status = DB.get_message_by_name("PLANT_SENSORS"), DB.get_message_by_name("MOTOR_L_STATUS")
    assert can_dbc.timeout_s(sensors, 500.0) == pytest.approx(0.020)
    assert can_dbc.timeout_s(sensors, 100.0) == pytest.approx(0.100)
    assert can_dbc.timeout_s(status, 500.0) == pytest.approx(0.050)
    assert can_dbc.timeout_s(DB.get_message_by_name("MASTER_HEARTBEAT"), 500.0) == pytest.approx(0.3)
    assert can_dbc.timeout_s(DB.get_message_by_name("MASTER_TELEMETRY"), 500.0) is None
    assert can_dbc.bitrate(DB) == 1_000_000
    # The boards take them from there.
    master = MasterBoard(DB)
    assert master._sensor_watchdog.limit_s == pytest.approx(0.020)
    assert master._motor_watchdogs["L"].limit_s == pytest.approx(0.050)


def test_enums_match_dbc_value_tables():
    hmi = DB.get_message_by_name("MASTER_HMI")
    assert {v: str(k) for v, k in hmi.get_signal_by_name("State").choices.items()} == {
        s.value: s.name for s in MasterState}
    assert {v: str(k) for v, k in hmi.get_signal_by_name("FaultCode").choices.items()} == {
        f.value: f.name for f in FaultCode}


def _sensor_frame(port, gyro=1525):
    return port.encode("PLANT_SENSORS", {"AccelFwd": 2048, "AccelUp": 2420, "Gyro": gyro,
                                         "Handlebar": 2048}, 0.0)


def test_receiving_board_rejects_flipped_bit_and_wrong_counter():
    plant_port = CanPort(DB, "PLANT")
    master = MasterBoard(DB)
    good = _sensor_frame(plant_port)
    master.tick(0.0, [good])
    assert master.port.stats.accepted == 1 and master._sample.gyro_rate == GYRO.to_si(1525)
    # A flipped bit anywhere in the payload: CRC mismatch, frame dropped and counted.
    corrupt = _sensor_frame(plant_port, gyro=1600)
    data = bytearray(corrupt.data)
    data[3] ^= 0x04
    bad = can.Message(arbitration_id=corrupt.arbitration_id, data=data, is_extended_id=False)
    master.tick(0.002, [bad])
    assert master.port.stats.crc_errors == 1 and master._sample.gyro_rate == GYRO.to_si(1525)
    # The same (valid) frame again: repeated counter.
    master.tick(0.004, [good])
    assert master.port.stats.counter_errors == 1
    # A frame from far ahead in the sequence: out of sequence, rejected, then resynchronised.
    for _ in range(6):
        skipped = _sensor_frame(plant_port)
    master.tick(0.006, [skipped])
    assert master.port.stats.counter_errors == 2
    master.tick(0.008, [_sensor_frame(plant_port, gyro=1530)])
    assert master.port.stats.accepted == 2 and master._sample.gyro_rate == GYRO.to_si(1530)
    assert master.port.stats.rejected == 3


@pytest.mark.slow
def test_dbc_path_names_the_file_the_boards_load(tmp_path):
    """`escooter-sil dbc --path`: where the shipped DBC is (inside the installed package), for
    tools such as `cantools decode`; a --dbc that is no DBC is refused, not printed."""
    res = escooter("dbc", "--path", cwd=tmp_path, timeout=60)
    assert res.returncode == 0, res.stderr
    path = Path(res.stdout.strip())
    assert path.is_absolute() and path.read_bytes() == can_dbc.DBC_PATH.read_bytes()
    assert [m.name for m in cantools.database.load_file(str(path)).messages] == \
        [m.name for m in can_dbc.default_database().messages]
    (tmp_path / "junk.dbc").write_bytes(bytes(range(256)))
    res = escooter("dbc", "--path", "--dbc", "junk.dbc", cwd=tmp_path, timeout=60)
    assert res.returncode == 2 and res.stdout == "" and "not a DBC" in res.stderr


def test_the_board_contract_in_docs_is_what_the_dbc_and_the_firmware_say():
    """docs/board-contract.md is generated (escooter-sil dbc --contract): a DBC or firmware
    change that alters it without regenerating the file fails here."""
    from hil.tools.contract import render

    text = (Path(__file__).resolve().parents[1] / "docs" / "board-contract.md").read_text(encoding="utf-8")
    assert text == render(DB)


def test_the_contract_worked_example_is_a_frame_our_receivers_accept():
    """The example's bytes, read back by the master's CAN port: a wrong CRC or byte order in
    the contract would be rejected here."""
    import re

    from hil.tools.contract import render

    frame_text = re.search(r"on the bus \(candump\): `([0-9A-F]{3})#([0-9A-F]+)`", render(DB))
    port = CanPort(DB, "MASTER")
    msg = can.Message(arbitration_id=int(frame_text.group(1), 16),
                      data=bytes.fromhex(frame_text.group(2)), is_extended_id=False)
    name, signals = port.decode(msg)
    assert name == "PLANT_SENSORS" and signals["Gyro"] == 1525 and signals["Counter"] == 5
    assert port.stats.crc_errors == 0
