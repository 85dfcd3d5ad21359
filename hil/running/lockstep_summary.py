"""A lockstep run's summary, from the bench as the ride left it: after the ride the boards go
on for the tester's read, so the ride's end is taken when it came (``RideEnd``), and the summary
is made of that and of what the read found."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from hil.evidence.summary import BusEvidence, RunSummary, receive_errors, write_summary
from hil.evidence.verdict import decide
from hil.faults.record import FaultRecord, summary_of
from hil.scenarios.scenario import Scenario

if TYPE_CHECKING:
    from hil.running.lockstep import _Bench, _Progress

IDEAL_BUS = "ideal: every frame at its receivers at once (--bus-model ideal)"


@dataclass(frozen=True)
class RideEnd:
    """The ride's end as the summary tells it, taken when it came: the boards go on for the
    tester's read, and what they count meanwhile (frames, response times) is not the ride's."""

    now: float
    plant_t: float
    completed: bool
    fell: bool
    master_state: str | None
    master_fault: str | None
    rejected_frames: dict[str, int | None]
    lost_frames: dict[str, int | None]
    receive_errors: dict[str, dict[str, int] | None]
    bus: BusEvidence

    @classmethod
    def of(cls, bench: _Bench, now: float) -> RideEnd:
        boards = bench.boards
        plant = bench.plant if "plant" in boards else None
        master = bench.master if "master" in boards else None
        return cls(now, plant.plant.t if plant is not None else 0.0,
                   plant is not None and plant.finished,
                   bool(plant is not None and plant.plant.fall.fell),
                   master.state.name if master is not None else None,
                   master.fault.name if master is not None else None,
                   rejected_frames={n: b.port.stats.rejected for n, b in boards.items()},
                   lost_frames={n: b.port.stats.lost for n, b in boards.items()},
                   receive_errors={n: receive_errors(b.port.stats) for n, b in boards.items()},
                   bus=(bench.segment.evidence() if bench.segment is not None
                        else BusEvidence(IDEAL_BUS)))


def finish(scenario: Scenario, out_dir: Path, bench: _Bench, fault_record: FaultRecord,
            state: _Progress) -> dict:
    recorder = bench.recorder
    plant = bench.plant if "plant" in bench.boards else None
    ride = state.ride or RideEnd.of(bench, state.now)
    now, wall, fell = ride.now, state.wall_s, ride.fell
    release = plant.release_time if plant is not None else None
    summary = RunSummary(
        recorder.figures,
        verdict=decide(ride.completed, fell, []),
        fell=fell,
        completed=ride.completed,
        stopped_because=state.stopped_because or ("fell" if fell else "scenario complete"),
        fall_time_s=plant.plant.fall.time_s if plant is not None and fell else None,
        sim_time_s=round(ride.plant_t, 9) if release is not None else 0.0,
        total_sim_time_s=round(now, 9),
        release_time_s=round(release, 9) if release is not None else None,
        wall_time_s=round(wall, 3) if wall else None,
        realtime_factor=round(now / wall, 2) if wall else None,
        master_state=ride.master_state,
        master_fault=ride.master_fault,
        rejected_frames=ride.rejected_frames,
        lost_frames=ride.lost_frames,
        receive_errors=ride.receive_errors,
        faults=summary_of(scenario.faults, fault_record.counts(), state.kills),
        injected_faults=state.kills,
        frames_by_message=recorder.frame_counts,
        mode="lockstep",
        scenario=scenario,
        bus=ride.bus,
        dtcs=state.dtcs,
        diag=state.diag or None,
        dtc_read_s=round(state.now - ride.now, 6) if state.ride is not None else None,
    ).as_dict()
    write_summary(out_dir, summary)
    return summary
