"""One campaign run, as a worker executes it: a lockstep run into its own folder, one row back.

The worker writes the run's folder (bus.log, states.csv, summary.json, faults.log, logs/) and
returns only the row of results.csv: the driver never moves a log. Whatever goes wrong inside
the run becomes the row's ``error``, so one bad run never stops the others.

How the firmware reacted is read where a tester on the vehicle bus would see it
(``ReactionWatch``): an EMERGENCY frame (the master entered FAULT), a MOTOR_x_STATUS with fault
bits set, a MASTER_HMI with warnings. The HMI frame comes every 100 ms, so a warning is seen up
to one HMI cycle after the master raised it.
"""

from __future__ import annotations

import math
import os
import shutil
import socket
import time
from pathlib import Path

import can

import can_dbc
from firmware.boards.master import MasterWarning
from hil.campaign.matrix import Run
from hil.lockstep import run_lockstep

COLUMNS = ("run", "cell", "seed", "verdict", "fell", "max_abs_pitch_deg", "fall_time_s",
           "time_to_detect_s", "first_reaction", "time_in_fault_s", "master_fault",
           "frames_injected", "sim_time_s", "error", "folder")
WALL_COLUMNS = ("wall_s", "worker")  # differ between two runs of one campaign; all else must not


class ReactionWatch(can.Listener):
    """The firmware's visible reactions on the vehicle bus, in time order (board time)."""

    def __init__(self, db, control_rate_hz: float):
        self._by_id = {}
        for name in ("EMERGENCY", "MASTER_HMI", "MOTOR_L_STATUS", "MOTOR_R_STATUS"):
            msg = db.get_message_by_name(name)
            self._by_id[msg.frame_id] = msg
        self._emergency_id = db.get_message_by_name("EMERGENCY").frame_id
        self._emergency_cycle = can_dbc.cycle_s(self._by_id[self._emergency_id], control_rate_hz)
        self.reactions: list[tuple[float, str]] = []  # (t, what) on each change
        self.fault_episodes: list[list[float]] = []  # [first, last] EMERGENCY of each
        self._last: dict[int, str] = {}

    def on_message_received(self, msg: can.Message) -> None:
        dbc_msg = self._by_id.get(msg.arbitration_id)
        if dbc_msg is None or len(msg.data) != dbc_msg.length:
            return
        signals = dbc_msg.decode(msg.data, decode_choices=True)
        t = msg.timestamp
        if msg.arbitration_id == self._emergency_id:
            # EMERGENCY goes out on entry into FAULT and every cycle while in it.
            episodes = self.fault_episodes
            if not episodes or t - episodes[-1][1] > 1.5 * self._emergency_cycle:
                episodes.append([t, t])
                self.reactions.append((t, f"EMERGENCY {signals['FaultCode']}"))
            episodes[-1][1] = t
            return
        if dbc_msg.name == "MASTER_HMI":
            flags = MasterWarning(int(signals["Warnings"]))
            what = f"MASTER_HMI warning {flags.name}" if flags else ""
        else:
            what = f"{dbc_msg.name} Faults=0x{int(signals['Faults']):X}" if signals["Faults"] else ""
        if what and what != self._last.get(msg.arbitration_id):
            self.reactions.append((t, what))
        self._last[msg.arbitration_id] = what

    def first_after(self, t: float) -> tuple[float, str] | None:
        return next(((at, what) for at, what in self.reactions if at >= t - 1e-9), None)

    def time_in_fault_s(self, end: float) -> float:
        """The master's time in FAULT: each episode lasts to one cycle past its last
        EMERGENCY, or to the end of the run."""
        return sum(min(last + self._emergency_cycle, end) - first
                   for first, last in self.fault_episodes)


def execute(run: Run, root: str) -> dict:
    """Run one campaign run into ``root/run.folder``; return its row (see COLUMNS)."""
    wall0 = time.perf_counter()
    folder = Path(root) / run.folder
    row: dict = {"run": run.index, "cell": run.cell, **dict(run.values), "seed": run.seed,
                 "folder": run.folder, "error": ""}
    try:
        shutil.rmtree(folder, ignore_errors=True)  # a run cut short last time starts afresh
        db = can_dbc.default_database()
        watch = ReactionWatch(db, run.scenario.control_rate_hz)
        summary = run_lockstep(run.scenario, folder, db, listeners=[watch])
        row.update(outcome(summary, watch))
    except Exception as exc:  # a crashing run is a row with its error, never the campaign's end
        row["error"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:300]
    row["wall_s"] = round(time.perf_counter() - wall0, 3)
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


def outcome(summary: dict, watch: ReactionWatch) -> dict:
    """The figures of one finished run: verdict, pitch, detection and time in FAULT."""
    firsts = [f["first_at_s"] for f in summary.get("faults", []) if f.get("first_at_s") is not None]
    injected = sum(f["injected"] for f in summary.get("faults", []))
    first_fault = min(firsts) if firsts else None
    reaction = watch.first_after(first_fault) if first_fault is not None else None
    fall = summary.get("fall_time_s")
    pitch = summary.get("max_abs_pitch_rad")
    return {
        "verdict": summary["verdict"],
        "fell": summary["fell"],
        "max_abs_pitch_deg": math.degrees(pitch) if pitch is not None else None,
        "fall_time_s": fall,
        "time_to_detect_s": round(reaction[0] - first_fault, 6) if reaction else None,
        "first_reaction": reaction[1] if reaction else "",
        "time_in_fault_s": round(watch.time_in_fault_s(summary["total_sim_time_s"]), 6),
        "master_fault": summary.get("master_fault") or "",
        "frames_injected": injected,
        "sim_time_s": summary["sim_time_s"],
    }
