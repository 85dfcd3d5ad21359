"""One grammar for a tester's requests: ``escooter-sil diag BOARD REQUEST...`` and a scenario's
``[[diag]]`` steps (``request = "read-dtc"``). Each request is one line:

    read-dtc                   every DTC, with its status, snapshot and counters (0x19)
    clear-dtc                  clear the fault memory (0x14 FFFFFF)
    read DID                   a DID by name or number: read software_version, read 0xF1A2 (0x22)
    write DID VALUE            a calibration DID (0x2E): needs the extended session and unlock
    session default|extended|programming   (0x10)
    unlock                     SecurityAccess level 1, seed and key (0x27)
    reset                      hard reset: the board's power cycle (0x11 01)
    tester-present             (0x3E)
    routine NAME start|results RoutineControl: routine gyro_calibration start (0x31)
    raw HEX...                 any request as bytes: raw 22 F1 95

``perform`` runs one through udsoncan's client and says what came back: a negative response is
an answer (its NRC named), not an error.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from udsoncan import Response
from udsoncan.client import Client
from udsoncan.exceptions import NegativeResponseException

from firmware.diag import identifiers as ids
from hil.diag.client import UNANSWERED, DiagError, fault_memory, unanswered
from hil.errors import EscooterError

OPERATIONS = ("read-dtc", "clear-dtc", "read", "write", "session", "unlock", "reset",
              "tester-present", "routine", "raw")
SESSIONS = {"default": 0x01, "programming": 0x02, "extended": 0x03}
ROUTINES = {r.name: r for r in ids.ROUTINES}
RESET_SETTLE_S = 0.5  # after an ECUReset's answer: the board's next tick (HMI: 100 ms) and its power-up


class DiagRequestError(EscooterError, ValueError):
    """A request that is not one of the grammar's."""


@dataclass(frozen=True)
class DiagRequest:
    text: str
    operation: str
    args: tuple

    @classmethod
    def parse(cls, text: str) -> DiagRequest:
        words = text.split()
        if not words or words[0] not in OPERATIONS:
            raise DiagRequestError(f"diag request {text!r}: give one of {', '.join(OPERATIONS)}")
        op, rest = words[0], words[1:]
        want = {"read": 1, "write": 2, "session": 1, "routine": 2}.get(op, 0)
        if op != "raw" and len(rest) != want:
            raise DiagRequestError(f"diag request {text!r}: {op} takes {want} argument"
                                   f"{'s' if want != 1 else ''}")
        if op in ("read", "write"):
            did = _did(rest[0], text)
            if op == "write":
                if not did.writable:
                    raise DiagRequestError(f"diag request {text!r}: {did.name} is not writable; "
                                           f"writable: {', '.join(d.name for d in ids.DIDS if d.writable)}")
                return cls(text, op, (did, _number(rest[1], text)))
            return cls(text, op, (did,))
        if op == "session":
            if rest[0] not in SESSIONS:
                raise DiagRequestError(f"diag request {text!r}: sessions are {', '.join(SESSIONS)}")
            return cls(text, op, (SESSIONS[rest[0]],))
        if op == "routine":
            if rest[0] not in ROUTINES or rest[1] not in ("start", "results"):
                raise DiagRequestError(f"diag request {text!r}: routine {'|'.join(ROUTINES)} start|results")
            return cls(text, op, (ROUTINES[rest[0]], rest[1]))
        if op == "raw":
            try:
                payload = bytes.fromhex("".join(rest))
            except ValueError:
                raise DiagRequestError(f"diag request {text!r}: raw takes hex bytes (raw 22 F1 95)") from None
            if not payload:
                raise DiagRequestError(f"diag request {text!r}: raw takes at least one byte")
            return cls(text, op, (payload,))
        return cls(text, op, ())


@dataclass(frozen=True)
class DiagStep:
    """A scenario's ``[[diag]]``: a request to one ECU at a time after release."""

    t_s: float
    board: str
    request: DiagRequest


def _did(word: str, text: str) -> ids.Did:
    did = ids.BY_NAME.get(word)
    if did is None:
        try:
            did = ids.BY_NUMBER.get(int(word, 16))
        except ValueError:
            did = None
    if did is None:
        raise DiagRequestError(f"diag request {text!r}: no DID {word}; DIDs: "
                               f"{', '.join(d.name for d in ids.DIDS)}")
    return did


def _number(word: str, text: str) -> float:
    try:
        return float(word)
    except ValueError:
        raise DiagRequestError(f"diag request {text!r}: {word!r} is not a number") from None


def not_sent(step: DiagStep, why: str) -> dict:
    """The record of a [[diag]] request the run never sent, and why."""
    return {"t_s": step.t_s, "board": step.board, "request": step.request.text, "ok": False,
            "response": f"not sent: {why}"}


def answer(client_for, step: DiagStep, release_s: float | None) -> dict:
    """A [[diag]] step's record: its time, board, request and what came back (no answer: why)."""
    result: dict = {"t_s": step.t_s, "board": step.board}
    try:
        with client_for(step.board) as client:
            result.update(perform(client, step.request, release_s))
    except DiagError as exc:
        result.update(request=step.request.text, ok=False, response=f"no answer: {exc}")
    return result


def perform(client: Client, request: DiagRequest, release_s: float | None = None) -> dict:
    """One request through the client: ``{"request", "ok", "response"...}``; an NRC is an
    answer (``ok`` false, ``nrc`` named); no answer at all raises DiagError."""
    out: dict = {"request": request.text}
    try:
        out.update(_run(client, request, release_s))
        out["ok"] = True
    except NegativeResponseException as exc:
        code = exc.response.code or 0
        out.update(ok=False, nrc=f"0x{code:02X}", response=f"negative response 0x{code:02X} "
                                                             f"({Response.Code.get_name(code)})")
    except UNANSWERED as exc:
        raise unanswered(exc) from None
    return out


def _run(client: Client, request: DiagRequest, release_s: float | None) -> dict:
    op, args = request.operation, request.args
    if op == "read-dtc":
        dtcs = fault_memory(client, release_s)
        return {"response": f"{len(dtcs)} DTC{'s' if len(dtcs) != 1 else ''}", "dtcs": dtcs}
    if op == "clear-dtc":
        client.clear_dtc(0xFFFFFF)
        return {"response": "fault memory cleared"}
    if op == "read":
        did = args[0]
        value = client.read_data_by_identifier(did.number).service_data.values[did.number]
        return {"response": f"{did.name} = {_shown(value)}", "value": _plain(value)}
    if op == "write":
        did, value = args
        client.write_data_by_identifier(did.number, value)
        return {"response": f"{did.name} written: {value:g}"}
    if op == "session":
        client.change_session(args[0])
        return {"response": f"session {args[0]:#04x}"}
    if op == "unlock":
        client.unlock_security_access(ids.SECURITY_LEVEL)
        return {"response": "unlocked (level 1)"}
    if op == "reset":
        client.ecu_reset(0x01)
        # as a tester does: wait for the board to be back before the next request (one sent
        # while it powers up is lost with its receive buffers)
        client.conn.wait_frame(timeout=RESET_SETTLE_S, exception=False)
        return {"response": f"hard reset: the board power cycles (waited {RESET_SETTLE_S:g} s)"}
    if op == "tester-present":
        client.tester_present()
        return {"response": "tester present"}
    if op == "routine":
        routine, what = args
        if what == "start":
            client.start_routine(routine.number)
            return {"response": f"{routine.name} started"}
        results = client.get_routine_result(routine.number)
        data = (results.service_data.routine_status_record if results is not None else None) or b""
        if len(data) < 5:
            raise DiagError(f"{routine.name}: results of {len(data)} bytes, expected 5")
        status, offset = data[0], struct.unpack(">f", data[1:5])[0]
        shown = ids.ROUTINE_STATUS_NAMES.get(status, status)
        return {"response": f"{routine.name}: {shown}, offset {offset:+.5f} rad/s",
                "status": status, "value": offset}
    return _raw(client, args[0])


def _raw(client: Client, payload: bytes) -> dict:
    """Bytes as given: sent through the client's connection, the answer read as udsoncan does."""
    conn = client.conn
    conn.send(payload)
    answer = conn.wait_frame(timeout=client.config["request_timeout"], exception=False)
    if answer is None:
        raise DiagError("no response")
    response = Response.from_payload(answer)
    text = answer.hex(" ").upper()
    if response.positive:
        return {"response": text}
    raise NegativeResponseException(response)


def _shown(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, tuple):
        return ", ".join(_shown(v) for v in value)
    return str(value)


def _plain(value):
    return list(value) if isinstance(value, tuple) else value

