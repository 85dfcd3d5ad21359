"""Lockstep: the five boards in one process on a simulated clock, as fast as the CPU allows.

Each board has its own python-can bus (``escooter_inproc``) with acceptance filters from the DBC,
as each real board has its own CAN controller; a sixth bus listens to everything for the
recorder. The schedule is time-triggered: within every control period the plant ticks first
(samples sensors), then the master (phase 0.25), then the motor slaves (0.5); the HMI refreshes
every 100 ms. Ties go in a fixed board order, and nothing reads wall time except the progress
report, so one seed gives bit-identical bus.log and states.csv. A ``[[kill]]`` board stops at
its time: no more ticks, no more frames, as if its power were cut.
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import can

from firmware.hal.display import Display, LogDisplay
from hil.boards import BOARD_NAMES, build_board
from hil.errors import Terminated
from hil.outputs import (RunRecorder, logs_dir, push_recovery, receive_errors, scenario_fields,
                         summarise, write_summary)
from hil.progress import Progress
from hil.scenario import Scenario
from hil.transport.filters import acceptance_filters
from hil.verdict import decide

LOCKSTEP_IFACE = "sil0"  # interface name the frames carry in bus.log
RELEASE_TIMEOUT_S = 5.0  # simulated time after calibration for the master to start balancing
_channel_ids = itertools.count()


@dataclass
class _Progress:
    """How far the simulation got: what the summary is made of, also after an interrupt."""

    now: float = 0.0
    stopped_because: str | None = None
    killed: list[str] = field(default_factory=list)
    wall_s: float | None = None


def run_lockstep(scenario: Scenario, out_dir: Path, db, record: Path | None = None,
                 progress: Progress | None = None, display: Display | None = None,
                 edge: Callable[[str, can.BusABC], can.BusABC] | None = None) -> dict:
    """Run one scenario variant; writes bus.log, states.csv, summary.json and logs/ into out_dir.

    ``edge(board, bus)`` may wrap each board's bus (the seam where faults act on frames); the
    wrapper must offer the in-process bus's ``drain()``. Returns the summary, whose ``verdict``
    says how it ended; interrupted, it writes a partial summary and re-raises.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    logs = logs_dir(out_dir)
    recorder = RunRecorder(out_dir, db, record)
    channel = f"lockstep-{next(_channel_ids)}"
    buses: dict[str, can.BusABC] = {}
    boards: dict = {}
    state = _Progress()
    with ExitStack() as stack:
        try:
            for name in BOARD_NAMES:
                log = stack.enter_context(open(logs / f"{name}.log", "w", encoding="utf-8"))
                board_display = (display or LogDisplay(log)) if name == "hmi" else None
                boards[name] = build_board(name, scenario, db, recorder.on_state, board_display, log)
            for name, board in boards.items():
                bus = can.Bus(interface="escooter_inproc", channel=channel, iface=LOCKSTEP_IFACE,
                              can_filters=acceptance_filters(board.rx_ids))
                buses[name] = edge(name, bus) if edge is not None else bus
            buses["recorder"] = can.Bus(interface="escooter_inproc", channel=channel,
                                        iface=LOCKSTEP_IFACE)
            _simulate(scenario, boards, buses, recorder, progress, state)
        except KeyboardInterrupt as exc:
            state.stopped_because = ("terminated (SIGTERM)" if isinstance(exc, Terminated)
                                     else "interrupted (Ctrl-C)")
            _finish(scenario, out_dir, boards, recorder, state)
            raise
        finally:
            recorder.close()
            for bus in buses.values():
                bus.shutdown()
    return _finish(scenario, out_dir, boards, recorder, state)


def _simulate(scenario: Scenario, boards, buses, recorder, progress, state: _Progress) -> None:
    plant, master = boards["plant"], boards["master"]
    tap = buses["recorder"]
    order = {name: i for i, name in enumerate(BOARD_NAMES)}
    kills = dict(scenario.kills)  # board -> t_s after release
    # (time, board order, tick count, name): time = (k + phase) * period, never accumulated.
    queue = [(b.phase * b.period_s, order[n], 0, n) for n, b in boards.items()]
    heapq.heapify(queue)
    release_deadline = scenario.master_config().calibration_s + RELEASE_TIMEOUT_S
    # Wall time of the simulation itself: building the boards (filterpy's import of
    # scipy.stats alone is ~0.7 s, once per process) is start-up, not simulation speed.
    wall0 = time.perf_counter()
    try:
        while queue:
            now, rank, k, name = heapq.heappop(queue)
            state.now = now
            board, bus = boards[name], buses[name]
            if name in kills and plant.release_time is not None and \
                    now >= plant.release_time + kills[name] - 1e-9:
                board.log(now, f"killed by the scenario ([[kill]] at t = {kills.pop(name):g} s): "
                               "no more ticks, no more frames")
                state.killed.append(name)
                bus.shutdown()
                if name == "plant":
                    state.stopped_because = "plant killed (injected fault)"
                    break
                continue
            for msg in board.tick(now, bus.drain()):
                bus.send(msg)
            if name == "plant" or plant.finished:  # the tap keeps send order; drain once a period
                for frame in tap.drain():
                    recorder.on_frame(frame)
            if plant.finished:
                break
            if plant.release_time is None and now > release_deadline:
                state.stopped_because = (
                    f"the master never started balancing within {release_deadline:g} s "
                    f"(state {master.state.name}, fault {master.fault.name}; see logs/master.log)")
                break
            heapq.heappush(queue, ((k + 1 + board.phase) * board.period_s, rank, k + 1, name))
            if progress is not None and name == "plant" and k % 50 == 0:
                progress.update(max(plant.plant.t, 0.0) if plant.release_time is not None else 0.0)
    finally:
        for frame in tap.drain():
            recorder.on_frame(frame)
        state.wall_s = time.perf_counter() - wall0
    if progress is not None:
        progress.update(plant.plant.t if plant.release_time is not None else 0.0, final=True)


def _finish(scenario: Scenario, out_dir: Path, boards, recorder, state: _Progress) -> dict:
    plant, master = boards.get("plant"), boards.get("master")
    now, wall = state.now, state.wall_s
    completed = plant is not None and plant.finished
    fell = bool(plant is not None and plant.plant.fall.fell)
    summary = summarise(
        recorder.rows,
        verdict=decide(completed, fell, []),
        fell=fell,
        completed=completed,
        stopped_because=state.stopped_because or ("fell" if fell else "scenario complete"),
        fall_time_s=plant.plant.fall.time_s if plant is not None else None,
        sim_time_s=round(plant.plant.t, 9) if plant is not None and plant.release_time is not None else 0.0,
        total_sim_time_s=round(now, 9),
        release_time_s=round(plant.release_time, 9) if plant is not None and plant.release_time is not None else None,
        wall_time_s=round(wall, 3) if wall else None,
        realtime_factor=round(now / wall, 2) if wall else None,
        master_state=master.state.name if master is not None else None,
        master_fault=master.fault.name if master is not None else None,
        push_recovery_s=push_recovery(recorder.rows, scenario.pushes),
        rejected_frames={n: b.port.stats.rejected for n, b in boards.items()},
        lost_frames={n: b.port.stats.lost for n, b in boards.items()},
        receive_errors={n: receive_errors(b.port.stats) for n, b in boards.items()},
        injected_faults=[{"kill": n, "t_s": t} for n, t in scenario.kills if n in state.killed],
        frames_by_message=recorder.frame_counts,
        mode="lockstep",
        **scenario_fields(scenario),
    )
    write_summary(out_dir, summary)
    return summary
