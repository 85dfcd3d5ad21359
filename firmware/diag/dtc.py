"""Fault memory: every fault a board detects is a diagnostic trouble code (DTC), ISO 14229-1.

Each DTC the catalogue below defines has a record in the board's memory once it failed: its
status byte (the bits of ISO 14229-1 Annex D.2), an occurrence counter (how many times it went
from passed to failed), an aging counter (operation cycles since it last failed) and a
snapshot of the board's view at its first failure (time, pitch, speed, torque).

The monitors report edges: ``fail`` when a condition starts, ``passed`` when it ends. A
confirmed DTC stays confirmed until it is cleared (0x14) or it ages out: ``AGING_CYCLES``
operation cycles without failing. An operation cycle is a power cycle of the board
(``start_operation_cycle``: a kill with ``restart_at_s``, an ECUReset, the next run on the same
NVM).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

# DTC status bits, ISO 14229-1 D.2
TEST_FAILED = 0x01
TEST_FAILED_THIS_CYCLE = 0x02
PENDING = 0x04
CONFIRMED = 0x08
NOT_COMPLETED_SINCE_CLEAR = 0x10
FAILED_SINCE_CLEAR = 0x20
NOT_COMPLETED_THIS_CYCLE = 0x40
WARNING_INDICATOR = 0x80
#: the status bits these boards support (DTCStatusAvailabilityMask): no warning lamp
STATUS_AVAILABILITY = 0x7F
AGING_CYCLES = 40  # operation cycles without a failure before a confirmed DTC is forgotten
COUNTER_MAX = 255  # the occurrence and aging counters are one byte each


@dataclass(frozen=True)
class DtcDefinition:
    """One DTC of the catalogue: its 3-byte number (SAE J2012 code and failure type byte), the
    boards that set it, and what detects it and what the board does then."""

    number: int
    name: str
    boards: tuple[str, ...]
    condition: str
    reaction: str

    @property
    def code(self) -> str:
        """The DTC as a technician reads it: ``C1002-00``."""
        return dtc_code(self.number)


def dtc_code(number: int) -> str:
    """SAE J2012 notation of a 3-byte DTC: system letter, four digits, failure type byte."""
    high = number >> 8
    letter = "PCBU"[high >> 14]
    return f"{letter}{(high >> 12) & 0x3}{high & 0xFFF:03X}-{number & 0xFF:02X}"


def _number(code: str) -> int:
    """``C1002`` -> 0x500200: the letter's two bits, then the digits; failure type 00."""
    letter, digits = "PCBU".index(code[0]), code[1:]
    return ((letter << 14) | (int(digits[0]) << 12) | int(digits[1:], 16)) << 8


MASTER = ("MASTER",)
MOTORS = ("MOTOR_L", "MOTOR_R")
ECUS = ("MASTER", "MOTOR_L", "MOTOR_R", "HMI")
CATALOGUE: tuple[DtcDefinition, ...] = (
    DtcDefinition(_number("C1001"), "SENSOR_TIMEOUT", MASTER,
                  "PLANT_SENSORS missing beyond the sensor-loss strategy's limit",
                  "FAULT: torque off, EMERGENCY"),
    DtcDefinition(_number("C1002"), "MOTOR_TIMEOUT", MASTER,
                  "a MOTOR_x_STATUS older than its DBC timeout",
                  "FAULT: torque off, EMERGENCY"),
    DtcDefinition(_number("C1003"), "MOTOR_FAULT", MASTER,
                  "a motor slave reports over-speed or over-temperature",
                  "FAULT: torque off, EMERGENCY"),
    DtcDefinition(_number("C1004"), "TILT_LIMIT", MASTER,
                  "the pitch estimate beyond the tilt cut-off",
                  "FAULT: torque off, EMERGENCY"),
    DtcDefinition(_number("C1005"), "BAD_FRAMES", MASTER,
                  "a supervised message's bad-frame score at its limit",
                  "FAULT: torque off, EMERGENCY"),
    DtcDefinition(_number("C1006"), "CALIBRATION_MOVED", MASTER,
                  "the gyro moved while the scooter was held still for calibration",
                  "FAULT: torque off, EMERGENCY"),
    DtcDefinition(_number("C1007"), "NON_FINITE", MASTER,
                  "the control law gave NaN or infinity",
                  "FAULT: torque off, EMERGENCY"),
    DtcDefinition(_number("C1101"), "COMMAND_TIMEOUT", MOTORS,
                  "its MASTER_TORQUE_CMD_x older than its DBC timeout",
                  "setpoint ramps down, fault bit 2 in MOTOR_x_STATUS"),
    DtcDefinition(_number("C1102"), "OVER_TEMPERATURE", MOTORS,
                  "measured winding temperature above the limit",
                  "gates off, fault bit 1"),
    DtcDefinition(_number("C1103"), "OVER_SPEED", MOTORS,
                  "back-EMF above the bus voltage",
                  "gates off, fault bit 0"),
    DtcDefinition(_number("U1100"), "LOST_COMMUNICATION_MASTER", ("HMI",),
                  "MASTER_HEARTBEAT older than its DBC timeout",
                  "the screen shows MASTER-"),
    DtcDefinition(_number("U1101"), "LOST_COMMUNICATION_MOTOR_L", ("HMI",),
                  "MOTOR_L_HEARTBEAT older than its DBC timeout",
                  "the screen shows MOTOR_L-"),
    DtcDefinition(_number("U1102"), "LOST_COMMUNICATION_MOTOR_R", ("HMI",),
                  "MOTOR_R_HEARTBEAT older than its DBC timeout",
                  "the screen shows MOTOR_R-"),
    DtcDefinition(_number("U0073"), "CAN_BUS_OFF", ECUS,
                  "the board's CAN controller went bus-off (TEC past 255)",
                  "the driver's recovery: 5 x 10 ms, then every 1 s"),
)
BY_NAME = {d.name: d for d in CATALOGUE}
BY_NUMBER = {d.number: d for d in CATALOGUE}


def catalogue_for(node: str) -> dict[int, DtcDefinition]:
    """The DTCs ``node`` (a DBC node name) can set, by number."""
    return {d.number: d for d in CATALOGUE if node in d.boards}


@dataclass(frozen=True)
class Snapshot:
    """The board's view at a DTC's first failure; None where the board does not know it (a
    motor slave has no pitch)."""

    time_s: float
    pitch_deg: float | None
    speed_m_s: float | None
    torque_nm: float | None

    def as_dict(self) -> dict:
        return {"time_s": self.time_s, "pitch_deg": self.pitch_deg,
                "speed_m_s": self.speed_m_s, "torque_nm": self.torque_nm}

    @classmethod
    def from_dict(cls, d: dict) -> Snapshot:
        return cls(float(d["time_s"]), _maybe(d["pitch_deg"]), _maybe(d["speed_m_s"]),
                   _maybe(d["torque_nm"]))


def _maybe(v) -> float | None:
    return None if v is None else float(v)


@dataclass
class DtcRecord:
    status: int = NOT_COMPLETED_SINCE_CLEAR | NOT_COMPLETED_THIS_CYCLE
    occurrences: int = 0
    aging: int = 0
    snapshot: Snapshot | None = None

    def as_dict(self) -> dict:
        return {"status": self.status, "occurrences": self.occurrences, "aging": self.aging,
                "snapshot": None if self.snapshot is None else self.snapshot.as_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> DtcRecord:
        snap = d.get("snapshot")
        return cls(int(d["status"]) & 0xFF, int(d["occurrences"]), int(d["aging"]),
                   None if snap is None else Snapshot.from_dict(snap))


@dataclass
class FaultMemory:
    """A board's DTC records, by number, as kept in its NVM. ``changed`` tells the board that
    the NVM copy is out of date."""

    node: str
    records: dict[int, DtcRecord] = field(default_factory=dict)
    changed: bool = False

    def __post_init__(self) -> None:
        self.catalogue = catalogue_for(self.node)

    def fail(self, name: str, snapshot: Snapshot) -> bool:
        """A monitor found its fault. True when this is a new occurrence (it had passed)."""
        number = BY_NAME[name].number
        assert number in self.catalogue, f"{self.node} cannot set {name}"
        rec = self.records.setdefault(number, DtcRecord())
        if rec.status & TEST_FAILED:
            return False
        rec.status |= (TEST_FAILED | TEST_FAILED_THIS_CYCLE | PENDING | CONFIRMED
                       | FAILED_SINCE_CLEAR)
        rec.status &= ~(NOT_COMPLETED_SINCE_CLEAR | NOT_COMPLETED_THIS_CYCLE)
        rec.occurrences = min(rec.occurrences + 1, COUNTER_MAX)
        rec.aging = 0
        if rec.snapshot is None:
            rec.snapshot = _finite(snapshot)
        self.changed = True
        return True

    def passed(self, name: str) -> None:
        """The condition ended: testFailed clears, the rest stays until cleared or aged out."""
        rec = self.records.get(BY_NAME[name].number)
        if rec is not None and rec.status & TEST_FAILED:
            rec.status &= ~TEST_FAILED
            self.changed = True

    def start_operation_cycle(self) -> None:
        """A power-up: every DTC one cycle older; pending ones that did not fail last cycle
        lose pending; confirmed ones that have not failed for AGING_CYCLES are forgotten."""
        for number in list(self.records):
            rec = self.records[number]
            if not rec.status & TEST_FAILED_THIS_CYCLE:
                rec.status &= ~PENDING
            rec.aging = min(rec.aging + 1, COUNTER_MAX)
            rec.status &= ~(TEST_FAILED | TEST_FAILED_THIS_CYCLE)
            rec.status |= NOT_COMPLETED_THIS_CYCLE
            if rec.aging >= AGING_CYCLES:
                del self.records[number]
        self.changed = True

    def clear(self) -> None:
        """ClearDiagnosticInformation: every record gone, as after a repair."""
        self.records.clear()
        self.changed = True

    def status_of(self, number: int) -> int:
        rec = self.records.get(number)
        return rec.status if rec is not None else NOT_COMPLETED_SINCE_CLEAR | NOT_COMPLETED_THIS_CYCLE

    def matching(self, mask: int) -> list[tuple[int, DtcRecord]]:
        """The records whose status has any bit of ``mask``, by DTC number."""
        return [(n, r) for n, r in sorted(self.records.items()) if r.status & mask & STATUS_AVAILABILITY]

    def as_dict(self) -> dict:
        return {f"{n:06X}": r.as_dict() for n, r in sorted(self.records.items())}

    def load(self, d: dict) -> None:
        records = {}
        for key, value in d.items():
            number = int(key, 16)
            if number not in self.catalogue:
                raise ValueError(f"DTC {key} is not one {self.node} can set")
            records[number] = DtcRecord.from_dict(value)
        self.records = records


def _finite(s: Snapshot) -> Snapshot:
    """NaN in a snapshot (a control law gone non-finite) is stored as unknown."""
    def ok(v):
        return v if v is None or math.isfinite(v) else None
    return Snapshot(s.time_s, ok(s.pitch_deg), ok(s.speed_m_s), ok(s.torque_nm))
