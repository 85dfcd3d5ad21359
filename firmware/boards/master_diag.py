"""The master's diagnostics: its live values and calibration as DIDs, the gyro calibration
routine, a DTC's snapshot, and when it may reset. ``MasterBoard`` is this board plus its control
task; the DIDs are ``firmware.diag.identifiers``'s table.

Calibration writes go into the running law at once, checked as the configuration is: a gain the
law's own check refuses (k5 >= 0, say) is out of range (NRC 0x31).
"""

from __future__ import annotations

import dataclasses
import math
import struct

from firmware.app.laws.backstepping import AdaptiveBackstepping
from firmware.app.master_control import MasterControl
from firmware.app.pitch_estimator import GyroCalibrator
from firmware.boards.base import Board
from firmware.config import MasterConfig
from firmware.diag import identifiers as dids
from firmware.diag.dtc import Snapshot
from firmware.diag.identifiers import ROUTINE_DONE, ROUTINE_MOVED, ROUTINE_NEVER, ROUTINE_RUNNING
from firmware.diag.server import CONDITIONS_NOT_CORRECT, OUT_OF_RANGE

CALIBRATION_MAX_RATE = 0.2  # rad/s: a gyro reading above this while "held still" is motion
GAIN_DIDS = {"gain_k1": "k1", "gain_k2": "k2", "gain_c1": "c1", "gain_k4": "k4", "gain_k5": "k5"}
KALMAN_DIDS = {"kalman_q_angle": "q_angle", "kalman_q_bias": "q_bias", "kalman_r": "r"}


class CalibrationRoutine:
    """The gyro calibration a tester starts (RoutineControl 0x0201): calibration_s of gyro
    samples averaged while the scooter is held still, then the offset set."""

    def __init__(self) -> None:
        self.status = ROUTINE_NEVER
        self.samples = GyroCalibrator()
        self.end = 0.0

    @property
    def running(self) -> bool:
        return self.status == ROUTINE_RUNNING

    def start(self, now: float, duration_s: float) -> None:
        self.status, self.samples, self.end = ROUTINE_RUNNING, GyroCalibrator(), now + duration_s

    def add(self, now: float, rate: float, board: MasterDiagnostics) -> None:
        if board.balancing or abs(rate) > CALIBRATION_MAX_RATE:
            self.status = ROUTINE_MOVED
            board.log(now, "gyro calibration aborted: the scooter moved")
            return
        self.samples.add(rate)
        if now >= self.end - 1e-9:
            board.control.estimator.gyro_offset = self.samples.offset
            self.status = ROUTINE_DONE
            board.log(now, f"gyro calibration done: offset {self.samples.offset:+.5f} rad/s")


class MasterDiagnostics(Board):
    control: MasterControl
    config: MasterConfig
    _torques: tuple[float, float]
    _routine: CalibrationRoutine

    @property
    def balancing(self) -> bool:
        raise NotImplementedError

    @property
    def speed_m_s(self) -> float:
        raise NotImplementedError

    def snapshot(self, now: float) -> Snapshot:
        return Snapshot(now, math.degrees(self.control.theta), self.speed_m_s, sum(self._torques))

    def _estimates(self, now: float) -> dict[str, float]:
        raise NotImplementedError

    def read_did(self, did: dids.Did):
        control = self.control
        pitch = control.controller.pitch
        if did.name in GAIN_DIDS:  # the paper's law's gains; another law has none of them
            return (getattr(pitch.gains, GAIN_DIDS[did.name])
                    if isinstance(pitch, AdaptiveBackstepping) else None)
        if did.name in KALMAN_DIDS:
            return getattr(control.estimator.kalman.tuning, KALMAN_DIDS[did.name])
        if did.name in ("g1_hat", "tau_hat"):  # a law without the estimate: not supported
            return self._estimates(self.now).get(did.name)
        live = {"pitch_estimate": lambda: control.theta, "speed": lambda: self.speed_m_s,
                "master_state": lambda: (self.node_state(), self.fault_code),
                "gyro_offset": lambda: control.estimator.gyro_offset}
        return live[did.name]() if did.name in live else super().read_did(did)

    @property
    def fault_code(self) -> int:
        raise NotImplementedError

    def write_did(self, did: dids.Did, value) -> int | None:
        if not math.isfinite(value):
            return OUT_OF_RANGE
        try:
            pitch = self.control.controller.pitch
            if did.name in GAIN_DIDS and isinstance(pitch, AdaptiveBackstepping):
                pitch.gains = dataclasses.replace(pitch.gains, **{GAIN_DIDS[did.name]: value})
            elif did.name in KALMAN_DIDS:
                kalman = self.control.estimator.kalman
                kalman.retune(dataclasses.replace(kalman.tuning, **{KALMAN_DIDS[did.name]: value}))
            else:
                return OUT_OF_RANGE
        except ValueError:
            return OUT_OF_RANGE
        self.log(self.now, f"calibration {did.name} = {value:g} written by a tester")
        return None

    def start_routine(self, rid: int, now: float) -> int | None:
        """Only while the torque is off (not balancing): the scooter must be held still."""
        if rid != dids.GYRO_CALIBRATION:
            return OUT_OF_RANGE
        if self.balancing or self._routine.running:
            return CONDITIONS_NOT_CORRECT
        self._routine.start(now, self.config.calibration_s)
        self.log(now, f"gyro calibration started by a tester ({self.config.calibration_s:g} s)")
        return None

    def routine_results(self, rid: int) -> bytes | None:
        routine = self._routine
        if rid != dids.GYRO_CALIBRATION or routine.status == ROUTINE_NEVER:
            return None
        return bytes([routine.status]) + struct.pack(">f", self.control.estimator.gyro_offset)

    def can_reset(self) -> int | None:
        """No reset under a rider: while balancing, 0x22 (conditions not correct)."""
        return CONDITIONS_NOT_CORRECT if self.balancing else None
