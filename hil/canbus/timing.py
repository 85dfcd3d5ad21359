"""The worst-case response time of every vehicle message, and its deadline.

The analysis is the revised one of Davis, Burns, Bril and Lukkien (2007, "Controller Area Network
(CAN) schedulability analysis: Refuted, revisited and revised", Real-Time Systems 35), in its
exact form: a message m with transmission time C_m (worst-case bit stuffing), period T_m and
queuing jitter J_m waits at most the blocking B_m (the longest lower-priority frame, already on
the bus) and every higher-priority frame queued meanwhile. Its level-m busy period

    t_m = B_m + sum over k in hp(m) and m of ceil((t_m + J_k) / T_k) C_k

holds Q_m = ceil((t_m + J_m) / T_m) instances of m; for each instance q = 0 .. Q_m - 1

    w_m(q) = B_m + q C_m + sum over k in hp(m) of ceil((w_m(q) + J_k + tau_bit) / T_k) C_k
    R_m(q) = J_m + w_m(q) - q T_m + C_m

and R_m is the largest R_m(q). Every message is queued once per period at its board's tick (no
jitter beyond the bit time: the boards queue at their release, time-triggered).

A message's deadline (``deadline_s``) is its period, unless it carries the control loop from one
board to the next within a period: then it is the time from its sender's tick to its receiver's,
as docs/board-contract.md states it for the torque commands (the master at 0.25 T, the motor
slaves at 0.5 T: 0.25 T).
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass

from cantools.database.can import Message

import can_dbc
from firmware.boards.hmi import HmiBoard
from firmware.boards.master import MasterBoard
from firmware.boards.motor import MotorBoard
from hil.canbus.frames import worst_case_bits
from plant.board import PlantBoard


def _default(board_class, parameter: str):
    return inspect.signature(board_class.__init__).parameters[parameter].default


# Each board's tick within the control period (lockstep's schedule, real time's release
# offsets), as the board classes set it; the HMI ticks every 100 ms at its offset.
PHASES = {"PLANT": _default(PlantBoard, "phase"), "MASTER": _default(MasterBoard, "phase"),
          "MOTOR_L": _default(MotorBoard, "phase"), "MOTOR_R": _default(MotorBoard, "phase")}
HMI_PERIOD_S, HMI_PHASE = _default(HmiBoard, "period_s"), _default(HmiBoard, "phase")


@dataclass(frozen=True)
class MessageTiming:
    msg: Message
    period_s: float
    deadline_s: float
    frame_s: float  # C: worst-case transmission time, intermission included
    blocking_s: float  # B
    busy_period_s: float | None  # t (None: the busy period never ends, the bus is overloaded)
    instances: int | None  # Q
    response_s: float | None  # R (None: unbounded)

    @property
    def misses(self) -> bool:
        return self.response_s is None or self.response_s > self.deadline_s + 1e-12


def deadline_s(msg, control_rate_hz: float) -> float:
    """Its period; for a control-loop message between two boards of the period, the time from
    its sender's tick to its receiver's."""
    period = can_dbc.cycle_s(msg, control_rate_hz)
    assert period is not None
    receivers = [r for r in msg.receivers if r in PHASES]
    if not can_dbc.is_control_loop(msg) or len(msg.senders) != 1 or not receivers:
        return period
    sender = PHASES.get(msg.senders[0])
    if sender is None:
        return period
    gaps = [(PHASES[r] - sender) % 1.0 for r in receivers]
    return min(g if g > 0 else 1.0 for g in gaps) * period


def analyse(db, control_rate_hz: float, bitrate: int, horizon_s: float = 10.0) -> list[MessageTiming]:
    """Every periodic vehicle message, in priority order, with its worst-case response."""
    tau = 1.0 / bitrate
    msgs = sorted((m for m in db.messages if not can_dbc.is_io(m) and can_dbc.cycle_s(m, control_rate_hz)),
                  key=lambda m: m.frame_id)
    c = {m.frame_id: worst_case_bits(m.length, m.is_extended_frame) * tau for m in msgs}
    t = _periods(msgs, control_rate_hz)
    out = []
    for i, m in enumerate(msgs):
        hp = msgs[:i]
        blocking = max((c[k.frame_id] for k in msgs[i + 1:]), default=0.0)
        busy = _fixed_point(lambda w: blocking + sum(math.ceil(w / t[k.frame_id] - 1e-12) * c[k.frame_id]
                                                     for k in (*hp, m)), c[m.frame_id], horizon_s)
        response = instances = None
        if busy is not None:
            instances = max(1, math.ceil(busy / t[m.frame_id] - 1e-12))
            worst = 0.0
            for q in range(instances):
                w = _fixed_point(lambda w, q=q: blocking + q * c[m.frame_id] + sum(
                    math.ceil((w + tau) / t[k.frame_id] - 1e-12) * c[k.frame_id] for k in hp),
                    blocking + q * c[m.frame_id], horizon_s)
                if w is None:
                    worst = math.inf
                    break
                worst = max(worst, w - q * t[m.frame_id] + c[m.frame_id])
            response = None if math.isinf(worst) else worst
        out.append(MessageTiming(m, t[m.frame_id], deadline_s(m, control_rate_hz), c[m.frame_id],
                                 blocking, busy, instances, response))
    return out


def _periods(msgs, control_rate_hz: float) -> dict[int, float]:
    """Each periodic message's period (the callers keep only the periodic ones)."""
    out = {}
    for m in msgs:
        period = can_dbc.cycle_s(m, control_rate_hz)
        assert period is not None
        out[m.frame_id] = period
    return out


def _fixed_point(f, start: float, horizon_s: float) -> float | None:
    """The least w >= start with w = f(w), by iteration; None past ``horizon_s`` (no bound)."""
    w = start
    while True:
        nxt = f(w)
        if nxt <= w + 1e-15:
            return nxt
        if nxt > horizon_s:
            return None
        w = nxt


# Payload patterns tried for a frame's longest stuffing (every byte the same): runs of four and
# five equal bits, which a stuff bit lengthens into a new run.
STUFFING_PATTERNS = (0x00, 0xFF, 0xF0, 0x0F, 0x78, 0x87, 0x3C, 0xC3, 0x1E, 0xE1)


def longest_payload(frame_id: int, dlc: int, extended: bool = False) -> bytes:
    """The payload of ``dlc`` bytes among the patterns tried whose frame stuffs the most."""
    from hil.canbus.frames import frame_time

    return max((bytes([b]) * dlc for b in STUFFING_PATTERNS),
               key=lambda data: frame_time(frame_id, data, extended).to_eof)


def blocking_frame_id(db, control_rate_hz: float) -> int:
    """The frame the critical instant puts on the bus first: the longest (of the lowest
    priority among the longest), whose own response is then only its length."""
    msgs = [m for m in db.messages if not can_dbc.is_io(m) and can_dbc.cycle_s(m, control_rate_hz)]
    return max(msgs, key=lambda m: (m.length, m.frame_id)).frame_id


def worst_case_release(db, control_rate_hz: float, bitrate: int, duration_s: float | None = None
                       ) -> dict[int, float]:
    """The critical instant on the modelled bus (``hil.canbus.model``): every periodic vehicle
    message queued together by its sender's controller, then once per period, each with the
    payload that stuffs its frame the most, and the longest of them one bit earlier, so that it
    holds the bus when the others are queued (the blocking of the analysis); per ID the longest
    response seen."""
    from hil.canbus.controller import CanController
    from hil.canbus.model import CanBusModel, WireFaults
    from hil.faults.record import FaultRecord
    from hil.transport.inproc import FrozenMessage

    msgs = [m for m in db.messages if not can_dbc.is_io(m) and can_dbc.cycle_s(m, control_rate_hz)]
    periods = _periods(msgs, control_rate_hz)
    duration = duration_s or 2 * max(periods.values())
    bus = CanBusModel(bitrate, WireFaults((), (), 0, lambda: 0.0), FaultRecord(None), "sim")
    senders = {node: CanController(node) for m in msgs for node in m.senders}
    for name, controller in senders.items():
        bus.attach(name, controller, frozenset())
    payloads = {m.frame_id: longest_payload(m.frame_id, m.length, m.is_extended_frame) for m in msgs}
    tau = 1.0 / bitrate
    longest = blocking_frame_id(db, control_rate_hz)
    releases = sorted((k * periods[m.frame_id] + (0.0 if m.frame_id == longest else tau), m.frame_id, m)
                      for m in msgs for k in range(int(duration / periods[m.frame_id] + 1e-9)))
    for at, frame_id, m in releases:
        bus.advance(at)
        frame = FrozenMessage(at, frame_id, bool(m.is_extended_frame), False, False, "sim",
                              m.length, payloads[frame_id])
        senders[m.senders[0]].give(frame, at)
    bus.advance(duration + 1.0)
    return {i: max(times) for i, times in bus.response_s.items()}
