"""The data identifiers (DIDs) the ECUs answer, their routines, and the security algorithm.

One table for the servers and the tester: a DID's number, name, encoding (a ``struct`` format,
big-endian as UDS is) and which boards have it. Numbers are unique across boards, so a tester
needs no per-board table. Writable DIDs are calibration: written only in the extended session
after SecurityAccess, into the running firmware's RAM (a power cycle restores the scooter's
configured values).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

ALL = ("MASTER", "MOTOR_L", "MOTOR_R", "HMI")


@dataclass(frozen=True)
class Did:
    number: int
    name: str
    fmt: str  # struct format of its value, big-endian
    unit: str
    boards: tuple[str, ...]
    writable: bool = False
    text: bool = False  # an ASCII string of the length ``fmt`` gives

    def encode(self, value) -> bytes:
        if self.text:
            return str(value).encode("ascii")[: self.size].ljust(self.size, b"\0")
        return struct.pack(self.fmt, *(value if isinstance(value, tuple) else (value,)))

    def decode(self, data: bytes):
        if self.text:
            return data.rstrip(b"\0").decode("ascii", "replace")
        values = struct.unpack(self.fmt, data)
        return values[0] if len(values) == 1 else values

    @property
    def size(self) -> int:
        return struct.calcsize(self.fmt)


DIDS: tuple[Did, ...] = (
    Did(0xF195, "software_version", ">16s", "", ALL, text=True),
    Did(0xF1A0, "dbc_hash", ">8s", "sha256 of the DBC, first 8 bytes", ALL),
    Did(0xF1A1, "frame_counters", ">IIII", "accepted, lost, rejected (CRC or counter), wrong DLC", ALL),
    Did(0xF1A2, "can_controller", ">BBBH", "state (0 active, 1 passive, 2 bus-off), TEC, REC, bus-offs", ALL),
    Did(0x0100, "pitch_estimate", ">f", "rad", ("MASTER",)),
    Did(0x0101, "g1_hat", ">f", "", ("MASTER",)),
    Did(0x0102, "tau_hat", ">f", "", ("MASTER",)),
    Did(0x0103, "speed", ">f", "m/s", ("MASTER",)),
    Did(0x0104, "master_state", ">BB", "state, fault code (MASTER_HMI's value tables)", ("MASTER",)),
    Did(0x0105, "gyro_offset", ">f", "rad/s", ("MASTER",)),
    Did(0x0200, "gain_k1", ">f", "", ("MASTER",), writable=True),
    Did(0x0201, "gain_k2", ">f", "", ("MASTER",), writable=True),
    Did(0x0202, "gain_c1", ">f", "", ("MASTER",), writable=True),
    Did(0x0203, "gain_k4", ">f", "", ("MASTER",), writable=True),
    Did(0x0204, "gain_k5", ">f", "", ("MASTER",), writable=True),
    Did(0x0210, "kalman_q_angle", ">f", "rad^2", ("MASTER",), writable=True),
    Did(0x0211, "kalman_q_bias", ">f", "(rad/s)^2", ("MASTER",), writable=True),
    Did(0x0212, "kalman_r", ">f", "rad^2", ("MASTER",), writable=True),
    Did(0x0300, "wheel_speed", ">f", "rad/s", ("MOTOR_L", "MOTOR_R")),
    Did(0x0301, "phase_current", ">f", "A", ("MOTOR_L", "MOTOR_R")),
    Did(0x0302, "winding_temperature", ">f", "degC", ("MOTOR_L", "MOTOR_R")),
    Did(0x0303, "torque_command", ">f", "N m", ("MOTOR_L", "MOTOR_R")),
    Did(0x0304, "motor_faults", ">B", "MOTOR_x_STATUS Faults bits", ("MOTOR_L", "MOTOR_R")),
    Did(0x0400, "shown_speed", ">f", "m/s", ("HMI",)),
    Did(0x0401, "shown_pitch", ">f", "deg", ("HMI",)),
    Did(0x0402, "boards_alive", ">B", "bit 0 MASTER, 1 MOTOR_L, 2 MOTOR_R, 3 PLANT", ("HMI",)),
)
BY_NUMBER = {d.number: d for d in DIDS}
BY_NAME = {d.name: d for d in DIDS}

#: the snapshot record of every DTC (0x19 0x04, record 1): these DIDs, in this order
SNAPSHOT_RECORD = 0x01
SNAPSHOT_DIDS = (
    Did(0xDD00, "snapshot_time", ">I", "ms on the board's clock", ALL),
    Did(0xDD01, "snapshot_pitch", ">h", "0.01 deg (0x8000: unknown)", ALL),
    Did(0xDD02, "snapshot_speed", ">h", "0.01 m/s (0x8000: unknown)", ALL),
    Did(0xDD03, "snapshot_torque", ">h", "0.01 N m (0x8000: unknown)", ALL),
)
UNKNOWN_16 = -0x8000
#: extended data records (0x19 0x06): the occurrence counter, then the aging counter, 1 byte each
OCCURRENCE_RECORD, AGING_RECORD = 0x01, 0x02

GYRO_CALIBRATION = 0x0201  # RoutineControl identifier, master only
# A routine's status, the first byte of its results
ROUTINE_NEVER, ROUTINE_RUNNING, ROUTINE_DONE, ROUTINE_MOVED = 0, 1, 2, 3
ROUTINE_STATUS_NAMES = {ROUTINE_NEVER: "never run", ROUTINE_RUNNING: "running", ROUTINE_DONE: "done",
                        ROUTINE_MOVED: "aborted (moved)"}


@dataclass(frozen=True)
class Routine:
    number: int
    name: str
    boards: tuple[str, ...]
    results: str  # what requestRoutineResults returns


ROUTINES = (Routine(GYRO_CALIBRATION, "gyro_calibration", ("MASTER",),
                    "status (0 never run, 1 running, 2 done, 3 aborted: moved), offset as >f rad/s"),)

#: SecurityAccess level 1 (requestSeed 0x01, sendKey 0x02): key = rotl32(seed, 5) XOR KEY_MASK
SECURITY_LEVEL = 1
KEY_MASK = 0x5CA1AB1E


def key_for(seed: int) -> int:
    """The key that unlocks level 1 for ``seed`` (both 32-bit): what a tester computes."""
    rotated = ((seed << 5) | (seed >> 27)) & 0xFFFFFFFF
    return rotated ^ KEY_MASK


def scaled16(value: float | None, scale: float) -> int:
    """A snapshot value in a signed 16-bit record, saturated; UNKNOWN_16 when not known."""
    if value is None:
        return UNKNOWN_16
    return max(-0x7FFF, min(0x7FFF, round(value / scale)))


def for_board(node: str) -> dict[int, Did]:
    return {d.number: d for d in DIDS if node in d.boards}
