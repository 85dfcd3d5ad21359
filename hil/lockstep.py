"""Lockstep: the five boards in one process on a simulated clock, as fast as the CPU allows.

Each board has its own python-can bus (``escooter_inproc``) with acceptance filters from the DBC,
as each real board has its own CAN controller; a sixth bus listens to everything for the
recorder. The schedule is time-triggered: within every control period the plant ticks first
(samples sensors), then the master (phase 0.25), then the motor slaves (0.5); the HMI refreshes
every 100 ms. Ties go in a fixed board order, and nothing reads wall time except the progress
report, so one seed gives bit-identical bus.log and states.csv.
"""

from __future__ import annotations

import heapq
import itertools
import time
from pathlib import Path

import can

from firmware.hal.display import Display, LogDisplay
from hil.boards import BOARD_NAMES, build_all
from hil.errors import RunError
from hil.outputs import RunRecorder, push_recovery, scenario_fields, summarise, write_summary
from hil.progress import Progress
from hil.scenario import Scenario
from hil.transport.filters import acceptance_filters

LOCKSTEP_IFACE = "sil0"  # interface name the frames carry in bus.log
RELEASE_TIMEOUT_S = 5.0  # simulated time after calibration for the master to start balancing
_channel_ids = itertools.count()


def run_lockstep(scenario: Scenario, out_dir: Path, db, record: Path | None = None,
                 progress: Progress | None = None, display: Display | None = None) -> dict:
    """Run one scenario variant; writes bus.log, states.csv, summary.json into out_dir."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    hmi_log = open(out_dir / "hmi.log", "w", encoding="utf-8")
    recorder = RunRecorder(out_dir, db, record)
    channel = f"lockstep-{next(_channel_ids)}"
    buses: dict[str, can.BusABC] = {}
    try:
        boards = build_all(scenario, db, recorder.on_state, display or LogDisplay(hmi_log))
        plant = boards["plant"]
        for name, board in boards.items():
            buses[name] = can.Bus(interface="escooter_inproc", channel=channel, iface=LOCKSTEP_IFACE,
                                  can_filters=acceptance_filters(board.rx_ids))
        tap = can.Bus(interface="escooter_inproc", channel=channel, iface=LOCKSTEP_IFACE)
        buses["recorder"] = tap
        order = {name: i for i, name in enumerate(BOARD_NAMES)}
        # (time, board order, tick count, name): time = (k + phase) * period, never accumulated.
        queue = [(b.phase * b.period_s, order[n], 0, n) for n, b in boards.items()]
        heapq.heapify(queue)
        release_deadline = scenario.master_config().calibration_s + RELEASE_TIMEOUT_S
        now = 0.0
        # Wall time of the simulation itself: building the boards (filterpy's import of
        # scipy.stats alone is ~0.7 s, once per process) is start-up, not simulation speed.
        wall0 = time.perf_counter()
        while True:
            now, rank, k, name = heapq.heappop(queue)
            board, bus = boards[name], buses[name]
            frames = bus.drain()
            for msg in board.tick(now, frames):
                bus.send(msg)
            if name == "plant" or plant.finished:  # the tap keeps send order; drain once a period
                for frame in tap.drain():
                    recorder.on_frame(frame)
            if plant.finished:
                break
            if plant.release_time is None and now > release_deadline:
                raise RunError(f"the master never started balancing within {release_deadline:g} s "
                               f"(state {boards['master'].state.name}, fault {boards['master'].fault.name})")
            heapq.heappush(queue, ((k + 1 + board.phase) * board.period_s, rank, k + 1, name))
            if progress is not None and name == "plant" and k % 50 == 0:
                progress.update(max(plant.plant.t, 0.0) if plant.release_time is not None else 0.0)
        wall = time.perf_counter() - wall0
        if progress is not None:
            progress.update(plant.plant.t, final=True)
        master = boards["master"]
        summary = summarise(
            recorder.rows,
            fell=plant.plant.fall.fell,
            fall_time_s=plant.plant.fall.time_s,
            sim_time_s=round(plant.plant.t, 9),
            total_sim_time_s=round(now, 9),
            release_time_s=round(plant.release_time, 9),
            wall_time_s=round(wall, 3),
            realtime_factor=round(now / wall, 2) if wall > 0 else None,
            master_state=master.state.name,
            master_fault=master.fault.name,
            push_recovery_s=push_recovery(recorder.rows, scenario.pushes),
            rejected_frames={n: b.port.stats.rejected for n, b in boards.items()},
            lost_frames={n: b.port.stats.lost for n, b in boards.items()},
            frames_by_message=recorder.frame_counts,
            mode="lockstep",
            **scenario_fields(scenario),
        )
        write_summary(out_dir, summary)
        return summary
    finally:
        recorder.close()
        hmi_log.close()
        for bus in buses.values():
            bus.shutdown()
