"""The ECU's UDS server (ISO 14229-1): sessions, security, the fault memory's services, DIDs.

``handle(request, now, functional)`` answers one request with its positive response, a negative
response (0x7F SID NRC), or nothing (suppressed). The checks run in the order of ISO 14229-1's
general server response behaviour (7.5): the service (0x11), the service in this session
(0x7F), the length (0x13), the sub-function (0x12) and the sub-function in this session (0x7E),
then the service's own (0x31 out of range, 0x33 security, 0x22 conditions, 0x24 sequence).
A functionally addressed request gets no 0x11, 0x12, 0x31, 0x7E or 0x7F (ISO 14229-1 7.5.2),
and a sub-function with bit 7 set suppresses the positive response.

Services: 0x10 DiagnosticSessionControl (default, extended; programming: 0x12, these boards have
no bootloader), 0x11 ECUReset (hard reset: a power cycle, after the response), 0x14
ClearDiagnosticInformation, 0x19 ReadDTCInformation (0x01, 0x02, 0x04, 0x06), 0x22
ReadDataByIdentifier, 0x27 SecurityAccess (level 1), 0x2E WriteDataByIdentifier, 0x31
RoutineControl, 0x3E TesterPresent. Outside the default session, ``S3_S`` without a request
returns the server to it (and locks it again).
"""

from __future__ import annotations

import math
import random
import struct
import zlib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from firmware.diag import identifiers as ids
from firmware.diag.dtc import STATUS_AVAILABILITY, FaultMemory

DEFAULT, PROGRAMMING, EXTENDED = 0x01, 0x02, 0x03
SESSION_NAMES = {DEFAULT: "default", PROGRAMMING: "programming", EXTENDED: "extended"}
P2_MIN_MS, P2_STAR_10MS = 50, 500  # the timings sent with every session change (P2* 5 s)
S3_S = 5.0
MAX_ATTEMPTS = 3  # wrong keys before the lock-out
LOCKOUT_S = 10.0  # the delay after MAX_ATTEMPTS wrong keys (then 0x37 to every requestSeed)
HARD_RESET = 0x01
ISO14229_1_DTC_FORMAT = 0x01
SUPPRESS = 0x80

# negative response codes, ISO 14229-1 Table A.1
SERVICE_NOT_SUPPORTED, SUB_FUNCTION_NOT_SUPPORTED, BAD_LENGTH = 0x11, 0x12, 0x13
RESPONSE_TOO_LONG, CONDITIONS_NOT_CORRECT, SEQUENCE_ERROR = 0x14, 0x22, 0x24
OUT_OF_RANGE, SECURITY_DENIED, INVALID_KEY = 0x31, 0x33, 0x35
EXCEEDED_ATTEMPTS, DELAY_NOT_EXPIRED = 0x36, 0x37
SUB_FUNCTION_NOT_IN_SESSION, SERVICE_NOT_IN_SESSION = 0x7E, 0x7F
FUNCTIONAL_SILENT = {SERVICE_NOT_SUPPORTED, SUB_FUNCTION_NOT_SUPPORTED, OUT_OF_RANGE,
                     SUB_FUNCTION_NOT_IN_SESSION, SERVICE_NOT_IN_SESSION}
MAX_RESPONSE = 4095  # ISO-TP's largest message with a 12-bit length


class Refused(Exception):
    """A request refused with a negative response code."""

    def __init__(self, nrc: int):
        super().__init__(nrc)
        self.nrc = nrc


@dataclass
class Ecu:
    """What the server asks of its board: its DIDs' values, its writes, its routines and
    whether it may reset now. ``write`` and ``start_routine`` return an NRC, or None when done."""

    read: Callable[[ids.Did], object]
    write: Callable[[ids.Did, object], int | None] = lambda did, value: OUT_OF_RANGE
    start_routine: Callable[[int, float], int | None] = lambda rid, now: OUT_OF_RANGE
    routine_results: Callable[[int], bytes | None] = lambda rid: None
    can_reset: Callable[[], int | None] = lambda: None
    memory_changed: Callable[[], None] = lambda: None


@dataclass
class SecurityState:
    unlocked: bool = False
    seed: int | None = None  # the seed sent, waiting for its key
    attempts: int = 0
    locked_until: float | None = None


@dataclass
class ServerCounters:
    requests: int = 0
    positive: int = 0
    negative: Counter[int] = field(default_factory=Counter)  # NRC -> how many


class UdsServer:
    def __init__(self, node: str, memory: FaultMemory, ecu: Ecu, period_s: float = 0.002):
        self.node, self.memory, self.ecu = node, memory, ecu
        # P2, the longest a response may take to start: the board answers at its next tick
        # (the HMI's is 100 ms), with a tick's margin
        self.p2_ms = max(P2_MIN_MS, math.ceil(2000 * period_s))
        self.dids = ids.for_board(node)
        self.routines = {r.number: r for r in ids.ROUTINES if node in r.boards}
        self.session = DEFAULT
        self.security = SecurityState()
        self.last_request: float | None = None
        self.reset_pending = False
        self.counters = ServerCounters()
        # Seeds are random to a tester and reproducible for one board: a seed fixes every choice.
        self._seeds = random.Random(zlib.crc32(node.encode()))
        self._services = {0x10: self._session_control, 0x11: self._ecu_reset,
                          0x14: self._clear, 0x19: self._read_dtc, 0x22: self._read_did,
                          0x27: self._security_access, 0x2E: self._write_did,
                          0x31: self._routine_control, 0x3E: self._tester_present}

    # -- the clock ------------------------------------------------------------------------------
    def poll(self, now: float) -> None:
        """S3: outside the default session, no request for S3_S ends the session."""
        if self.session != DEFAULT and self.last_request is not None and now - self.last_request > S3_S:
            self._enter(DEFAULT)

    def _enter(self, session: int) -> None:
        self.session = session
        self.security.unlocked, self.security.seed = False, None  # every change locks again

    # -- one request ----------------------------------------------------------------------------
    def handle(self, request: bytes, now: float, functional: bool = False) -> bytes | None:
        if not request:
            return None
        self.counters.requests += 1
        self.last_request = now
        sid = request[0]
        try:
            service = self._services.get(sid)
            if service is None:
                raise Refused(SERVICE_NOT_SUPPORTED)
            response = service(request, now)
        except Refused as refusal:
            nrc = refusal.nrc
            self.counters.negative[nrc] += 1
            return None if functional and nrc in FUNCTIONAL_SILENT else bytes([0x7F, sid, nrc])
        self.counters.positive += 1
        if response is not None and len(response) > MAX_RESPONSE:
            self.counters.negative[RESPONSE_TOO_LONG] += 1
            return bytes([0x7F, sid, RESPONSE_TOO_LONG])
        return response

    def _extended_only(self) -> None:
        if self.session != EXTENDED:
            raise Refused(SERVICE_NOT_IN_SESSION)

    @staticmethod
    def _sub_function(request: bytes, length: int | None = None, at_least: int = 2) -> tuple[int, bool]:
        if (length is not None and len(request) != length) or len(request) < at_least:
            raise Refused(BAD_LENGTH)
        return request[1] & 0x7F, bool(request[1] & SUPPRESS)

    # -- 0x10, 0x11, 0x3E -----------------------------------------------------------------------
    def _session_control(self, request: bytes, now: float) -> bytes | None:
        session, quiet = self._sub_function(request, 2)
        if session not in (DEFAULT, EXTENDED):
            raise Refused(SUB_FUNCTION_NOT_SUPPORTED)  # programming included: no bootloader
        self._enter(session)
        return None if quiet else bytes([0x50, session]) + struct.pack(">HH", self.p2_ms, P2_STAR_10MS)

    def _ecu_reset(self, request: bytes, now: float) -> bytes | None:
        kind, quiet = self._sub_function(request, 2)
        if kind != HARD_RESET:
            raise Refused(SUB_FUNCTION_NOT_SUPPORTED)
        nrc = self.ecu.can_reset()
        if nrc is not None:
            raise Refused(nrc)
        self.reset_pending = True  # the board power-cycles once the response is out
        return None if quiet else bytes([0x51, kind])

    def _tester_present(self, request: bytes, now: float) -> bytes | None:
        zero, quiet = self._sub_function(request, 2)
        if zero != 0x00:
            raise Refused(SUB_FUNCTION_NOT_SUPPORTED)
        return None if quiet else bytes([0x7E, 0x00])

    # -- the fault memory: 0x14, 0x19 -----------------------------------------------------------
    def _clear(self, request: bytes, now: float) -> bytes:
        if len(request) != 4:
            raise Refused(BAD_LENGTH)
        group = int.from_bytes(request[1:4], "big")
        if group == 0xFFFFFF:
            self.memory.clear()
        elif group in self.memory.catalogue:
            self.memory.records.pop(group, None)
            self.memory.changed = True
        else:
            raise Refused(OUT_OF_RANGE)
        self.ecu.memory_changed()
        return bytes([0x54])

    def _read_dtc(self, request: bytes, now: float) -> bytes:
        report, _ = self._sub_function(request)
        available = STATUS_AVAILABILITY
        if report in (0x01, 0x02):
            if len(request) != 3:
                raise Refused(BAD_LENGTH)
            matches = self.memory.matching(request[2])
            if report == 0x01:
                count = struct.pack(">H", len(matches))
                return bytes([0x59, 0x01, available, ISO14229_1_DTC_FORMAT]) + count
            body = b"".join(n.to_bytes(3, "big") + bytes([r.status & available]) for n, r in matches)
            return bytes([0x59, 0x02, available]) + body
        if report in (0x04, 0x06):
            if len(request) != 6:
                raise Refused(BAD_LENGTH)
            number, record = int.from_bytes(request[2:5], "big"), request[5]
            if number not in self.memory.catalogue:
                raise Refused(OUT_OF_RANGE)
            status = bytes([self.memory.status_of(number) & available])
            data = self._snapshot(number, record) if report == 0x04 else self._extended(number, record)
            return bytes([0x59, report]) + request[2:5] + status + data
        raise Refused(SUB_FUNCTION_NOT_SUPPORTED)

    def _snapshot(self, number: int, record: int) -> bytes:
        if record not in (ids.SNAPSHOT_RECORD, 0xFF):
            raise Refused(OUT_OF_RANGE)
        rec = self.memory.records.get(number)
        if rec is None or rec.snapshot is None:
            return b""
        s = rec.snapshot
        values = (round(s.time_s * 1000) & 0xFFFFFFFF, ids.scaled16(s.pitch_deg, 0.01),
                  ids.scaled16(s.speed_m_s, 0.01), ids.scaled16(s.torque_nm, 0.01))
        body = b"".join(d.number.to_bytes(2, "big") + d.encode(v) for d, v in zip(ids.SNAPSHOT_DIDS, values))
        return bytes([ids.SNAPSHOT_RECORD, len(ids.SNAPSHOT_DIDS)]) + body

    def _extended(self, number: int, record: int) -> bytes:
        if record not in (ids.OCCURRENCE_RECORD, ids.AGING_RECORD, 0xFF):
            raise Refused(OUT_OF_RANGE)
        rec = self.memory.records.get(number)
        if rec is None:
            return b""
        values = {ids.OCCURRENCE_RECORD: rec.occurrences, ids.AGING_RECORD: rec.aging}
        wanted = sorted(values) if record == 0xFF else [record]
        return b"".join(bytes([r, values[r]]) for r in wanted)

    # -- data: 0x22, 0x2E -----------------------------------------------------------------------
    def _read_did(self, request: bytes, now: float) -> bytes:
        if len(request) < 3 or len(request) % 2 != 1:
            raise Refused(BAD_LENGTH)
        out = bytearray([0x62])
        for i in range(1, len(request), 2):
            did = self.dids.get(int.from_bytes(request[i:i + 2], "big"))
            value = None if did is None else self.ecu.read(did)  # None: not in this build (law)
            if did is not None and value is not None:  # unsupported ones are left out; none: 0x31
                out += request[i:i + 2] + did.encode(value)
        if len(out) == 1:
            raise Refused(OUT_OF_RANGE)
        return bytes(out)

    def _write_did(self, request: bytes, now: float) -> bytes:
        self._extended_only()
        if len(request) < 4:
            raise Refused(BAD_LENGTH)
        did = self.dids.get(int.from_bytes(request[1:3], "big"))
        if did is None or not did.writable:
            raise Refused(OUT_OF_RANGE)
        if not self.security.unlocked:
            raise Refused(SECURITY_DENIED)
        if len(request) - 3 != did.size:
            raise Refused(BAD_LENGTH)
        nrc = self.ecu.write(did, did.decode(request[3:]))
        if nrc is not None:
            raise Refused(nrc)
        return bytes([0x6E]) + request[1:3]

    # -- 0x27 -----------------------------------------------------------------------------------
    def _security_access(self, request: bytes, now: float) -> bytes | None:
        self._extended_only()
        level, quiet = self._sub_function(request)
        sec = self.security
        if sec.locked_until is not None and now >= sec.locked_until:
            sec.locked_until, sec.attempts = None, 0
        if level == 2 * ids.SECURITY_LEVEL - 1:  # requestSeed
            if len(request) != 2:
                raise Refused(BAD_LENGTH)
            if sec.locked_until is not None:
                raise Refused(DELAY_NOT_EXPIRED)
            sec.seed = 0 if sec.unlocked else self._seeds.randrange(1, 1 << 32)
            return None if quiet else bytes([0x67, level]) + sec.seed.to_bytes(4, "big")
        if level == 2 * ids.SECURITY_LEVEL:  # sendKey
            if len(request) != 6:
                raise Refused(BAD_LENGTH)
            if sec.seed is None or sec.unlocked:
                raise Refused(SEQUENCE_ERROR)
            seed, sec.seed = sec.seed, None
            if int.from_bytes(request[2:6], "big") != ids.key_for(seed):
                sec.attempts += 1
                if sec.attempts >= MAX_ATTEMPTS:
                    sec.locked_until = now + LOCKOUT_S
                    raise Refused(EXCEEDED_ATTEMPTS)
                raise Refused(INVALID_KEY)
            sec.unlocked, sec.attempts = True, 0
            return None if quiet else bytes([0x67, level])
        raise Refused(SUB_FUNCTION_NOT_SUPPORTED)

    # -- 0x31 -----------------------------------------------------------------------------------
    def _routine_control(self, request: bytes, now: float) -> bytes | None:
        self._extended_only()
        kind, quiet = self._sub_function(request, at_least=4)
        rid = int.from_bytes(request[2:4], "big")
        if kind not in (0x01, 0x03):  # start, results (the calibration cannot be stopped)
            raise Refused(SUB_FUNCTION_NOT_SUPPORTED)
        if rid not in self.routines:
            raise Refused(OUT_OF_RANGE)
        if kind == 0x01:
            nrc = self.ecu.start_routine(rid, now)
            if nrc is not None:
                raise Refused(nrc)
            return None if quiet else bytes([0x71, 0x01]) + request[2:4]
        results = self.ecu.routine_results(rid)
        if results is None:
            raise Refused(SEQUENCE_ERROR)  # results before it was ever started
        return bytes([0x71, 0x03]) + request[2:4] + results
