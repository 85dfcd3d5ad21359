"""A classic CAN frame bit by bit (ISO 11898-1): how long it holds the bus, with the stuff bits
its real bits need and its CRC-15, and the worst case the analysis assumes.

A data frame's bits from SOF to the CRC are subject to bit stuffing: after five equal bits the
transmitter inserts one of the opposite value, which counts towards the next five. Then come the
CRC delimiter, the ACK slot and delimiter and 7 bits of EOF (10 bits, never stuffed), and 3 bits
of intermission before the next frame may start. Standard (11-bit) frames::

    SOF | ID 11 | RTR | IDE | r0 | DLC 4 | data 8n | CRC 15 ‖ CRC del | ACK | ACK del | EOF 7 ‖ IFS 3

and extended (29-bit) ones: SOF | base ID 11 | SRR | IDE | ID 18 | RTR | r1 | r0 | DLC | data | CRC.
The receivers take a frame at its end of frame; the bus is free 3 bits later.

The bits are worked a byte at a time through tables built once (the CRC's, and the stuffing's
over every run a byte can start in): the lockstep computes every frame it carries.
"""

from __future__ import annotations

from dataclasses import dataclass

CRC15_POLY = 0x4599  # x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1
STUFF_RUN = 5  # equal bits after which one of the opposite value is inserted
TRAILER_BITS = 10  # CRC delimiter, ACK slot, ACK delimiter, EOF (7): never stuffed
EOF_BITS = 7
INTERMISSION_BITS = 3
STANDARD_HEADER_BITS = 19  # SOF, ID 11, RTR, IDE, r0, DLC 4
EXTENDED_HEADER_BITS = 39  # SOF, base ID 11, SRR, IDE, ID 18, RTR, r1, r0, DLC 4
CRC_BITS = 15


def _crc_bit(crc: int, bit: int) -> int:
    top = ((crc >> 14) & 1) ^ bit
    crc = (crc << 1) & 0x7FFF
    return crc ^ CRC15_POLY if top else crc


def _crc_table() -> list[int]:
    """The register after a byte, from a register whose top 8 bits were that byte."""
    table = []
    for byte in range(256):
        crc = 0
        for i in range(7, -1, -1):
            crc = _crc_bit(crc, (byte >> i) & 1)
        table.append(crc)
    return table


# Stuffing state: the last bit and how many equal ones ended the stream so far (0: none yet).
def _stuff_step(last: int, run: int, bit: int) -> tuple[int, int, int]:
    """(stuff bits inserted, last, run) after one more bit."""
    run = run + 1 if bit == last else 1
    if run == STUFF_RUN:
        return 1, bit ^ 1, 1  # the stuff bit is the opposite, and starts the next run
    return 0, bit, run


def _stuff_table() -> dict[tuple[int, int], list[tuple[int, int, int]]]:
    table = {}
    for last in (0, 1):
        for run in range(STUFF_RUN):
            row = []
            for byte in range(256):
                count, lst, rn = 0, last, run
                for i in range(7, -1, -1):
                    n, lst, rn = _stuff_step(lst, rn, (byte >> i) & 1)
                    count += n
                row.append((count, lst, rn))
            table[(last, run)] = row
    return table


def _flat_stuff_table(width: int) -> list[list[tuple[int, int]]]:
    """Per state (last * STUFF_RUN + run, after the first bit), per ``width``-bit chunk: (stuff
    bits inserted, the state after it)."""
    rows = []
    for state in range(2 * STUFF_RUN):
        row = []
        for chunk in range(1 << width):
            count, last, run = 0, state // STUFF_RUN, state % STUFF_RUN
            for i in range(width - 1, -1, -1):
                n, last, run = _stuff_step(last, run, (chunk >> i) & 1)
                count += n
            row.append((count, last * STUFF_RUN + run))
        rows.append(row)
    return rows


_CRC = _crc_table()
_STUFF = _stuff_table()
_STUFF8, _STUFF7 = _flat_stuff_table(8), _flat_stuff_table(7)


def crc15(value: int, nbits: int) -> int:
    """CRC-15/CAN of the ``nbits`` low bits of ``value``, first bit the most significant."""
    crc, lead = 0, nbits % 8
    for i in range(nbits - 1, nbits - 1 - lead, -1):
        crc = _crc_bit(crc, (value >> i) & 1)
    for byte in (value & ((1 << (nbits - lead)) - 1)).to_bytes((nbits - lead) // 8, "big"):
        crc = ((crc << 8) & 0x7FFF) ^ _CRC[((crc >> 7) ^ byte) & 0xFF]
    return crc


def stuff_bits(value: int, nbits: int) -> int:
    """How many stuff bits a transmitter inserts into the ``nbits`` low bits of ``value``."""
    count, last, run, lead = 0, -1, 0, nbits % 8
    for i in range(nbits - 1, nbits - 1 - lead, -1):
        n, last, run = _stuff_step(last, run, (value >> i) & 1)
        count += n
    for byte in (value & ((1 << (nbits - lead)) - 1)).to_bytes((nbits - lead) // 8, "big"):
        if last < 0:  # no bit yet: the first byte starts the first run
            last, run = (byte >> 7) ^ 1, 0
        n, last, run = _STUFF[(last, run)][byte]
        count += n
    return count


def stuffed_region(arbitration_id: int, data: bytes, extended: bool = False,
                   remote: bool = False, dlc: int | None = None) -> tuple[int, int]:
    """(bits, how many) of the frame from SOF through its CRC, unstuffed (SOF, a 0, leads)."""
    dlc = len(data) if dlc is None else dlc
    if extended:
        # SOF, base ID (bits 37-27), SRR and IDE (26, 25: recessive), ID (24-7), RTR, r1, r0, DLC
        head = ((arbitration_id >> 18) << 27 | 0b11 << 25 | (arbitration_id & 0x3FFFF) << 7
                | int(remote) << 6 | dlc)
        nbits = EXTENDED_HEADER_BITS
    else:
        # SOF, ID (bits 17-7), RTR (6), IDE and r0 (5, 4: dominant), DLC (3-0)
        head, nbits = arbitration_id << 7 | int(remote) << 6 | dlc, STANDARD_HEADER_BITS
    payload = b"" if remote else bytes(data)
    body = head << (8 * len(payload)) | int.from_bytes(payload, "big")
    nbits += 8 * len(payload)
    return body << CRC_BITS | crc15(body, nbits), nbits + CRC_BITS


@dataclass(frozen=True)
class FrameTime:
    """A frame's bits on the wire: ``to_eof`` from SOF to the end of EOF (when its receivers
    take it), ``total`` with the intermission after it (when the bus is free again)."""

    stuffed: int  # stuff bits its real bits needed
    to_eof: int

    @property
    def total(self) -> int:
        return self.to_eof + INTERMISSION_BITS


def frame_time(arbitration_id: int, data: bytes, extended: bool = False, remote: bool = False,
               dlc: int | None = None) -> FrameTime:
    if not extended and not remote and (dlc is None or dlc == len(data)):
        return _standard_data_frame(arbitration_id, data)
    region, nbits = stuffed_region(arbitration_id, data, extended, remote, dlc)
    stuffed = stuff_bits(region, nbits)
    return FrameTime(stuffed, nbits + stuffed + TRAILER_BITS)


# A standard data frame's header (SOF to DLC), worked once per ID and length: the CRC register
# after it, the stuff bits it needed and the stuffing state it ends in.
_HEADS: dict[tuple[int, int], tuple[int, int, int]] = {}


def eof_bits(arbitration_id: int, data: bytes, extended: bool = False, remote: bool = False,
             dlc: int | None = None) -> int:
    """``frame_time(...).to_eof``, the hot path of lockstep's bus: bits from SOF to EOF."""
    if not extended and not remote and (dlc is None or dlc == len(data)):
        return _standard_stuffed(arbitration_id, data) + 8 * len(data) + _STANDARD_FIXED_BITS
    return frame_time(arbitration_id, data, extended, remote, dlc).to_eof


_STANDARD_FIXED_BITS = STANDARD_HEADER_BITS + CRC_BITS + TRAILER_BITS


def _standard_data_frame(arbitration_id: int, data: bytes) -> FrameTime:
    stuffed = _standard_stuffed(arbitration_id, data)
    return FrameTime(stuffed, stuffed + 8 * len(data) + _STANDARD_FIXED_BITS)


def _standard_stuffed(arbitration_id: int, data: bytes) -> int:
    """The stuff bits of a standard data frame: its header from the cache, then a byte at a
    time through the tables."""
    n = len(data)
    head = _HEADS.get((arbitration_id, n))
    if head is None:
        bits = arbitration_id << 7 | n
        crc, count, last, run = 0, 0, -1, 0
        for i in range(STANDARD_HEADER_BITS - 1, -1, -1):
            bit = (bits >> i) & 1
            crc = _crc_bit(crc, bit)
            k, last, run = _stuff_step(last, run, bit)
            count += k
        head = _HEADS[(arbitration_id, n)] = (crc, count, last * STUFF_RUN + run)
    crc, count, state = head
    crc_table, stuff8 = _CRC, _STUFF8
    for byte in data:
        crc = ((crc << 8) & 0x7FFF) ^ crc_table[((crc >> 7) ^ byte) & 0xFF]
        k, state = stuff8[state][byte]
        count += k
    k, state = _STUFF7[state][crc >> 8]  # the CRC's first 7 bits, then its last byte
    count += k
    k, state = stuff8[state][crc & 0xFF]
    return count + k


def worst_case_bits(dlc: int, extended: bool = False) -> int:
    """The longest a frame of ``dlc`` data bytes can hold the bus, intermission included: its
    stuffed region (g + 8n bits, g = 34 standard, 54 extended) at worst gains one stuff bit per
    four after the first, floor((g + 8n - 1) / 4) (Davis, Burns, Bril, Lukkien 2007)."""
    region = (EXTENDED_HEADER_BITS if extended else STANDARD_HEADER_BITS) + CRC_BITS + 8 * dlc
    return region + (region - 1) // 4 + TRAILER_BITS + INTERMISSION_BITS
