"""``RunControl``: what the live page asks of a running real-time run, and the ride it makes.

The page's thread (Bokeh's IOLoop) calls ``set_rider``, ``push`` and ``fault``; the orchestrator
attaches the run it is running (``attach``), carries out the fault requests in its own thread at
every supervision poll (``serve``: the rule checked and placed as a scenario's are, then sent to
every node, a kill's replacement started) and detaches at the end, when the ride is written.

A fault from the page is a rule of the run like a scenario's: ``fault("drop
message=PLANT_SENSORS duration_s=0.3")`` gets its window from now (``start_s`` is the scenario
time of the request plus ``LEAD_S``, so that every node has the rule before it opens) and is
on record in faults.log and summary.json with the text it was given. The ride (``ride_scenario``)
is the run's scenario with the rider's inputs as the bench sent them (the lean and the handlebar
as profiles that step where they changed, the pushes) and the page's rules: ``run --lockstep
--scenario RUN/ride.toml`` rides it again.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from hil.drive.bench import BenchRiderNode, Sent
from hil.errors import EscooterError
from hil.scenarios.scenario import Scenario
from hil.scenarios.writer import to_toml
from hil.transport.spec import timing_of
from plant.params import Push
from plant.profiles import Profile

if TYPE_CHECKING:
    from hil.running.realtime.orchestrator import Orchestrator

RIDE_TOML = "ride.toml"
LEAD_S = 0.1  # a page's fault opens this long after the request: every node has it by then


@dataclass(frozen=True)
class RiderInput:
    """A BENCH_RIDER frame the bench sent because something changed (not its repetitions)."""

    t_s: float  # scenario time it was sent (0: before the release, it acts from it)
    lean_deg: float
    handlebar_deg: float
    push: tuple[float, float] | None = None  # (force N, duration s) when it started a push


class RunControl:
    def __init__(self):
        self._lock = threading.Lock()
        self._requests: queue.Queue[tuple[str, Future]] = queue.Queue()
        self.run: Orchestrator | None = None
        self.bench: BenchRiderNode | None = None
        self.inputs: list[RiderInput] = []  # the rider's, in the order sent
        self.rules: list[str] = []  # the page's rules as the run took them (their windows set)
        self.saved: Path | None = None
        self.bench_sent: dict[str, int] = {}  # what the last run's bench sent, per message

    # -- the page's side ------------------------------------------------------------------------
    def _released_at(self) -> float | None:
        """The plant's release on the monotonic clock (None: no run, or not released yet)."""
        run = self.run
        if run is None or run.events.epoch is None or run.events.release_time is None:
            return None
        return run.events.epoch + run.events.release_time

    def scenario_time(self) -> float | None:
        """Seconds since the plant's release (None: no run, or not released yet)."""
        released = self._released_at()
        return None if released is None else time.monotonic() - released

    def set_rider(self, lean_deg: float | None = None, handlebar_deg: float | None = None) -> float | None:
        """New lean or handlebar, on the bus now; the monotonic time it went (None: no run)."""
        return self._ride(lambda bench: bench.set(lean_deg, handlebar_deg))

    def push(self, force_n: float, duration_s: float) -> float | None:
        return self._ride(lambda bench: bench.push(force_n, duration_s))

    def _ride(self, send: Callable[[BenchRiderNode], Sent]) -> float | None:
        """A frame of the bench's, sent and kept in the ride at its scenario time (0 before the
        release: it acts from it); the monotonic time it went (None: no run)."""
        with self._lock:
            if self.bench is None:
                return None
            sent = send(self.bench)
            released = self._released_at()
            at = 0.0 if released is None else max(0.0, sent.at - released)
            self.inputs.append(RiderInput(at, sent.lean_deg, sent.handlebar_deg, sent.push))
            return sent.at

    def fault(self, text: str) -> Future:
        """A fault rule (``--fault``'s grammar) for the running run; the future's result is the
        line the page shows (the rule as taken, or why it was refused)."""
        if self.run is None:
            return _answered("no run is going: nothing to inject into")
        done: Future = Future()
        self._requests.put((text, done))
        return done

    def diag(self, board: str, request: str) -> Future:
        """A UDS request to ``board`` through the run's tester; the future's result is its
        record (``hil.diag.requests.answer``), or a refusal's."""
        run = self.run
        if run is None or run.tester is None:
            return _answered({"request": request, "ok": False, "response": "no run is going"})
        try:
            return run.tester.ask(board, request)
        except EscooterError as exc:
            return _answered({"request": request, "ok": False, "response": f"refused: {exc}"})

    def boards(self) -> list[tuple[str, str, int, int]]:
        """Each node as it last said (once a second): its CAN controller's state, deadline
        misses and host overruns."""
        run = self.run
        if run is None:
            return []
        return [(name, s.can_state or "-", s.deadline_misses, s.host_overruns)
                for name, s in sorted(dict(run.events.status).items())]

    def bus_model(self) -> str | None:
        run = self.run
        return None if run is None else timing_of(run.spec)

    # -- the orchestrator's side ----------------------------------------------------------------
    def attach(self, run: Orchestrator) -> None:
        """A run has started (its boards have their start time)."""
        with self._lock:
            self.run, self.inputs, self.rules, self.saved = run, [], [], None
            self.bench_sent = {}
            self.bench = BenchRiderNode(run.plan, run.out)

    def serve(self) -> None:
        """The page's fault requests, carried out (in the orchestrator's thread)."""
        while True:
            try:
                text, done = self._requests.get_nowait()
            except queue.Empty:
                return
            done.set_result(self._take(text))

    def _take(self, text: str) -> str:
        run = self.run
        assert run is not None
        now = self.scenario_time()
        if now is None:
            return f"{text}: refused: the scooter is still held (a rule's time counts from its release)"
        rule = windowed(text, round(max(0.0, now) + LEAD_S, 3))
        try:
            run.add_faults([rule])
        except EscooterError as exc:
            return f"refused: {exc}"
        self.rules.append(rule)
        return f"fault {len(run.sc.faults)}: {rule}"

    def detach(self, say=lambda line: None) -> Path | None:
        """The run is over: the bench leaves the bus; the ride is written when the page drove
        anything (RUN/ride.toml), and ``say`` told where; its path, or None."""
        with self._lock:
            run, bench = self.run, self.bench
            self.run = self.bench = None
        if bench is not None:
            bench.stop()
            self.bench_sent = {bench.message.name: bench.sent} if bench.sent else {}
        while not self._requests.empty():  # asked too late: said so, never left waiting
            self._requests.get_nowait()[1].set_result("the run has ended")
        if run is None or not (self.inputs or self.rules):
            return None
        self.saved = save_ride(run.sc, self.inputs, run.out / RIDE_TOML)
        say(f"the ride driven from the page: {self.saved} (escooter-sil run --lockstep "
            f"--scenario {self.saved} rides it again)")
        return self.saved

    def save(self) -> Path | None:
        """The ride so far, written to RUN/ride.toml (the page's "Save this ride")."""
        run = self.run
        if run is None:
            return self.saved
        with self._lock:
            inputs = list(self.inputs)
        self.saved = save_ride(run.sc, inputs, run.out / RIDE_TOML)
        return self.saved


def _answered(result) -> Future:
    """A request answered at once (no run to carry it out)."""
    done: Future = Future()
    done.set_result(result)
    return done


def windowed(text: str, start_s: float) -> str:
    """A rule typed on the page with its window from ``start_s`` (scenario time): ``start_s``
    added when it has none, and a ``duration_s`` made its ``end_s`` (a kill's: its
    ``restart_at_s``, the board down that long), so that the rule on record says when it acted
    and a saved ride replays it at the same times."""
    words = text.split()
    keys = {w.partition("=")[0]: w.partition("=")[2] for w in words[1:] if "=" in w}
    if "start_s" not in keys and words:
        words.append(f"start_s={start_s:g}")
        keys["start_s"] = f"{start_s:g}"
    end_key = "restart_at_s" if words and words[0] == "kill" else "end_s"
    if "duration_s" in keys and end_key not in keys:
        try:
            end = float(keys["start_s"]) + float(keys["duration_s"])
        except ValueError:
            return " ".join(words)  # the grammar says what is wrong
        words = [w for w in words if not w.startswith("duration_s=")] + [f"{end_key}={end:g}"]
    return " ".join(words)


def ride_scenario(base: Scenario, inputs: list[RiderInput]) -> Scenario:
    """``base`` with the rider's inputs as the bench sent them, as the plant's ``BenchRider``
    takes each frame: the first sets the lean and the handlebar from its time on, a later one
    what it changed; a push from its time. A scenario profile's later points are gone once the
    page has set its value, as on the bench."""
    if not inputs:
        return base
    lean = _profile(base.get("rider", "lean_deg"), base.get("rider", "lean_kind"))
    bar = _profile(base.get("handlebar", "angle_deg"), base.get("handlebar", "kind"))
    pushes = list(base.pushes)
    last: RiderInput | None = None
    for i in inputs:
        if last is None or i.lean_deg != last.lean_deg:
            lean = lean.then(i.t_s, i.lean_deg)
        if last is None or i.handlebar_deg != last.handlebar_deg:
            bar = bar.then(i.t_s, i.handlebar_deg)
        if i.push is not None and i.push[1] > 0:
            pushes.append(Push(i.t_s, i.push[1], i.push[0]))
        last = i
    values = dict(base.values)
    values[("", "name")] = f"{base.name}_ride"  # else it would be named after its file
    values[("rider", "lean_deg")], values[("rider", "lean_kind")] = _points(lean), lean.kind
    values[("handlebar", "angle_deg")], values[("handlebar", "kind")] = _points(bar), bar.kind
    return replace(base, values=values, pushes=tuple(pushes))


def save_ride(base: Scenario, inputs: list[RiderInput], path: Path) -> Path:
    ride = ride_scenario(base, inputs)
    header = (f"The ride driven from the live page on {time.strftime('%Y-%m-%d %H:%M:%S')}, "
              f"from scenario {base.name}.\nReplay it: escooter-sil run --lockstep --scenario {path}")
    path.write_text(to_toml(ride, header=header), encoding="utf-8")
    return path


def _profile(points, kind: str) -> Profile:
    return Profile.from_points(points, kind) if points else Profile((0.0,), (0.0,), kind)


def _points(profile: Profile) -> list[list[float]]:
    return [[round(t, 6), v] for t, v in zip(profile.times, profile.values)
            if math.isfinite(t) and math.isfinite(v)]
