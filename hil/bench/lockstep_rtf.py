"""Lockstep real-time factor of paper_fig12 at 500 Hz on one core, and where the time goes.

The timed runs alternate the CAN bus model (the default) with ``--bus-model ideal``: the
model's cost is the ratio of their median periods.

    python -m hil.bench.lockstep_rtf [--scenario paper_fig12] [--rate 500] [--repeats 3]

Real-time factor = simulated seconds (calibration hold included) per wall second of the
simulation loop (the summary's ``realtime_factor``; building the boards is start-up and not
counted), median of the runs. The profile attributes cProfile's own time per function to areas of
the data path. A reference loop is timed too, so figures from machines of different speed can be
compared.

The "library floor" is what the calls every frame must make cost on their own: cantools encode
(strict=False) and decode, python-can's candump Logger, filterpy's predict + update, each timed
in a tight loop and multiplied by how often the profiled run made it. No code of ours can make
the lockstep faster than that ceiling while frames pass through those libraries. One more run
times the same calls where the run makes them (a clock around each, its own cost taken off):
inside the run they cost more than in their tight loops, which keeps the ceiling out of reach.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import tempfile
import time
import timeit
from io import StringIO
from pathlib import Path

import can

import can_dbc
from hil import scenarios as scenario_mod
from hil.running.lockstep import run_lockstep
from hil.running.plan import RunPlan

AREAS = (  # (label, substring of the code path), first match wins
    ("cantools encode/decode", "/cantools/"),
    ("python-can bus, Message, Logger", "/can/"),
    ("Kalman (filterpy + numpy)", "/filterpy/"),
    ("numpy", "/numpy/"),
    ("CAN port + E2E (CRC, counter)", "firmware/hal/can_port"),
    ("CAN port + E2E (CRC, counter)", "firmware/hal/e2e"),
    ("in-process bus", "hil/transport/"),
    ("CAN bus model + controllers + driver", "hil/canbus/"),
    ("CAN bus model + controllers + driver", "firmware/hal/can_driver"),
    ("physics: dynamics + RK4", "plant/dynamics"),
    ("physics: dynamics + RK4", "plant/integrator"),
    ("physics: hub motors + power stages", "plant/drivetrain"),
    ("sensors + ADC", "plant/sensors"),
    ("plant board", "plant/board"),
    ("control algorithms", "firmware/app/"),
    ("calibration, timers, display", "firmware/hal/"),
    ("board logic", "firmware/boards/"),
    ("lockstep runner + recorder", "hil/"),
)


def area_of(filename: str) -> str:
    for label, part in AREAS:
        if part in filename:
            return label
    return "other (builtins, stdlib)"


def _per_call_us(fn, number: int = 3000) -> float:
    return min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6


def _calls(stats: pstats.Stats, path_part: str, function: str) -> int:
    # Stats.stats, the raw table pstats prints from, is not in typeshed's stub.
    table = stats.stats  # type: ignore[attr-defined]
    return sum(ncalls for (filename, _, name), (_, ncalls, _, _, _) in table.items()
               if path_part in filename and name == function)


def library_floor(db, stats: pstats.Stats, frames_by_message: dict[str, int], periods: float):
    """[(what, calls per period, us per call)] for the calls no frame or period can avoid."""
    total = sum(frames_by_message.values())
    enc_us = dec_us = 0.0  # per-call cost averaged over the frame mix of the run
    for name, count in frames_by_message.items():
        msg = db.get_message_by_name(name)
        values = {s.name: (s.minimum + s.maximum) / 2 if s.minimum is not None else 0
                  for s in msg.signals}
        data = msg.encode(values, strict=False)
        enc_us += count / total * _per_call_us(lambda: msg.encode(values, strict=False))
        dec_us += count / total * _per_call_us(lambda: msg.decode(data, decode_choices=False))
    writer = can.io.CanutilsLogWriter(StringIO())
    frame = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False, channel="sil0")
    from firmware.app.kalman import PitchKalman
    kalman = PitchKalman(0.002)
    return [
        ("cantools Message.encode", _calls(stats, "cantools", "encode") / periods, enc_us),
        ("cantools Message.decode", _calls(stats, "cantools", "decode") / periods, dec_us),
        ("python-can candump Logger", _calls(stats, "/can/io/canutils", "on_message_received")
         / periods, _per_call_us(lambda: writer.on_message_received(frame))),
        ("PitchKalman.step (filterpy)", _calls(stats, "/filterpy/", "update") / periods,
         _per_call_us(lambda: kalman.step(0.002, 0.01, 0.02))),
    ]


def library_calls():
    """(what, class, method) of the floor's calls, as the run makes them."""
    import cantools

    from firmware.app.kalman import PitchKalman
    return (("cantools Message.encode", cantools.database.can.Message, "encode"),
            ("cantools Message.decode", cantools.database.can.Message, "decode"),
            ("python-can candump Logger", can.io.CanutilsLogWriter, "on_message_received"),
            ("PitchKalman.step (filterpy)", PitchKalman, "step"))


def library_in_run(sc, db, out_dir: Path) -> dict[str, tuple[int, float]]:
    """{what: (calls, seconds)} of the floor's calls inside one lockstep run: each timed with
    perf_counter around it, less what that timing costs around a call doing nothing."""
    spent: dict[str, list] = {}
    clock = time.perf_counter

    def timed(what, fn):
        cell = spent.setdefault(what, [0, 0.0])

        def call(*args, **kwargs):
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                cell[0] += 1
                cell[1] += clock() - t0
        return call

    nothing = timed("nothing", lambda *args, **kwargs: None)
    for _ in range(20000):
        nothing(1, 2, strict=False)
    calls, secs = spent.pop("nothing")
    overhead = secs / calls
    originals = [(what, cls, name, cls.__dict__[name]) for what, cls, name in library_calls()]
    try:
        for what, cls, name, fn in originals:
            setattr(cls, name, timed(what, fn))
        run_lockstep(RunPlan.build(sc, db), out_dir)
    finally:
        for _, cls, name, fn in originals:
            setattr(cls, name, fn)
    return {what: (n, max(0.0, t - n * overhead)) for what, (n, t) in spent.items()}


def reference_loop_us() -> float:
    """sum(range(1000)), best of 5: how fast this machine runs plain Python."""
    return min(timeit.repeat("sum(range(1000))", number=2000, repeat=5)) / 2000 * 1e6


def measure(scenario: str = "paper_fig12", rate: float = 500.0, repeats: int = 3) -> dict:
    """The timed runs and the profiled one; what ``main`` prints and ``escooter-sil bench``
    reports (period_us, library_floor_us, realtime_factor...)."""
    sc = scenario_mod.load(scenario).with_overrides(control_rate_hz=rate)
    db = can_dbc.default_database()
    ref_us = reference_loop_us()
    ideal_sc = sc.with_values({("bus", "model"): "ideal"}, "hil.bench.lockstep_rtf")
    with tempfile.TemporaryDirectory() as tmp:
        rtfs, ideal_rtfs = [], []
        for i in range(repeats):  # the CAN model and the ideal bus in turns: one load for both
            ideal = run_lockstep(RunPlan.build(ideal_sc, db), Path(tmp) / f"ideal{i}")
            ideal_rtfs.append(ideal["total_sim_time_s"] / ideal["wall_time_s"])
            s = run_lockstep(RunPlan.build(sc, db), Path(tmp) / f"r{i}")
            rtfs.append(s["total_sim_time_s"] / s["wall_time_s"])
        prof = cProfile.Profile()
        prof.enable()
        run_lockstep(RunPlan.build(sc, db), Path(tmp) / "prof")
        prof.disable()
        in_run = library_in_run(sc, db, Path(tmp) / "timed-calls")
    stats = pstats.Stats(prof)
    by_area: dict[str, float] = {}
    for (filename, _, _), (_, _, tottime, _, _) in stats.stats.items():  # type: ignore[attr-defined]
        by_area[area_of(filename)] = by_area.get(area_of(filename), 0.0) + tottime
    periods = s["total_sim_time_s"] * rate
    floor = library_floor(db, stats, s["frames_by_message"], periods)
    in_run_us = {what: secs / periods * 1e6 for what, (_, secs) in in_run.items()}
    rtf = statistics.median(rtfs)
    return {"scenario": sc.name, "rate_hz": rate, "sim_s": s["total_sim_time_s"],
            "frames": sum(s["frames_by_message"].values()), "realtime_factors": rtfs,
            "realtime_factor": rtf, "period_us": 1e6 / rate / rtf,
            "ideal_realtime_factors": ideal_rtfs,
            "ideal_period_us": 1e6 / rate / statistics.median(ideal_rtfs),
            "library_floor_us": sum(calls * us for _, calls, us in floor), "floor": floor,
            "library_in_run_us": sum(in_run_us.values()), "library_in_run": in_run_us,
            "areas": by_area, "reference_loop_us": ref_us, "stats": stats}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper_fig12", help="scenario (default paper_fig12)")
    ap.add_argument("--rate", type=float, default=500.0, help="control rate Hz (default 500)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs, median reported (default 3)")
    args = ap.parse_args(argv)
    m = measure(args.scenario, args.rate, args.repeats)
    print(f"{m['scenario']} at {args.rate:g} Hz, lockstep, {m['sim_s']:.2f} s simulated, "
          f"{m['frames']} frames")
    print(f"real-time factor: median {m['realtime_factor']:.2f}x of {args.repeats} runs "
          f"({', '.join(f'{r:.2f}' for r in m['realtime_factors'])}); wall per simulated period "
          f"{m['period_us']:.0f} us")
    print(f"the CAN bus model's cost: {m['period_us']:.0f} us per period against "
          f"{m['ideal_period_us']:.0f} us on --bus-model ideal (medians of {args.repeats} runs "
          f"each, in turns), {m['period_us'] / m['ideal_period_us']:.2f}x")
    print(f"reference loop sum(range(1000)): {m['reference_loop_us']:.1f} us on this machine")
    print("\nwhere the time goes (cProfile own time, profiler overhead included):")
    total = sum(m["areas"].values())
    for label, sec in sorted(m["areas"].items(), key=lambda kv: -kv[1]):
        print(f"  {label:<34}{100 * sec / total:6.1f} %")
    floor_us = m["library_floor_us"]
    print("\nlibrary floor per simulated period (calls the frames and the filter cannot avoid):")
    for what, calls, us in m["floor"]:
        print(f"  {what:<28}{calls:6.2f} calls x {us:5.2f} us = {calls * us:6.1f} us")
    print(f"  {'sum':<28}{floor_us:37.1f} us -> ceiling {1e6 / args.rate / floor_us:.1f}x real "
          f"time, {100 * floor_us / m['period_us']:.0f} % of the measured period "
          f"(period / floor = {m['period_us'] / floor_us:.2f})")
    print("\nthe same calls inside the run (timed around each call, the timing's cost taken off):")
    for what, calls, us in m["floor"]:
        run_us = m["library_in_run"].get(what, 0.0)
        print(f"  {what:<28}{run_us:37.1f} us ({run_us / (calls * us):.2f}x its tight loop)")
    in_run = m["library_in_run_us"]
    print(f"  {'sum':<28}{in_run:37.1f} us ({in_run / floor_us:.2f}x the floor); our code "
          f"{m['period_us'] - in_run:.0f} us of the period")
    print("\ntop functions by own time:")
    m["stats"].sort_stats("tottime").print_stats(12)


if __name__ == "__main__":
    main()
