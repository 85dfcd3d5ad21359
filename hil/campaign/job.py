"""One campaign run, as a worker executes it: a lockstep run into its own folder, one row back.

The worker writes the run's folder (bus.log, states.csv, summary.json, faults.log, logs/) and
returns only the row of results.csv: the driver never moves a log. Whatever goes wrong inside
the run becomes the row's ``error``, so one bad run never stops the others.

When the firmware noticed the fault comes from two places. The boards' debug ports
(logs/<board>.log) say, to the period, when a board raised a warning, entered FAULT, took an
EMERGENCY, rejected an implausible value or lost a heartbeat. On the bus (``ReactionWatch``)
come what no debug line states: a motor slave's status fault bits (set for each period with
rejected command frames), and EMERGENCY, whose episodes measure the master's time in FAULT.
"""

from __future__ import annotations

import math
import os
import re
import socket
import time
from pathlib import Path

import can

import can_dbc
from firmware.boards.base import DEBUG_LINE
from firmware.hal.can_port import FrameCheck
from hil.campaign.matrix import Run
from hil.evidence import run_folder
from hil.evidence.run_folder import LOGS_DIR
from hil.running.lockstep import run_lockstep

# A total sensor gap's figures (summary.json sensor_gap): empty in a run without one.
GAP_COLUMNS = ("gap_max_abs_pitch_deg", "gap_pitch_error_deg", "gap_back_within_s")
# The modelled bus's figures (summary.json): the longest torque command's response, and the
# run's transmit overruns, frames past their deadline and bus-off events (empty: ideal bus).
BUS_COLUMNS = ("torque_latency_max_ms", "tx_overruns", "frames_late", "bus_off_events")
# The ride's figures (summary.json), what a control law is judged by.
RIDE_COLUMNS = ("pitch_rms_deg", "push_recovery_s", "torque_rms_nm")
NEVER = "never"  # push_recovery_s of a run pushed that never settled (empty: no push)
COLUMNS = ("run", "cell", "seed", "verdict", "fell", "max_abs_pitch_deg", *RIDE_COLUMNS, "fall_time_s",
           "time_to_detect_s", "first_reaction", "time_in_fault_s", "master_fault",
           "frames_injected", *GAP_COLUMNS, *BUS_COLUMNS, "sim_time_s", "error", "folder")
WALL_COLUMNS = ("wall_s", "worker")  # differ between two runs of one campaign; all else must not


# Debug-port lines that are a reaction to something wrong (Board.log's text after the node).
REACTION_TEXT = re.compile(r"^(warning \w+:|\w+ -> FAULT|EMERGENCY|rejected |dropped |\w+ lost:)")


class ReactionWatch(can.Listener):
    """The firmware's reactions that show on the bus only, in board time."""

    def __init__(self, db, control_rate_hz: float):
        # A status frame a receiving board would reject says nothing: judged as they judge it.
        self._status = {check.frame_id: check for check in
                        (FrameCheck(db.get_message_by_name(n), sequence=False)
                         for n in ("MOTOR_L_STATUS", "MOTOR_R_STATUS"))}
        emergency = db.get_message_by_name("EMERGENCY")
        self._emergency_id = emergency.frame_id
        cycle = can_dbc.cycle_s(emergency, control_rate_hz)
        if cycle is None:
            raise ValueError("the DBC's EMERGENCY has no cycle time: its episodes cannot be told apart")
        self._emergency_cycle = cycle
        self.reactions: list[tuple[float, str]] = []  # (t, what) at each change
        self.fault_episodes: list[list[float]] = []  # [first, last] EMERGENCY of each
        self._faults: dict[int, int] = {}

    def on_message_received(self, msg: can.Message) -> None:
        t = msg.timestamp
        if msg.arbitration_id == self._emergency_id:
            # EMERGENCY goes out on entry into FAULT and every cycle while in it.
            episodes = self.fault_episodes
            if not episodes or t - episodes[-1][1] > 1.5 * self._emergency_cycle:
                episodes.append([t, t])
            episodes[-1][1] = t
            return
        status = self._status.get(msg.arbitration_id)
        if status is None or msg.is_remote_frame:
            return
        values = status.check(msg.data)
        if isinstance(values, str):
            return
        faults = int(values["Faults"])
        if faults and faults != self._faults.get(msg.arbitration_id):
            self.reactions.append((t, f"{status.name} Faults=0x{faults:X}"))
        self._faults[msg.arbitration_id] = faults

    def time_in_fault_s(self, end: float) -> float:
        """The master's time in FAULT: each episode lasts to one cycle past its last
        EMERGENCY, or to the end of the run."""
        return sum(min(last + self._emergency_cycle, end) - first
                   for first, last in self.fault_episodes)


def logged_reactions(logs: Path) -> list[tuple[float, str]]:
    """(t, "NODE text") of every reaction line on the boards' debug ports."""
    out = []
    for path in sorted(logs.glob("*.log")):
        for line in path.read_text(encoding="utf-8").splitlines():
            m = DEBUG_LINE.match(line)
            if m and REACTION_TEXT.match(m.group(3)):
                # the text up to its evidence: "MASTER BALANCE -> FAULT: SENSOR_TIMEOUT"
                parts = m.group(3).split(":")
                what = ":".join(parts[:2] if "-> FAULT" in parts[0] else parts[:1])
                out.append((float(m.group(1)), f"{m.group(2)} {what}"))
    return out


def base_row(run: Run, error: str = "") -> dict:
    """What a row says of its run before any figure: which run it is, and its error if any."""
    return {"run": run.index, "cell": run.cell, **dict(run.values), "seed": run.seed,
            "folder": run.folder, "error": error}


def error_text(exc: BaseException) -> str:
    """An exception as one line of results.csv."""
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:300]


def execute(run: Run, root: str) -> dict:
    """Run one campaign run into ``root/run.folder``; return its row (see COLUMNS)."""
    wall0 = time.perf_counter()
    folder = Path(root) / run.folder
    row = base_row(run)
    try:
        # A run cut short last time starts afresh: only what it wrote is cleared.
        run_folder.claim(folder, run_folder.RUN, overwrite=True,
                         command=f"escooter-sil campaign: run {run.index} ({run.cell}, seed {run.seed})")
        watch = ReactionWatch(run.plan.db, run.scenario.control_rate_hz)
        summary = run_lockstep(run.plan, folder, listeners=[watch])
        row.update(outcome(summary, watch, logged_reactions(folder / LOGS_DIR)))
        if run.scenario.pushes and row["push_recovery_s"] is None:
            row["push_recovery_s"] = NEVER  # pushed, and the pitch never settled after it
        row.update(bus_figures(summary, torque_commands(run.plan.db)))
    except Exception as exc:  # a crashing run is a row with its error, never the campaign's end
        row["error"] = error_text(exc)
    row["wall_s"] = round(time.perf_counter() - wall0, 3)
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


def torque_commands(db) -> list[str]:
    """The master's control-loop vehicle frames: the torque commands the motor slaves act on."""
    return [m.name for m in db.messages if can_dbc.is_control_loop(m) and not can_dbc.is_io(m)
            and m.senders == ["MASTER"]]


def bus_figures(summary: dict, torque: list[str]) -> dict:
    """What the modelled bus did in one run (nothing on the ideal bus)."""
    responses = summary.get("response_time_ms")
    if responses is None:
        return {}
    latencies = [responses[n]["max"] for n in torque if n in responses]
    controllers = (summary.get("can_controllers") or {}).values()
    return {"torque_latency_max_ms": max(latencies, default=None),
            "tx_overruns": sum((summary.get("tx_overruns") or {}).values()),
            "frames_late": sum((summary.get("frames_late") or {}).values()),
            "bus_off_events": sum(c["bus_off_events"] for c in controllers)}


def outcome(summary: dict, watch: ReactionWatch, logged: list[tuple[float, str]]) -> dict:
    """The figures of one finished run: verdict, pitch, detection and time in FAULT."""
    firsts = [f["first_at_s"] for f in summary.get("faults", []) if f.get("first_at_s") is not None]
    injected = sum(f["injected"] for f in summary.get("faults", []))
    first_fault = min(firsts) if firsts else None
    reaction, time_to_detect = None, None
    if first_fault is not None:
        after = [r for r in watch.reactions + logged if r[0] >= first_fault - 1e-9]
        reaction = min(after, default=None)
        if reaction is not None:
            time_to_detect = round(reaction[0] - first_fault, 6)
    fall = summary.get("fall_time_s")
    pitch = summary.get("max_abs_pitch_rad")
    gap = summary.get("sensor_gap") or {}
    return {
        "verdict": summary["verdict"],
        "fell": summary["fell"],
        "max_abs_pitch_deg": math.degrees(pitch) if pitch is not None else None,
        **{k: summary.get(k) for k in RIDE_COLUMNS},
        "fall_time_s": fall,
        "time_to_detect_s": time_to_detect,
        "first_reaction": reaction[1] if reaction else "",
        "time_in_fault_s": round(watch.time_in_fault_s(summary["total_sim_time_s"]), 6),
        "master_fault": summary.get("master_fault") or "",
        "frames_injected": injected,
        "gap_max_abs_pitch_deg": gap.get("max_abs_pitch_deg"),
        "gap_pitch_error_deg": gap.get("pitch_error_at_end_deg"),
        "gap_back_within_s": gap.get("back_within_s"),
        "sim_time_s": summary["sim_time_s"],
    }
