"""Nominal bus load of the CAN matrix: frame lengths with worst-case bit stuffing.

A classic frame with an 11-bit ID and n data bytes has 8n + 47 bits on the wire (SOF, ID, RTR,
IDE, r0, DLC, data, CRC, delimiters, ACK, EOF, 3 bits interframe space). Of them 34 + 8n bits
(SOF through CRC) are subject to stuffing, which at worst adds one bit per four after the first:
floor((34 + 8n - 1) / 4) (Davis, Burns, Bril, Lukkien 2007). At 1 Mbit/s an 8-byte frame takes
135 bits worst case (7 407 frames/s) and 111 without stuffing (9 009 frames/s).
"""

from __future__ import annotations

from dataclasses import dataclass

from cantools.database.can import Message

import can_dbc
from can_dbc import cycle_s
from hil.canbus.frames import worst_case_bits


def frame_bits(dlc: int, worst_case_stuffing: bool = True) -> int:
    """A standard frame's bits on the wire, intermission included (``hil.canbus.frames``)."""
    return worst_case_bits(dlc) if worst_case_stuffing else 8 * dlc + 47


@dataclass(frozen=True)
class MessageLoad:
    msg: Message
    period_s: float | None
    bits: int

    @property
    def frames_per_s(self) -> float:
        return 1.0 / self.period_s if self.period_s else 0.0

    @property
    def bits_per_s(self) -> float:
        return self.frames_per_s * self.bits


def bus_load(db, control_rate_hz: float | None = None, bitrate: int | None = None,
             worst_case_stuffing: bool = True) -> tuple[list[MessageLoad], float, float]:
    """(per-message loads, load of the vehicle frames, load of all frames), the loads as
    fractions of the bitrate (default: the DBC's). The vehicle frames are what the real
    scooter's bus carries; the bench I/O frames exist only in the emulator."""
    bitrate = bitrate or can_dbc.bitrate(db)
    rows = [MessageLoad(m, cycle_s(m, control_rate_hz), frame_bits(m.length, worst_case_stuffing))
            for m in sorted(db.messages, key=lambda m: m.frame_id)]
    vehicle = sum(r.bits_per_s for r in rows if not can_dbc.is_io(r.msg))
    return rows, vehicle / bitrate, sum(r.bits_per_s for r in rows) / bitrate
