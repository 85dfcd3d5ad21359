"""The board contract (``docs/board-contract.md``): what a board must do to take a seat on the
bus, generated from the DBC and the firmware's own constants so that it cannot drift.

``escooter-sil dbc --contract`` prints it; a test checks that the file in docs/ is what this
module makes of the shipped DBC.
"""

from __future__ import annotations

import inspect

import can

import can_dbc
from firmware.app.sensor_loss import MAX_LIMIT_S
from firmware.boards.hmi import HmiBoard
from firmware.boards.master import MasterBoard
from firmware.boards.motor import MotorBoard
from firmware.config import CONTROL_RATE_RANGE_HZ, DEFAULT_CONTROL_RATE_HZ, MasterConfig
from firmware.hal import calibration, e2e
from firmware.hal.can_port import is_protected
from hil.running.boards import BOARD_NAMES
from plant.board import PlantBoard
from plant.params import ScooterParams
from plant.sensors import SensorConfig


def _default(board_class, parameter: str):
    return inspect.signature(board_class.__init__).parameters[parameter].default


# Each board's tick within the control period (lockstep's schedule, real time's release
# offsets), as the board classes set it; the HMI ticks every 100 ms at its offset.
PHASES = {"PLANT": _default(PlantBoard, "phase"), "MASTER": _default(MasterBoard, "phase"),
          "MOTOR_L": _default(MotorBoard, "phase"), "MOTOR_R": _default(MotorBoard, "phase")}
HMI_PERIOD_S, HMI_PHASE = _default(HmiBoard, "period_s"), _default(HmiBoard, "phase")
EXAMPLE = ("PLANT_SENSORS", {"AccelFwd": 2048, "AccelUp": 2420, "Gyro": 1525, "Handlebar": 2048},
           5)  # message, signals, counter

CALIBRATION_S = MasterConfig.calibration_s  # the default, as the start-up text says
BEHAVIOUR = f"""\
## What the boards do

- **Start-up.** The master waits for PLANT_SENSORS and both MOTOR_x_STATUS, then holds still
  for its calibration ({CALIBRATION_S:g} s by default: the gyro's zero-rate offset is averaged), then sends
  `Enable = 1` with its torque commands. The plant holds the scooter until a power stage first
  switches its gates on (`GateEnable = 1` in MOTOR_x_DRIVE): that instant is t = 0 of a
  scenario.
- **Heartbeats.** Every board sends `<NODE>_HEARTBEAT` every 100 ms with its state in
  `NodeState` and an `AliveCounter` that counts up by one (mod 256). The HMI names a board lost
  after 3 heartbeat cycles without one.
- **EMERGENCY.** The master sends it on entering FAULT and every 100 ms while in FAULT, with its
  fault code. A motor slave that receives it switches its gates off at once (setpoint 0,
  `GateEnable = 0`) and stays off. While in FAULT the master's torque commands go on with
  `Enable = 0`.
- **A motor slave** turns `TorqueCmd` into a phase-current setpoint (command / Kt, within its
  ratings) in MOTOR_x_DRIVE, once per period. Without a torque command for the message's
  timeout it ramps the setpoint to zero and switches the gates off. Its MOTOR_x_STATUS reports
  what it measures from PLANT_MOTOR_x_SENSE: torque = Kt x measured current, hall speed,
  current, temperature, fault bits.
- **The plant** (the physics) acts on MOTOR_x_DRIVE alone (it reads MASTER_TELEMETRY only to
  record the estimate beside the truth in states.csv): each setpoint acts from its frame's
  receive time, through the power stage's current loop. A stage whose MOTOR_x_DRIVE is
  missing for its timeout switches its gates off and the wheel coasts. The plant never reads
  a status.
- **The master's reactions** to missing or bad frames are in `docs/faults.md` ("What the
  firmware does about it"); a replacement master should react at least as safely.
"""


def _signs() -> list[str]:
    """Signs, axes and conversions: what the DBC's layouts do not say."""
    p, mount = ScooterParams(), SensorConfig().mount_height_m
    cfg = MasterConfig()
    lsb_mv = calibration.ADC_LSB_V * 1e3
    return [
        "## Signs, axes and conversions",
        "",
        f"- **ADC counts**: 12-bit, one count = {calibration.ADC_VREF_V:g} V / "
        f"{1 << calibration.ADC_BITS} = {lsb_mv:.4f} mV; the converter rounds to the nearest "
        "count and saturates at 0 and 4095. SI = (counts x LSB - zero) / sensitivity, with the "
        "zero and sensitivity of each channel in its message's comment (below).",
        "- **Pitch** theta > 0: the body leans forward. The gyro reads +theta' plus a zero-rate "
        "offset (calibrate it while the scooter is held still).",
        "- **Accelerometer**: `AccelFwd` and `AccelUp` are the specific force along the body's "
        "forward and up axes, so at rest the tilt is atan2(-f_fwd, f_up). It is mounted "
        f"{mount:g} m above the axle: riding, it also feels the axle's acceleration and its own "
        "h x theta'' and h x theta'^2, which a filter must take out or trust the gyro over.",
        "- **Torque** `TorqueCmd` > 0 on both wheels (C_theta = C_L + C_R > 0) pushes the body "
        "back and drives the scooter forward: a forward lean needs positive torque. Yaw delta "
        "> 0 turns right (the left wheel runs ahead), driven by C_delta = C_L - C_R.",
        f"- **Wheel speed** `WheelSpeed` is the rotor's speed relative to the body (the hall "
        f"sensor's); the axle moves at R x (WheelSpeed + theta'), R = {p.wheel_radius:g} m; the wheels are "
        f"D = {p.track_width:g} m apart, so the yaw rate is R x (w_L - w_R) / D.",
        "- **Handlebar** > 0 asks for a right turn; our master takes its angle as the yaw "
        "reference.",
        "",
        "## Deadlines and the master's limits",
        "",
        "- A frame is used at the receiver's next tick (table above): a torque command must be "
        f"on the bus before the motor slaves' tick at {PHASES['MOTOR_L']:g} T to act in the "
        "period of the sample it answers; later, it acts one period later.",
        f"- Our master's limits, which a replacement should meet: FAULT TILT_LIMIT beyond "
        f"|theta| = {cfg.tilt_cutoff_rad:g} rad; FAULT SENSOR_TIMEOUT within {MAX_LIMIT_S:g} s "
        "of the last PLANT_SENSORS (plus a period); FAULT MOTOR_TIMEOUT on a status's timeout; "
        "FAULT MOTOR_FAULT on its over-speed or over-temperature bit; FAULT CALIBRATION_MOVED "
        f"when the scooter moves during the {cfg.calibration_s:g} s calibration. "
        "`MASTER_TELEMETRY` G1Hat and TauHat are the adaptive law's estimates: a law without "
        "them sends 0.",
        "",
    ]


def _ms(seconds: float | None) -> str:
    return "-" if seconds is None else f"{seconds * 1e3:g} ms"


def _cycle(msg, rate: float) -> str:
    cycle = _ms(can_dbc.cycle_s(msg, rate))
    return f"{cycle} (each period)" if can_dbc.is_control_loop(msg) else cycle


def _frames_table(msgs, rate: float, sent: bool) -> list[str]:
    who = "receivers" if sent else "sender"
    rows = [f"| ID | message | DLC | cycle | timeout | E2E | {who} |", "|---|---|---|---|---|---|---|"]
    for m in msgs:
        peers = can_dbc.receivers_label(m) if sent else ", ".join(m.senders)
        rows.append(f"| 0x{m.frame_id:03X} | {m.name} | {m.length} | {_cycle(m, rate)} | "
                    f"{_ms(can_dbc.timeout_s(m, rate))} | {'yes' if is_protected(m) else '-'} | {peers} |")
    return rows


def _signals_table(msg) -> list[str]:
    rows = ["| signal | start bit | length | byte order | type | scale | offset | range | unit |",
            "|---|---|---|---|---|---|---|---|---|"]
    for s in msg.signals:
        order = "little endian" if s.byte_order == "little_endian" else "big endian"
        unit = s.unit or "-"
        rows.append(f"| {s.name} | {s.start} | {s.length} | {order} | "
                    f"{'signed' if s.is_signed else 'unsigned'} | {s.scale:g} | {s.offset:g} | "
                    f"{s.minimum:g} .. {s.maximum:g} | {unit} |")
    return rows


def _example(db) -> list[str]:
    name, signals, counter = EXAMPLE
    msg = db.get_message_by_name(name)
    data = bytearray(msg.encode({**signals, "Counter": counter, "CRC": 0}, strict=False))
    covered = bytes([(msg.frame_id >> 8) & 0xFF, msg.frame_id & 0xFF]) + bytes(data[:-1])
    crc = e2e.crc8_sae_j1850(covered)
    data[-1] = crc
    frame = can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False)
    values = ", ".join(f"{k} = {v}" for k, v in signals.items())
    return [
        f"A {name} frame (ID 0x{msg.frame_id:03X}) with {values} and Counter = {counter}:",
        "",
        f"- data with the CRC byte still 0: `{bytes(data[:-1]).hex(' ').upper()} 00`",
        f"- the bytes the CRC covers (ID high, ID low, data[0..{msg.length - 2}]): "
        f"`{covered.hex(' ').upper()}`",
        f"- CRC-8/SAE-J1850 of those: 0x{crc:02X}, written into the last byte",
        f"- on the bus (candump): `{frame.arbitration_id:03X}#{bytes(frame.data).hex().upper()}`",
    ]


def render(db, rate_hz: float = DEFAULT_CONTROL_RATE_HZ) -> str:
    """The contract as Markdown, at the control rate ``rate_hz``."""
    messages = sorted(db.messages, key=lambda m: m.frame_id)
    lines = [*_the_bus(db, rate_hz), *_within_a_period(1e3 / rate_hz), *_protection(db)]
    for board, node in BOARD_NAMES.items():
        sent = [m for m in messages if node in m.senders]
        received = [m for m in messages if node in m.receivers]
        lines += [f"## {node} (`{board}`)", "", "Sends:", "", *_frames_table(sent, rate_hz, True),
                  "", "Receives:", "", *_frames_table(received, rate_hz, False), ""]
    lines += _layouts(messages)
    lines += [*_signs(), BEHAVIOUR]
    return "\n".join(lines)


def _the_bus(db, rate_hz: float) -> list[str]:
    """The title and what the bus is: bit rate, control rate, timeouts, bench I/O frames."""
    lo, hi = CONTROL_RATE_RANGE_HZ
    return [
        "# The board contract",
        "",
        "<!-- generated by `escooter-sil dbc --contract` from can_dbc/escooter.dbc and the "
        "firmware's constants; tests/test_dbc.py checks that this file matches -->",
        "",
        "What a board must do to take a seat on the bus in place of one of ours: the frames it "
        "sends and expects, when, and how they are protected. The DBC "
        "(`escooter-sil dbc --path`) is the source of every ID, layout, cycle and timeout "
        "below.",
        "",
        "## The bus",
        "",
        f"- Classic CAN, 11-bit IDs, {can_dbc.bitrate(db) / 1e6:g} Mbit/s (the DBC's `Baudrate`). "
        "A lower ID wins arbitration.",
        f"- Control rate {rate_hz:g} Hz (period {1e3 / rate_hz:g} ms); `escooter-sil run --rate` "
        f"sets it from {lo:g} to {hi:g} Hz. Messages marked *each period* (`SilControlLoop`) are "
        "sent once per control period, at any rate; the others at their `GenMsgCycleTime`.",
        "- A receiver declares a message missing after its `SilTimeoutCycles` cycle times "
        "without one (the *timeout* column).",
        "- The emulator's bus also carries bench I/O frames (`SilRole` = io) that stand for "
        "wiring: the ADC samples the plant takes for a board (PLANT_SENSORS, "
        "PLANT_MOTOR_x_SENSE), a motor slave's power-stage output (MOTOR_x_DRIVE) and the "
        "plant's heartbeat. A board that replaces ours reads and writes them as if they were "
        "its pins.",
        "- The DIAG_ frames are UDS over ISO-TP (docs/diagnostics.md), sent only when a tester "
        "asks: our ECUs answer them; a board of yours need not (a run asks only its own boards).",
        "",
    ]


# What each board has in hand at its tick.
AT_TICK = {"PLANT": "the drive frames of the previous period; samples the sensors",
           "MASTER": "this period's PLANT_SENSORS and the motor statuses of the previous one",
           "MOTOR_L": "this period's torque command and sense frame",
           "MOTOR_R": "this period's torque command and sense frame"}


def _within_a_period(period_ms: float) -> list[str]:
    """Each board's tick within the control period, and what it has by then."""
    lines = [
        "## When within a period",
        "",
        "Each board ticks once per control period at a fixed offset, reads what arrived since "
        "its previous tick, and sends its frames at its tick:",
        "",
        "| board | tick at | so it has |",
        "|---|---|---|",
    ]
    for node, phase in PHASES.items():
        lines.append(f"| {node} | {phase * period_ms:g} ms ({phase:g} T) | {AT_TICK[node]} |")
    lines.append(f"| HMI | {HMI_PHASE * HMI_PERIOD_S * 1e3:g} ms of every {HMI_PERIOD_S * 1e3:g} ms "
                 f"| the display data and heartbeats since its previous tick |")
    return lines + [
        "",
        "Frames are taken at ticks only (time-triggered): a frame that arrives between two "
        "ticks waits for the next one.",
        "",
    ]


def _protection(db) -> list[str]:
    """End-to-end protection: the CRC, the counter, what a receiver rejects, a worked example."""
    return [
        "## End-to-end protection",
        "",
        "Messages with `Counter` and `CRC` signals (*E2E* = yes below) are protected as in "
        "AUTOSAR E2E profile 1:",
        "",
        f"- **CRC**: CRC-8/SAE-J1850, polynomial 0x{e2e.CRC8_POLY:02X}, initial value "
        f"0x{e2e.CRC8_INIT:02X}, no reflection, final XOR 0x{e2e.CRC8_XOROUT:02X} (check value "
        f"0x{e2e.crc8_sae_j1850(b'123456789'):02X} for the ASCII bytes `123456789`). It covers the "
        "two bytes of the 11-bit CAN ID, big-endian (high byte first), then every data byte but "
        "the last, which carries the CRC. Including the ID catches a payload sent under the "
        "wrong ID.",
        f"- **Counter**: 4 bits, +1 per frame sent, modulo {e2e.COUNTER_MODULO}, starting "
        "anywhere.",
        f"- **A receiver** accepts a frame whose counter advanced by 1 to {e2e.MAX_COUNTER_DELTA} "
        f"(up to {e2e.MAX_COUNTER_DELTA - 1} lost in between). It rejects a frame whose counter "
        f"did not advance (a repeat), or advanced by more than {e2e.MAX_COUNTER_DELTA} (out of "
        "sequence: it resynchronises on it and takes the next one). It also rejects a bad CRC, and "
        "a length other than the DLC.",
        f"- **Rejected frames become a fault** like a CAN controller's error counter: "
        f"+{e2e.BAD_FRAME_WEIGHT} per rejected frame, -1 per good one. At {e2e.BAD_FRAME_WEIGHT} "
        "x the message's timeout cycles the receiver faults. Frames that are all bad are a fault "
        "within the timeout, and scattered bad frames never add up.",
        "",
        "Worked example:",
        "",
        *_example(db),
        "",
    ]


def _layouts(messages) -> list[str]:
    """Every message's signals, with the DBC's comments and value names."""
    lines = ["## Message layouts", "",
             "Start bits and byte order as in the DBC (cantools' numbering); physical = raw x "
             "scale + offset.", ""]
    for m in messages:
        comment = f" {m.comment}" if m.comment else ""
        lines += [f"### 0x{m.frame_id:03X} {m.name} ({m.length} bytes, from "
                  f"{', '.join(m.senders)})", "", comment.strip() or "-", "", *_signals_table(m), ""]
        notes = [f"- {s.name}: {s.comment}" for s in m.signals if s.comment]
        notes += [f"- {s.name} values: " + ", ".join(f"{k} {v}" for k, v in sorted(s.choices.items()))
                  for s in m.signals if s.choices]
        if notes:
            lines += [*notes, ""]
    return lines
