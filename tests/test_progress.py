"""The lockstep progress line: what it says while a run goes on."""

from __future__ import annotations

import io

from hil.running.progress import Progress


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_rate_counts_from_the_release_not_from_start_up():
    clock, out = FakeClock(), io.StringIO()
    progress = Progress(4.0, "demo", stream=out, clock=clock)
    clock.t += 3.0  # imports and the calibration hold: the scooter is still held (sim time 0)
    progress.update(0.0)
    clock.t += 1.0  # then 2 s simulated in 1 s of wall time
    progress.update(2.0)
    lines = out.getvalue().splitlines()
    assert lines[-1] == "demo  50% (2.00/4.00 s sim, 2.0x real time)"  # not 0.5x


def test_plain_lines_once_per_tenth_and_a_final_one():
    clock, out = FakeClock(), io.StringIO()
    progress = Progress(1.0, "p", stream=out, clock=clock)
    for k in range(0, 101):
        clock.t += 0.01
        progress.update(k / 100)
    progress.update(1.0, final=True)  # already printed at 100 %: not repeated
    lines = out.getvalue().splitlines()
    assert [line.split()[1] for line in lines] == [f"{p}%" for p in range(0, 101, 10)]
