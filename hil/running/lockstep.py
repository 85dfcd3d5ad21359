"""Lockstep: the five boards in one process on a simulated clock, as fast as the CPU allows.

Each board has its own python-can bus (``escooter_inproc``) with acceptance filters from the DBC,
as each real board has its own CAN controller; a sixth bus listens to everything for the
recorder. The schedule is time-triggered: within every control period the plant ticks first
(samples sensors), then the master (phase 0.25), then the motor slaves (0.5); the HMI refreshes
every 100 ms. Ties go in a fixed board order, and nothing reads wall time except the progress
report, so one seed gives bit-identical bus.log, states.csv and faults.log.

The run is one ``RunPlan`` (``hil.running.plan``). Its frame rules act at the boards' edges
through the fault layer it stacks (``FaultPlan.layer``); its kill faults (``hil.faults.kills``,
the same schedule as in real time) stop a board at its time (no more ticks, no more frames, as
if its power were cut) and, with ``restart_at_s``, start a fresh one (as after a power cycle) on
the same bus at its first tick from then; its stall faults (``hil.faults.stalls``) leave out a
board's ticks inside their window, its CAN controller receiving meanwhile.
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import can

import can_dbc
from firmware.boards.base import Board
from firmware.boards.master import MasterBoard
from firmware.hal.display import Display, LogDisplay
from hil.canbus.segment import Segment
from hil.diag import ECU_NAMES, TESTER
from hil.diag.client import read_fault_memories
from hil.diag.lockstep import ScenarioTester
from hil.diag.nvm import open_nvm
from hil.errors import Terminated
from hil.evidence.recorder import RunRecorder
from hil.evidence.run_folder import logs_dir
from hil.evidence.states import first_push, sensor_gap
from hil.faults.bus import FaultBus
from hil.faults.record import FAULTS_LOG, FaultRecord
from hil.running.boards import BOARD_NAMES, Peripherals, build_board
from hil.running.lockstep_summary import RideEnd, finish
from hil.running.outages import Kills, Stalls
from hil.running.plan import RELEASE_TIMEOUT_S, RunPlan
from hil.transport.filters import acceptance_filters
from hil.transport.inproc import FrozenMessage, InProcessBus
from plant.board import PlantBoard


@runtime_checkable
class DrainingBus(Protocol):
    """A board's bus in lockstep: the in-process bus, or a wrapper (fault layer, edge) that
    hands on its ``drain``: every frame queued since the last tick, at once."""

    def drain(self) -> list[can.Message]: ...

    def send(self, msg: can.Message, timeout: float | None = None) -> None: ...

    def shutdown(self) -> None: ...


class Progress(Protocol):
    """What the run reports its simulated time to (``hil.running.progress.Progress``)."""

    def update(self, sim_s: float, final: bool = False) -> None: ...


LOCKSTEP_IFACE = "sil0"  # interface name the frames carry in bus.log
PROGRESS_EVERY = 50  # plant ticks between two progress reports
_channel_ids = itertools.count()


@dataclass
class _Progress:
    """How far the simulation got: what the summary is made of, also after an interrupt."""

    now: float = 0.0
    stopped_because: str | None = None
    kills: list[dict] = field(default_factory=list)  # what the kill faults did, when
    wall_s: float | None = None
    dtcs: dict[str, list | str] | None = None  # each ECU's fault memory, read at the end
    ride: RideEnd | None = None  # how the ride ended, before the tester's read
    diag: list[dict] = field(default_factory=list)  # the answers to the [[diag]] requests


class _Bench:
    """The boards and their buses, wired as the plan says; a board can be rebuilt."""

    def __init__(self, plan: RunPlan, recorder: RunRecorder, display, logs: dict,
                 edge, fault_record: FaultRecord, state: _Progress):
        self.plan, self.db, self.recorder, self.display = plan, plan.db, recorder, display
        self.logs, self.edge = logs, edge
        self.fault_record, self.state = fault_record, state
        self.channel = f"lockstep-{next(_channel_ids)}"
        self.boards: dict[str, Board] = {}
        self.buses: dict[str, DrainingBus] = {}
        self.fault_buses: dict[str, FaultBus] = {}
        # The modelled CAN bus (None: the ideal one, every frame at once through the channel).
        self.segment = (Segment(self.db, plan.bitrate, plan.scenario.control_rate_hz, plan.faults,
                                fault_record, LOCKSTEP_IFACE, lambda: self.plant.release_time,
                                self.ride_end)
                        if plan.bus_model == "can" else None)
        # Each ECU's NVM: the bench's, so it outlives the board's power cycles.
        self.nvms = {name: open_nvm(plan.nvm, name) for name in ECU_NAMES}
        self.tester_bus: DrainingBus | None = None

    def attach(self, name: str) -> None:
        log, segment = self.logs[name], self.segment
        controller = segment.controller_for(name) if segment is not None else None
        board = build_board(name, self.plan.scenario, self.db, Peripherals(
            log=log, make_display=lambda: self.display or LogDisplay(log),
            make_states=lambda: self.recorder.on_state, controller=controller,
            nvm=self.nvms.get(name)))
        # Frames nobody can change: the bus hands each to every receiver, no copy per receiver.
        board.port.frame_type, board.port.frame_channel = FrozenMessage, LOCKSTEP_IFACE
        bus: can.BusABC = InProcessBus(channel=self.channel, iface=LOCKSTEP_IFACE,
                                       can_filters=acceptance_filters(board.rx_ids))
        if segment is not None and controller is not None:
            bus = segment.node_bus(name, board.rx_ids, controller, bus, clock=lambda: self.state.now)
        if self.edge is not None:
            bus = self.edge(name, bus)
        bus = self.plan.faults.layer(bus, name, self.db, clock=lambda: self.state.now,
                                     release=lambda: self.plant.release_time, record=self.fault_record,
                                     ride_end=self.ride_end)
        if isinstance(bus, FaultBus):
            self.fault_buses[name] = bus
        assert isinstance(bus, DrainingBus), f"{type(bus).__name__} has no drain()"
        self.boards[name], self.buses[name] = board, bus

    def ride_end(self) -> float | None:
        """When the ride ended (None: it goes on): every fault rule's window closes there, so
        the tester's read after it is no fault's target and the counts are the ride's."""
        return self.state.ride.now if self.state.ride is not None else None

    @property
    def plant(self) -> PlantBoard:
        plant = self.boards["plant"]
        assert isinstance(plant, PlantBoard)
        return plant

    @property
    def master(self) -> MasterBoard:
        master = self.boards["master"]
        assert isinstance(master, MasterBoard)
        return master

    def detach(self, name: str) -> None:
        self.buses.pop(name).shutdown()
        self.fault_buses.pop(name, None)
        if self.segment is not None:
            self.segment.detach(name)

    def tester(self) -> DrainingBus:
        """The tester's bus: on the channel, and through its own controller on a modelled bus."""
        if self.tester_bus is None:
            ids = frozenset(can_dbc.diag_ids(self.db, node)[1] for node in ECU_NAMES.values())
            bus: can.BusABC = InProcessBus(channel=self.channel, iface=LOCKSTEP_IFACE,
                                           can_filters=acceptance_filters(ids))
            if self.segment is not None:
                bus = self.segment.node_bus(TESTER, ids, self.segment.controller_for(TESTER), bus,
                                            clock=lambda: self.state.now)
            assert isinstance(bus, DrainingBus)
            self.tester_bus = bus
        return self.tester_bus

    def shutdown(self) -> None:
        for bus in self.buses.values():
            bus.shutdown()
        if self.tester_bus is not None:
            self.tester_bus.shutdown()


def run_lockstep(plan: RunPlan, out_dir: Path, record: Path | None = None,
                 progress: Progress | None = None, display: Display | None = None,
                 edge: Callable[[str, can.BusABC], can.BusABC] | None = None,
                 listeners=()) -> dict:
    """Run one plan (``hil.running.plan``); writes bus.log, states.csv, summary.json, logs/ and,
    with fault rules, faults.log into out_dir.

    ``edge(board, bus)`` may wrap each board's bus (under the fault layer); the wrapper must
    offer the in-process bus's ``drain()``; ``listeners`` (python-can Listeners) see every
    frame bus.log gets, in its order. Returns the summary, whose ``verdict`` says how it
    ended; interrupted, it writes a partial summary and re-raises.
    """
    if plan.bus is not None or plan.external:
        raise ValueError("lockstep runs every board on its in-process bus: a plan without a bus "
                         "and without external boards")
    scenario = plan.scenario
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    logs = logs_dir(out_dir)
    recorder = RunRecorder(out_dir, plan.db, record, listeners, first_push(scenario.pushes),
                           sensor_gap(scenario.faults))
    state = _Progress()
    with ExitStack() as stack:
        streams = {n: stack.enter_context(open(logs / f"{n}.log", "w", encoding="utf-8"))
                   for n in BOARD_NAMES}
        faults_log = (stack.enter_context(open(out_dir / FAULTS_LOG, "w", encoding="utf-8"))
                      if scenario.faults else None)
        fault_record = FaultRecord(faults_log, LOCKSTEP_IFACE)
        bench = _Bench(plan, recorder, display, streams, edge, fault_record, state)
        try:
            for name in BOARD_NAMES:
                bench.attach(name)
            simulation = _Simulation(plan, bench, progress, state)
            simulation.run()
            state.dtcs = simulation.read_fault_memories()
        except KeyboardInterrupt as exc:
            state.stopped_because = ("terminated (SIGTERM)" if isinstance(exc, Terminated)
                                     else "interrupted (Ctrl-C)")
            finish(scenario, out_dir, bench, fault_record, state)
            raise
        finally:
            recorder.close()
            bench.shutdown()
    return finish(scenario, out_dir, bench, fault_record, state)


class _Simulation:
    """The time-triggered schedule: every board's ticks in time order, (k + phase) * period,
    computed, never accumulated; ties in board order."""

    def __init__(self, plan: RunPlan, bench: _Bench, progress: Progress | None, state: _Progress):
        self.bench, self.progress, self.state = bench, progress, state
        self.kills, self.stalls = Kills(plan, bench, state), Stalls(plan, bench)
        self.tap = InProcessBus(channel=bench.channel, iface=LOCKSTEP_IFACE)
        self.ride_over = self.ended = False
        # the scenario's [[diag]] requests, and the read after the ride: a tester on the bench
        self.diag = ScenarioTester(bench.db, bench.tester, self.step, lambda: state.now,
                                   plan.scenario.diag, state.diag)
        bench.buses["recorder"] = self.tap
        self.release_deadline = plan.scenario.master_config().calibration_s + RELEASE_TIMEOUT_S
        order = {name: i for i, name in enumerate(BOARD_NAMES)}
        # (time, board order, tick count, name)
        self.queue = [(b.phase * b.period_s, order[n], 0, n) for n, b in bench.boards.items()]
        heapq.heapify(self.queue)

    def run(self) -> None:
        state, plant = self.state, self.bench.plant
        # Wall time of the simulation itself: building the boards (filterpy's import of
        # scipy.stats alone is ~0.7 s, once per process) is start-up, not simulation speed.
        wall0 = time.perf_counter()
        try:
            while not self.ended and self.step():
                pass
        finally:
            self._record()
            state.wall_s = time.perf_counter() - wall0
        if self.progress is not None:
            self.progress.update(plant.plant.t if plant.release_time is not None else 0.0, final=True)

    def step(self) -> bool:
        """The next board's tick; False when the run is over (after the ride: never). A
        [[diag]] request runs the simulation on from inside a tick: the run can end there."""
        if (self.ended and not self.ride_over) or not self.queue:
            self.ended = True
            return False
        now, rank, k, name = heapq.heappop(self.queue)
        self.state.now = now
        if not self._period(now, rank, k, name):
            self.ended = True
            if self.diag.asking:  # the ride ended under a request: the ECUs answer it still
                self._end_ride()
        return not self.ended or self.ride_over

    def _end_ride(self) -> None:
        """From here the boards go on for the tester only: the ride's figures are final."""
        if not self.ride_over:
            self.ride_over = True
            self.state.ride = RideEnd.of(self.bench, self.state.now)
            self.bench.recorder.end_states()

    def read_fault_memories(self) -> dict[str, list | str]:
        """After the ride, fallen or not, the ECUs still powered: a tester reads each one's
        fault memory through UDS while every board (the plant too) goes on ticking; states.csv
        has ended with the ride, bus.log has the tester's frames."""
        self._end_ride()
        try:
            self.diag.rest(self.bench.plant.release_time)  # [[diag]] requests after the ride's end
            ecus = [b for b in ECU_NAMES if b in self.bench.boards]
            return read_fault_memories(self.diag.tester.client, ecus, self.bench.plant.release_time)
        finally:
            self._record()

    def _period(self, now: float, rank: int, k: int, name: str) -> bool:
        """One board's tick (or its power cut, or its stall); False when the run is over."""
        bench, kill = self.bench, self.kills
        if bench.segment is not None:
            bench.segment.advance(now)  # every frame on the bus by now, at its end of frame
        if not kill.power_up_if_back(name, now) and kill.cut_if_due(name, now, rank, self.queue):
            return self.state.stopped_because is None  # a killed plant: the world stopped
        board = bench.boards[name]
        if not self.stalls.holds(name, now):
            for fault_bus in bench.fault_buses.values():
                fault_bus.poll(now)  # frames delayed at their sender, due by now
            bus = bench.buses[name]
            for msg in board.tick(now, bus.drain()):
                bus.send(msg)
            if board.power_cycle_requested:
                self._power_cycle(name, now)
        heapq.heappush(self.queue, ((k + 1 + board.phase) * board.period_s, rank, k + 1, name))
        if self.ride_over:  # the tester's read after the ride: nothing ends it but the tester
            if name == "plant":
                self._record()
            return True
        if name == "plant" and not self._plant_ticked(k):
            return False
        plant = bench.plant
        if plant.release_time is None and now > self.release_deadline:
            self.state.stopped_because = _never_balanced(bench.master, self.release_deadline)
            return False
        if name == "plant" and self.diag.waiting:
            self.diag.due(now, plant.release_time)
        return not self.ended

    def _power_cycle(self, name: str, now: float) -> None:
        """A hard reset a tester asked for (UDS ECUReset), answered: the board off and on again,
        its NVM kept, as after a kill with restart_at_s; its next tick is the fresh board's."""
        bench = self.bench
        bench.boards[name].log(now, "ECUReset (hard reset) by a tester: power cycle")
        bench.detach(name)
        bench.attach(name)
        bench.boards[name].log(now, "powered up again after the ECUReset")

    def _plant_ticked(self, k: int) -> bool:
        """The tap keeps send order, drained once a period; only the plant's tick can end the
        scenario. False when it did."""
        self._record()
        plant = self.bench.plant
        if self.progress is not None and k % PROGRESS_EVERY == 0:
            self.progress.update(max(plant.plant.t, 0.0) if plant.release_time is not None else 0.0)
        return not plant.finished

    def _record(self) -> None:
        frames, segment = self.tap.drain(), self.bench.segment
        for frame in segment.recorded(frames) if segment is not None else frames:
            self.bench.recorder.on_frame(frame)


def _never_balanced(master: MasterBoard, deadline: float) -> str:
    return (f"the master never started balancing within {deadline:g} s "
            f"(state {master.state.name}, fault {master.fault.name}; see logs/master.log)")
