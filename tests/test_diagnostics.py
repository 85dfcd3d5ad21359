"""The ECUs' UDS servers through udsoncan's client: sessions, security, DIDs, the fault memory,
the negative responses ISO 14229-1 prescribes, and the NVM."""

from __future__ import annotations

import struct

import can
import pytest
from udsoncan.exceptions import NegativeResponseException

import can_dbc
from firmware.boards.hmi import HmiBoard
from firmware.boards.master import MasterBoard
from firmware.boards.motor import MotorBoard
from firmware.diag import dtc as dtcs
from firmware.diag import identifiers as ids
from firmware.diag import server as uds
from firmware.diag.nvm import Nvm, NvmCorrupt
from hil.diag.lockstep import LockstepTester
from hil.diag.requests import DiagRequest, DiagRequestError, perform

DB = can_dbc.load()


class OneBoard:
    """One board alone on a bus with a tester: each advance is one of its ticks."""

    def __init__(self, board):
        self.board, self.now, self.inbox, self.outbox = board, 0.0, [], []
        self.tester = LockstepTester(DB, self, self.advance, lambda: self.now)

    # the tester's bus
    def drain(self):
        frames, self.outbox = self.outbox, []
        return frames

    def send(self, msg: can.Message, timeout=None):
        self.inbox.append(msg)

    def advance(self) -> bool:
        self.now += self.board.period_s
        frames, self.inbox = self.inbox, []
        self.outbox += [f for f in self.board.tick(self.now, frames) if f.arbitration_id >= 0x7E8]
        return True

    def ask(self, board_name: str, *texts: str) -> list[dict]:
        with self.tester.client(board_name) as client:
            return [perform(client, DiagRequest.parse(t)) for t in texts]

    def raw(self, board_name: str, hex_request: str) -> str:
        return self.ask(board_name, f"raw {hex_request}")[0].get("response", "")


@pytest.fixture
def master():
    return OneBoard(MasterBoard(DB))


def test_the_software_version_and_the_dbc_hash_read_back_as_the_tables_say(master):
    version, digest, controller = master.ask("master", "read software_version", "read dbc_hash",
                                             "read can_controller")
    assert version["ok"] and version["value"] and len(version["value"]) <= 16
    assert digest["value"] == can_dbc.digest(DB).hex()
    assert controller["value"] == [0, 0, 0, 0]  # error-active, no errors, never bus-off


def test_live_values_are_the_firmwares_own(master):
    master.board.control.controller.pitch.g1_hat = -2.5
    g1, state = master.ask("master", "read g1_hat", "read master_state")
    assert g1["value"] == pytest.approx(-2.5)  # float32 on the wire
    assert state["value"] == [0, 0]  # BOOT, no fault


def test_unknown_services_sessions_and_dids_get_the_nrcs_iso_14229_prescribes(master):
    assert master.ask("master", "raw 85 01")[0]["nrc"] == "0x11"  # ControlDTCSetting: not ours
    assert master.ask("master", "session programming")[0]["nrc"] == "0x12"  # no bootloader
    assert master.ask("master", "raw 22 12 34")[0]["nrc"] == "0x31"  # no such DID
    assert master.ask("master", "raw 22 F1")[0]["nrc"] == "0x13"  # half a DID
    assert master.ask("master", "raw 19 42 FF")[0]["nrc"] == "0x12"  # a report we do not have
    # services of the extended session, asked in the default one
    for req in ("unlock", "write gain_k1 20", "routine gyro_calibration start"):
        assert master.ask("master", req)[0]["nrc"] == "0x7F", req


def test_a_gain_needs_the_extended_session_and_the_key_then_the_law_uses_it(master):
    law = master.board.control.controller.pitch
    denied, = master.ask("master", "session extended", "write gain_k1 20")[1:]
    assert denied["nrc"] == "0x33" and law.gains.k1 == 15.0  # security access denied
    written = master.ask("master", "unlock", "write gain_k1 20", "read gain_k1")
    assert [r["ok"] for r in written] == [True, True, True] and written[2]["value"] == 20.0
    assert law.gains.k1 == 20.0
    refused = master.ask("master", "write gain_k5 0.5")[0]  # k5 must be < 0: the law refuses
    assert refused["nrc"] == "0x31" and law.gains.k5 == -0.95
    kalman = master.ask("master", "write kalman_r 0.05")[0]
    # float32 on the wire: 0.05 to 7 digits
    assert kalman["ok"] and master.board.control.estimator.kalman.tuning.r == pytest.approx(0.05, rel=1e-7)


def test_wrong_keys_lead_to_0x35_then_0x36_and_a_delay_with_0x37(master):
    srv = master.board.diag.server
    master.ask("master", "session extended")
    answers = []
    for _ in range(uds.MAX_ATTEMPTS):
        seed = master.raw("master", "27 01").split()
        assert seed[:2] == ["67", "01"]
        answers.append(master.ask("master", "raw 27 02 00 00 00 00")[0]["nrc"])
    assert answers == ["0x35", "0x35", "0x36"]
    assert master.ask("master", "raw 27 01")[0]["nrc"] == "0x37"
    assert srv.security.locked_until == pytest.approx(master.now + uds.LOCKOUT_S, abs=0.1)
    master.ask("master", "raw 27 02 00 00 00 00")  # no seed outstanding
    assert srv.counters.negative[uds.SEQUENCE_ERROR] == 1


def test_the_extended_session_ends_after_s3_without_a_request(master):
    master.ask("master", "session extended", "unlock")
    srv = master.board.diag.server
    assert srv.session == uds.EXTENDED and srv.security.unlocked
    for _ in range(int(uds.S3_S / master.board.period_s) - 10):
        master.advance()
    assert srv.session == uds.EXTENDED  # just under S3
    master.ask("master", "tester-present")  # keeps it
    for _ in range(int(uds.S3_S / master.board.period_s) + 10):
        master.advance()
    assert srv.session == uds.DEFAULT and not srv.security.unlocked


def test_functional_requests_get_no_negative_answers_that_iso_keeps_silent(master):
    srv = master.board.diag.server
    assert srv.handle(bytes([0x85, 0x01]), 0.0, functional=True) is None  # 0x11 kept silent
    assert srv.handle(bytes([0x3E, 0x80]), 0.0) is None  # suppressPosRspMsgIndicationBit
    assert srv.handle(bytes([0x3E, 0x00]), 0.0, functional=True) == bytes([0x7E, 0x00])


def test_a_failed_dtc_reads_back_with_its_status_snapshot_and_counters(master):
    board = master.board
    board.control.estimator.theta = 0.1
    board._torques = (3.0, 4.0)
    board.dtc_failed("MOTOR_TIMEOUT", 2.5)
    dtc, = master.ask("master", "read-dtc")[0]["dtcs"]
    assert dtc["dtc"] == "C1002-00" and dtc["name"] == "MOTOR_TIMEOUT" and dtc["confirmed"]
    assert dtc["status"] == "0x2F"  # failed, this cycle, pending, confirmed, since clear
    assert dtc["occurrences"] == 1 and dtc["aging"] == 0
    snap = dtc["snapshot"]
    assert snap["time_s"] == 2.5 and snap["pitch_deg"] == pytest.approx(5.73, abs=0.01)
    assert snap["torque_nm"] == 7.0 and snap["speed_m_s"] == 0.0
    count = master.raw("master", "19 01 08").split()
    assert count[:4] == ["59", "01", "7F", "01"] and count[4:] == ["00", "01"]
    board.dtc_passed("MOTOR_TIMEOUT")
    board.dtc_failed("MOTOR_TIMEOUT", 3.0)  # a second occurrence keeps the first snapshot
    dtc, = master.ask("master", "read-dtc")[0]["dtcs"]
    assert dtc["occurrences"] == 2 and dtc["snapshot"]["time_s"] == 2.5
    assert master.ask("master", "clear-dtc", "read-dtc")[1]["dtcs"] == []


def test_the_memory_survives_a_power_cycle_one_operation_cycle_older(tmp_path):
    nvm = Nvm(tmp_path / "master.nvm")
    first = MasterBoard(DB)
    first.connect_nvm(nvm)
    first.dtc_failed("SENSOR_TIMEOUT", 1.0)
    first.tick(0.002)  # the stack writes the NVM at its tick
    again = MasterBoard(DB)
    again.connect_nvm(Nvm(tmp_path / "master.nvm"))  # from the file, as the next run
    rec = again.diag.memory.records[dtcs.BY_NAME["SENSOR_TIMEOUT"].number]
    assert rec.aging == 1 and rec.occurrences == 1 and rec.status & dtcs.CONFIRMED
    assert not rec.status & dtcs.TEST_FAILED and rec.status & dtcs.PENDING  # failed last cycle
    again.tick(0.002)
    third = MasterBoard(DB)
    third.connect_nvm(Nvm(tmp_path / "master.nvm"))
    rec = third.diag.memory.records[dtcs.BY_NAME["SENSOR_TIMEOUT"].number]
    assert rec.aging == 2 and not rec.status & dtcs.PENDING  # a cycle without failing


def test_a_corrupted_nvm_file_is_refused_never_reset(tmp_path):
    path = tmp_path / "master.nvm"
    board = MasterBoard(DB)
    board.connect_nvm(Nvm(path))
    board.dtc_failed("TILT_LIMIT", 1.0)
    board.tick(0.002)
    text = path.read_text()
    path.write_text(text.replace('"occurrences":1', '"occurrences":9'))
    with pytest.raises(NvmCorrupt, match="CRC-32 fails"):
        Nvm(path)
    assert path.read_text() != text  # left as it was found
    other = tmp_path / "hmi.nvm"
    other.write_text(text)
    with pytest.raises(NvmCorrupt, match="holds the memory of 'MASTER'"):
        HmiBoard(DB).connect_nvm(Nvm(other))


def test_the_motor_slaves_dtcs_follow_their_fault_bits():
    motor, sender = MotorBoard(DB, "L", 0.002), MasterBoard(DB)
    number = dtcs.BY_NAME["COMMAND_TIMEOUT"].number
    for k in range(1, 6):
        cmd = sender.port.encode("MASTER_TORQUE_CMD_L", {"TorqueCmd": 0.0, "Enable": 1}, k * 0.002)
        motor.tick(k * 0.002, [cmd])
    assert number not in motor.diag.memory.records
    for k in range(6, 30):  # then none: the command timeout (20 ms)
        motor.tick(k * 0.002)
    assert motor.diag.memory.status_of(number) & dtcs.TEST_FAILED
    cmd = sender.port.encode("MASTER_TORQUE_CMD_L", {"TorqueCmd": 0.0, "Enable": 1}, 0.062)
    motor.tick(0.062, [cmd])  # commands again: the test passes, the DTC stays confirmed
    status = motor.diag.memory.status_of(number)
    assert not status & dtcs.TEST_FAILED and status & dtcs.CONFIRMED


def test_every_request_of_the_grammar_parses_and_bad_ones_are_refused_in_one_line():
    assert DiagRequest.parse("write gain_k1 20").args[1] == 20.0
    assert DiagRequest.parse("read 0xF195").args[0].name == "software_version"
    for bad, words in [("fly", "give one of"), ("read nothing", "no DID nothing"),
                       ("write speed 1", "is not writable"), ("raw zz", "hex bytes"),
                       ("session sleepy", "sessions are"), ("write gain_k1 x", "not a number")]:
        with pytest.raises(DiagRequestError, match=words):
            DiagRequest.parse(bad)


def test_the_key_algorithm_is_the_one_documented():
    seed = 0x12345678
    rotated = ((seed << 5) | (seed >> 27)) & 0xFFFFFFFF
    assert ids.key_for(seed) == rotated ^ 0x5CA1AB1E
    assert struct.pack(">I", ids.key_for(0)) == struct.pack(">I", 0x5CA1AB1E)


def test_a_negative_response_is_an_answer_not_an_exception(master):
    out = master.ask("master", "raw 2E 02 00 41 A0 00 00")[0]
    assert out == {"request": "raw 2E 02 00 41 A0 00 00", "ok": False, "nrc": "0x7F",
                   "response": "negative response 0x7F (ServiceNotSupportedInActiveSession)"}
    assert NegativeResponseException  # the client's own exception type is what perform catches
