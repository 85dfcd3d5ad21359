"""The tester's side: udsoncan's client, configured from the boards' own tables, and what it
reads of an ECU's fault memory.

The client is udsoncan's (``udsoncan.client.Client``); its connection is the caller's: a
python-can bus in real time and ``escooter-sil diag`` (``hil.diag.bus``), the lockstep's
simulated clock (``hil.diag.lockstep``). The DIDs' codecs, the snapshot's and the extended data
records come from ``firmware.diag.identifiers``, the table the servers answer from, and so does
the security algorithm.
"""

from __future__ import annotations

import logging
from typing import Any, cast

import udsoncan
from udsoncan.client import Client
from udsoncan.exceptions import NegativeResponseException, TimeoutException, UnexpectedResponseException
from udsoncan.typing import ClientConfig

from firmware.diag import dtc as dtcs
from firmware.diag import identifiers as ids

# udsoncan and can-isotp log every timeout and NRC as a warning: a tool's output says what came
# back itself; with logging configured, the records still propagate.
for _name in ("UdsClient", "isotp"):
    logging.getLogger(_name).addHandler(logging.NullHandler())

ALL_DTCS = 0xFF  # status mask: every DTC with any status bit



class DiagError(Exception):
    """A request that got no usable answer: a negative response, none in time, a wrong one."""


def _algo(level: int, seed: bytes, params: Any = None) -> bytes:
    return ids.key_for(int.from_bytes(seed, "big")).to_bytes(4, "big")


def client_config(timeout_s: float = 2.0) -> ClientConfig:
    """udsoncan's client configuration for these ECUs."""
    config = cast(ClientConfig, dict(udsoncan.configs.default_client_config))
    codecs: dict[int | str, str | udsoncan.DidCodec | type[udsoncan.DidCodec]] = {
        d.number: (_HexCodec(d) if d.name == "dbc_hash" else _TableCodec(d))
        for d in (*ids.DIDS, *ids.SNAPSHOT_DIDS)}
    config.update({"data_identifiers": codecs, "security_algo": _algo, "extended_data_size": 1,
                   "request_timeout": timeout_s, "p2_timeout": timeout_s,
                   "exception_on_negative_response": True})
    return config


class _TableCodec(udsoncan.DidCodec):
    """A DID as the table encodes it: one value or a tuple, text as text."""

    def __init__(self, did: ids.Did):
        self.did = did

    def encode(self, *values: Any) -> bytes:
        return self.did.encode(values[0])

    def decode(self, data: bytes) -> Any:
        return self.did.decode(data)

    def __len__(self) -> int:
        return self.did.size


class _HexCodec(_TableCodec):
    def decode(self, data: bytes) -> Any:
        return data.hex()


def fault_memory(client: Client, release_s: float | None = None) -> list[dict]:
    """Every DTC the ECU holds, with its status bits, snapshot and counters (0x19 0x02, then
    0x04 and 0x06 for each). With the run's release time, the snapshot of a DTC that failed in
    the board's present operation cycle also says when in the ride (``ride_time_s``: t = 0 at
    release, as the summary's other times); an older one's time is another run's clock."""
    listed = call(client.get_dtc_by_status_mask, ALL_DTCS)
    out = []
    for dtc in listed.service_data.dtcs:
        snap = call(client.get_dtc_snapshot_by_dtc_number, dtc.id, ids.SNAPSHOT_RECORD).service_data.dtcs
        ext = call(client.get_dtc_extended_data_by_dtc_number, dtc.id, 0xFF, 1).service_data.dtcs
        snapshot = _snapshot(snap[0].snapshots if snap else [])
        this_cycle = dtc.status.get_byte_as_int() & dtcs.TEST_FAILED_THIS_CYCLE
        if snapshot is not None and release_s is not None and this_cycle and snapshot["time_s"] is not None:
            snapshot["ride_time_s"] = round(snapshot["time_s"] - release_s, 3)
        out.append(dtc_entry(dtc.id, dtc.status.get_byte_as_int(), snapshot,
                             _extended(ext[0].extended_data if ext else [])))
    return out


def read_fault_memories(client_for, boards, release_s: float | None = None,
                        attempts: int = 2) -> dict[str, list | str]:
    """Each ECU's DTCs as its server reports them, through ``client_for(board)`` (a tester's
    client, as a context manager); a board that does not answer, why. A board that did not
    answer is asked again, as a tester does: its request may have come while it was off the
    bus (bus-off, its slow recovery is 1 s) or powering up."""
    out: dict[str, list | str] = {}
    for board in boards:
        for attempt in range(attempts):
            try:
                with client_for(board) as client:
                    out[board] = fault_memory(client, release_s)
                break
            except DiagError as exc:
                out[board] = f"no answer: {exc}" + (f" ({attempts} attempts)" if attempts > 1 else "")
    return out


def dtc_entry(number: int, status: int, snapshot: dict | None, extended: dict[int, int]) -> dict:
    """One DTC as summary.json and the tester print it."""
    definition = dtcs.BY_NUMBER.get(number)
    return {
        "dtc": dtcs.dtc_code(number), "name": definition.name if definition else None,
        "status": f"0x{status:02X}", "status_bits": status_names(status),
        "confirmed": bool(status & dtcs.CONFIRMED),
        "occurrences": extended.get(ids.OCCURRENCE_RECORD),
        "aging": extended.get(ids.AGING_RECORD),
        "snapshot": snapshot,
    }


STATUS_NAMES = (
    (dtcs.TEST_FAILED, "testFailed"), (dtcs.TEST_FAILED_THIS_CYCLE, "testFailedThisOperationCycle"),
    (dtcs.PENDING, "pendingDTC"), (dtcs.CONFIRMED, "confirmedDTC"),
    (dtcs.NOT_COMPLETED_SINCE_CLEAR, "testNotCompletedSinceLastClear"),
    (dtcs.FAILED_SINCE_CLEAR, "testFailedSinceLastClear"),
    (dtcs.NOT_COMPLETED_THIS_CYCLE, "testNotCompletedThisOperationCycle"),
    (dtcs.WARNING_INDICATOR, "warningIndicatorRequested"))


def status_names(status: int) -> list[str]:
    return [name for bit, name in STATUS_NAMES if status & bit]


def _snapshot(snapshots) -> dict | None:
    values = {s.did: s.data for s in snapshots}
    if not values:
        return None
    by_name = {d.number: d.name for d in ids.SNAPSHOT_DIDS}
    raw = {by_name[k]: v for k, v in values.items() if k in by_name}

    def scaled(name: str, scale: float):
        v = raw.get(name)
        return None if v is None or v == ids.UNKNOWN_16 else round(v * scale, 4)

    return {"time_s": raw["snapshot_time"] / 1000.0 if "snapshot_time" in raw else None,
            "pitch_deg": scaled("snapshot_pitch", 0.01), "speed_m_s": scaled("snapshot_speed", 0.01),
            "torque_nm": scaled("snapshot_torque", 0.01)}


def _extended(records) -> dict[int, int]:
    return {r.record_number: r.raw_data[0] for r in records if r.raw_data}


#: what udsoncan raises when no usable answer came (a negative one is an answer)
UNANSWERED = (TimeoutException, UnexpectedResponseException, udsoncan.exceptions.InvalidResponseException)


def unanswered(exc: Exception) -> DiagError:
    """One of UNANSWERED as the DiagError that says what came back."""
    what = "no response" if isinstance(exc, TimeoutException) else "an unusable response"
    return DiagError(f"{what} ({exc})")


def call(method, *args):
    """A client call; its failure, a negative response included, as a DiagError."""
    try:
        return method(*args)
    except NegativeResponseException as exc:
        response = exc.response
        raise DiagError(f"negative response 0x{response.code:02X} ({response.code_name})") from None
    except UNANSWERED as exc:
        raise unanswered(exc) from None

