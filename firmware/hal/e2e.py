"""End-to-end protection of control-critical frames: CRC-8/SAE-J1850 and a 4-bit rolling counter.

CRC-8/SAE-J1850: polynomial 0x1D, init 0xFF, no reflection, final XOR 0xFF (check value 0x4B for
b"123456789"). It covers the two CAN-ID bytes (big-endian) followed by every data byte but the
last, which carries the CRC; including the ID catches a payload arriving under the wrong ID.

The counter check follows AUTOSAR E2E profile 1: a frame whose counter did not advance is a
repeat, one that advanced by more than ``MAX_COUNTER_DELTA`` is out of sequence (stale, or too
many lost in between); both are rejected, and the receiver re-synchronises on the latter.

``ErrorScore`` decides when rejected frames become a fault, like a CAN controller's error
counter: a bad frame adds ``BAD_FRAME_WEIGHT``, a good one takes 1 off. Frames that are all bad
reach a limit of ``BAD_FRAME_WEIGHT`` x N after N frames; with fewer than one bad frame in
``BAD_FRAME_WEIGHT`` + 1 the score drifts back to zero, so scattered losses never add up.
"""

from __future__ import annotations

from dataclasses import dataclass

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOROUT = 0xFF
COUNTER_MODULO = 16
MAX_COUNTER_DELTA = 3  # accept up to two lost frames in a row
BAD_FRAME_WEIGHT = 4


def _table(poly: int) -> tuple[int, ...]:
    out = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        out.append(crc)
    return tuple(out)


_CRC8_TABLE = _table(CRC8_POLY)


def crc8_sae_j1850(data: bytes | bytearray, crc: int = CRC8_INIT) -> int:
    table = _CRC8_TABLE
    for b in data:
        crc = table[crc ^ b]
    return crc ^ CRC8_XOROUT


def frame_crc(frame_id: int, data: bytes | bytearray) -> int:
    """CRC over the ID bytes and data[:-1] (the last byte is where the CRC goes)."""
    table = _CRC8_TABLE
    crc = table[table[CRC8_INIT ^ ((frame_id >> 8) & 0xFF)] ^ (frame_id & 0xFF)]
    for b in data[:-1]:
        crc = table[crc ^ b]
    return crc ^ CRC8_XOROUT


@dataclass
class CounterCheck:
    """Receiver-side sequence state of one protected message."""

    last: int | None = None

    def check(self, counter: int) -> tuple[str, int]:
        """Returns (verdict, frames lost): 'ok', 'repeated' or 'out_of_sequence'."""
        if self.last is None:
            self.last = counter
            return "ok", 0
        delta = (counter - self.last) % COUNTER_MODULO
        if delta == 0:
            return "repeated", 0
        self.last = counter
        if delta > MAX_COUNTER_DELTA:
            return "out_of_sequence", 0
        return "ok", delta - 1


class ErrorScore:
    """Leaky count of one message's bad frames (see the module's docstring)."""

    __slots__ = ("value",)

    def __init__(self) -> None:
        self.value = 0

    def bad(self) -> None:
        self.value += BAD_FRAME_WEIGHT

    def good(self) -> None:
        if self.value:
            self.value -= 1
