"""The dashboard's Bokeh document: line plots of the signals and a table of states and counts.

Each browser tab is one Bokeh session with a document of its own, a ``Page``. The server runs
one periodic job for all of them (``Dashboard.tick``): every ``UPDATE_MS`` it advances the
shared ``Grid`` once (``Grid`` takes what is new from ``LiveView.take_new`` and puts every series
on one 40 ms grid, keeping each bucket's lowest and highest point), then each page streams the
rows it has not shown into its one ColumnDataSource (``stream(..., rollover=...)``: the browser
keeps the last window only), moves its x range to the newest frame, ``window_s`` wide, and every
``STATUS_EVERY`` updates rewrites the tables and the slow plots. The page is drawn to be cheap
to repaint twelve times a second beside a real-time run on two cores: the browser gets a tenth
of a 500 Hz line's points, one message per update, and no canvas legend. (A fifth, a 20 ms grid,
kept up for the first 20 s only: once the window was full, BokehJS redrawing 2 500 rows of 16
lines fell seconds behind, 3.8 s at the 95th percentile of a 40 s run; a 40 ms grid, 0.4 s.)
"""

from __future__ import annotations

import html
import math
from collections import deque
from functools import partial
from itertools import islice
from typing import NamedTuple

import numpy as np
from bokeh.application import Application
from bokeh.application.handlers.handler import Handler
from bokeh.layouts import column, row
from bokeh.models import BasicTicker, ColumnDataSource, Range1d
from bokeh.models.widgets import Div
from bokeh.palettes import Category10_10
from bokeh.plotting import figure
from tornado.ioloop import PeriodicCallback

from hil.watch.live import LiveState, LiveView
from hil.watch.panel import Panel, run_html
from hil.watch.tables import table

UPDATE_MS = 80  # 12.5 updates/s: at least 10 in every second, whatever the jitter
DEFAULT_WINDOW_S = 20.0
BUCKET_S = 0.04  # min/max decimation: at most 50 points/s per line reach the browser
CLOCK_SOURCE = "page-clock"
HOLD_CYCLES = 3  # a line without a new point holds its last value this many cycles, then breaks
STATUS_EVERY = 5  # the tables and the slow plots are redrawn every fifth update (2.5 Hz)
RAD_TO_DEG = 180.0 / math.pi


class Line(NamedTuple):
    series: str  # LiveView's series name, "MESSAGE.Signal"
    label: str
    scale: float = 1.0  # shown = value x scale (rad -> deg)
    color: int | None = None  # index into the palette (default: the line's place in its plot)
    dashed: bool = False


class Plot(NamedTuple):
    title: str
    unit: str
    lines: tuple[Line, ...]
    slow: bool = False  # redrawn with the tables (2.5 Hz), not at every update: slow signals


PLOTS = (
    Plot("Pitch", "deg", (
        Line("PLANT_TRUTH.Theta", "true (PLANT_TRUTH)", RAD_TO_DEG),
        Line("MASTER_TELEMETRY.ThetaHat", "ThetaHat (Kalman estimate)", RAD_TO_DEG),
        Line("MASTER_HMI.Pitch", "MASTER_HMI Pitch", dashed=True))),
    Plot("Yaw", "deg", (
        Line("PLANT_TRUTH.Yaw", "true (PLANT_TRUTH)", RAD_TO_DEG),
        Line("MASTER_YAW_TELEMETRY.Yaw", "odometry (master)", RAD_TO_DEG),
        Line("MASTER_YAW_TELEMETRY.YawRef", "reference (handlebar)", RAD_TO_DEG, dashed=True))),
    Plot("Wheel torque", "N·m", (  # measured dashed, in its side's colour
        Line("MASTER_TORQUE_CMD_L.TorqueCmd", "L commanded"),
        Line("MASTER_TORQUE_CMD_R.TorqueCmd", "R commanded"),
        Line("MOTOR_L_STATUS.TorqueApplied", "L measured", color=0, dashed=True),
        Line("MOTOR_R_STATUS.TorqueApplied", "R measured", color=1, dashed=True))),
    Plot("Wheel speed", "rad/s", (Line("MOTOR_L_STATUS.WheelSpeed", "L"),
                                  Line("MOTOR_R_STATUS.WheelSpeed", "R"))),
    Plot("Speed", "m/s", (Line("MASTER_HMI.Speed", "MASTER_HMI Speed"),), slow=True),
    Plot("g1_hat", "kg·m²", (Line("MASTER_TELEMETRY.G1Hat", "G1Hat"),), slow=True),
    Plot("tau_hat", "rad/s²", (Line("MASTER_TELEMETRY.TauHat", "TauHat"),), slow=True),
)


class _Bucket:
    """A series' points in one bucket: its lowest and its highest, in time order."""

    __slots__ = ("low", "high")

    def __init__(self, t: float, v: float):
        self.low = self.high = (t, v)

    def add(self, t: float, v: float) -> None:
        if v < self.low[1]:
            self.low = (t, v)
        elif v > self.high[1]:
            self.high = (t, v)

    def pair(self) -> tuple[float, float]:
        first, last = sorted((self.low, self.high))
        return first[1], last[1]


class Grid:
    """Every series on one time grid, the rows kept for all sessions: one ColumnDataSource, so
    that an update is one stream and one websocket message, not one per line (with fifteen
    lines the server spent a third of a core on Bokeh's per-stream machinery, the browser as
    much again on the messages).

    Time is cut into buckets of ``bucket_s`` (40 ms); each bucket becomes two rows, at a quarter
    and three quarters of it. A series with points in the bucket gives its lowest and its
    highest, in time order (min/max decimation: a 500 Hz line keeps its spikes at 50 points/s);
    one without holds its last value for ``HOLD_CYCLES`` of its message's cycle (a 10 Hz
    message draws a step), then NaN: the line breaks where its frames stopped. A bucket is
    complete once a frame newer than it has come. Only the server's IOLoop thread uses it."""

    def __init__(self, live: LiveView, max_rows: int, bucket_s: float = BUCKET_S):
        self.live = live
        self.series = live.series
        self.bucket_s = bucket_s
        self.max_rows = max_rows
        self._hold_s = {name: HOLD_CYCLES * max(live.series_cycle_s[name] or 0.0, bucket_s)
                        for name in self.series}
        self._pending: dict[str, dict[int, _Bucket]] = {name: {} for name in self.series}
        self._last: dict[str, tuple[float, float] | None] = dict.fromkeys(self.series)
        self._next: int | None = None  # the first bucket not yet made rows
        self.t: deque[float] = deque(maxlen=max_rows)
        self.columns: dict[str, deque[float]] = {name: deque(maxlen=max_rows)
                                                 for name in self.series}
        self.total = 0  # rows ever made

    def update(self) -> LiveState:
        """Take what LiveView has new, make the complete buckets rows; returns the snapshot."""
        state = self.live.snapshot()  # first: every point up to its t is in take_new below
        for name, (ts, vs) in self.live.take_new().items():
            pending = self._pending[name]
            for t, v in zip(ts, vs):
                bucket = math.floor(t / self.bucket_s)
                if self._next is None:
                    self._next = bucket
                if bucket < self._next:  # a straggler for rows already made: not redrawn
                    continue
                if (b := pending.get(bucket)) is None:
                    pending[bucket] = _Bucket(t, v)
                else:
                    b.add(t, v)
        if state.t_s is not None and self._next is not None:
            for bucket in range(self._next, math.floor(state.t_s / self.bucket_s)):
                self._make_rows(bucket)
            self._next = max(self._next, math.floor(state.t_s / self.bucket_s))
        return state

    def _make_rows(self, bucket: int) -> None:
        t_a, t_b = (bucket + 0.25) * self.bucket_s, (bucket + 0.75) * self.bucket_s
        self.t.extend((t_a, t_b))
        for name in self.series:
            b = self._pending[name].pop(bucket, None)
            if b is not None:
                a, z = b.pair()
                self._last[name] = (max(b.low[0], b.high[0]), z)
            elif (last := self._last[name]) is not None and t_b - last[0] <= self._hold_s[name]:
                a = z = last[1]
            else:
                a = z = math.nan
            self.columns[name].extend((a, z))
        self.total += 2

    def since(self, seen: int) -> tuple[np.ndarray, dict[str, np.ndarray], int]:
        """The rows after the first ``seen`` ever made (as many as are kept): t, the columns,
        and how many rows were ever made (the caller's next ``seen``)."""
        n = min(self.total - seen, len(self.t))
        if n <= 0:
            return np.empty(0), {}, self.total

        def newest(rows: deque) -> np.ndarray:
            # From the newest end: the few new rows of thousands kept, without a walk over all.
            return np.fromiter(islice(reversed(rows), n), float, n)[::-1]

        return newest(self.t), {name: newest(col) for name, col in self.columns.items()}, self.total


class _Panel:
    """The plots redrawn at one pace: their ColumnDataSource (a column per line beside t) and
    their x range, both set from the grid."""

    def __init__(self, plots, grid: Grid, window_s: float):
        self.lines = [line for plot in plots for line in plot.lines if line.series in grid.columns]
        self.column_of = {line: f"y{i}" for i, line in enumerate(self.lines)}
        self.source = ColumnDataSource(data={"t": np.empty(0),
                                             **{c: np.empty(0) for c in self.column_of.values()}})
        # Set here, once per redraw: a DataRange1d following the data would be recomputed, and
        # every plot repainted, at each change of the data.
        self.x_range = Range1d(start=0.0, end=window_s)
        self.window_s = window_s
        self.seen = 0  # rows of the grid streamed

    def redraw(self, grid: Grid, t_s: float | None) -> None:
        t, columns, self.seen = grid.since(self.seen)
        if len(t):  # numpy arrays go to the browser as binary buffers, not JSON lists
            self.source.stream({"t": t, **{c: columns[line.series] * line.scale
                                           for line, c in self.column_of.items()}},
                               rollover=grid.max_rows)
        end = self.x_range.end  # numbers here (Bokeh's type allows datetimes too)
        if t_s is not None and isinstance(end, (int, float)) and t_s > end:
            self.x_range.update(start=t_s - self.window_s, end=t_s)

    def figures(self, plots, x_axis_on: int) -> list:
        """One cell per plot: its HTML legend over its figure; the x axis under the last
        ``x_axis_on`` plots only (it is the same for all)."""
        cells = []
        for n, plot in enumerate(plots):
            # No Legend and few axes on the canvas: BokehJS lays both out again at every paint,
            # twelve times a second, and they cost more than the lines.
            fig = figure(x_range=self.x_range, height=200, sizing_mode="stretch_width",
                         tools="pan,xwheel_zoom,box_zoom,reset,save", toolbar_location="right",
                         min_border_left=60)
            legend = []
            for i, line in enumerate(plot.lines):
                if line not in self.column_of:  # a signal this DBC does not carry
                    continue
                color = Category10_10[i if line.color is None else line.color]
                fig.line("t", self.column_of[line], source=self.source, line_width=1.5,
                         color=color, line_dash="dashed" if line.dashed else "solid")
                legend.append(_swatch(color, line.dashed, line.label))
            if n >= len(plots) - x_axis_on:
                fig.xaxis.axis_label = "t (s)"
            else:
                fig.xaxis.visible = False
            fig.yaxis.ticker = BasicTicker(desired_num_ticks=4)
            heading = Div(text=f"<b>{html.escape(plot.title)}</b> ({html.escape(plot.unit)}) "
                               + " ".join(legend), sizing_mode="stretch_width")
            cells.append(column(heading, fig, sizing_mode="stretch_width"))
        return cells


class Page:
    """One browser tab's document: the plots, the tables, and ``update``, which the server's one
    job (``Dashboard.tick``) schedules with every advance of the shared grid."""

    def __init__(self, doc, grid: Grid, title: str, window_s: float = DEFAULT_WINDOW_S,
                 faults=None, control=None):
        self.doc = doc
        self.grid = grid
        self.faults = faults
        self.control = control
        fast_plots = [plot for plot in PLOTS if not plot.slow]
        slow_plots = [plot for plot in PLOTS if plot.slow]
        self.fast, self.slow = _Panel(fast_plots, grid, window_s), _Panel(slow_plots, grid, window_s)
        fast_cells = self.fast.figures(fast_plots, x_axis_on=2)
        slow_cells = self.slow.figures(slow_plots, x_axis_on=len(slow_plots))
        self.status = Div(text=self.status_text(grid.live.snapshot()), sizing_mode="stretch_width")
        header = Div(text=f"<h2>escooter-sil watch</h2><p>{html.escape(title)}</p>")
        rows = [row(fast_cells[i:i + 2], sizing_mode="stretch_width")
                for i in range(0, len(fast_cells), 2)]
        panel = [Panel(doc, control).layout] if control is not None else []
        doc.add_root(column(header, *panel, *rows, row(slow_cells, sizing_mode="stretch_width"),
                            self.status, sizing_mode="stretch_width"))
        doc.title = f"escooter-sil watch: {title}"
        # The newest frame's t at each update, last in it: the browser can tell when an update
        # has landed and how far behind the bus it is (the benchmark reads it). Drawn by nothing.
        self.clock = ColumnDataSource(data={"t": np.empty(0)}, name=CLOCK_SOURCE)
        doc.add_root(self.clock)
        self.updates = 0

    def status_text(self, state: LiveState) -> str:
        text = (status_html(state, self.grid.live) if self.faults is None else
                status_html(state, self.grid.live, self.faults.rows(state.t_s), self.faults.heading))
        return text + (run_html(self.control) if self.control is not None else "")

    def update(self, state: LiveState) -> None:
        """Stream the grid's rows this page has not shown; ``state``: the grid's advance's."""
        self.fast.redraw(self.grid, state.t_s)
        self.updates += 1
        if self.updates % STATUS_EVERY == 0:  # the slow plots and the tables: 2.5 Hz
            self.slow.redraw(self.grid, state.t_s)
            text = self.status_text(state)
            if text != self.status.text:
                self.status.text = text
        if state.t_s is not None:
            self.clock.stream({"t": np.array([state.t_s])}, rollover=1)


class Dashboard(Handler):
    """The application's one handler: a ``Page`` per browser tab (``modify_document``), and the
    server's one periodic job (``tick``, every ``UPDATE_MS`` from the server's start) that
    advances the grid and has every open page redraw from it. However many tabs are open, the
    grid moves once per update and they all stream the same rows.

    A page redraws in a callback of its own document, which Bokeh runs under that document's
    lock; one whose redraw has not run yet (a busy host) is given no second one, and takes the
    newest state when it runs: redraws never pile up behind a slow page."""

    def __init__(self, grid: Grid, title: str, window_s: float = DEFAULT_WINDOW_S, faults=None,
                 control=None):
        super().__init__()
        self.grid = grid
        self.title = title
        self.window_s = window_s
        self.faults = faults
        self.control = control
        self.pages: list[Page] = []  # those of the sessions not destroyed yet
        self.state = grid.live.snapshot()  # the newest advance's
        self._due: set[Page] = set()  # pages whose redraw is scheduled and has not run
        self._job: PeriodicCallback | None = None

    def modify_document(self, doc) -> None:
        page = Page(doc, self.grid, self.title, self.window_s, self.faults, self.control)
        self.pages.append(page)
        doc.on_session_destroyed(lambda _session_context: self._forget(page))

    def _forget(self, page: Page) -> None:
        self.pages.remove(page)
        self._due.discard(page)

    def on_server_loaded(self, server_context) -> None:
        # Called in the server's IOLoop (BokehTornado.start schedules it there).
        self._job = PeriodicCallback(self.tick, UPDATE_MS)
        self._job.start()

    def on_server_unloaded(self, server_context) -> None:
        if self._job is not None:
            self._job.stop()

    def tick(self) -> None:
        self.state = self.grid.update()
        for page in self.pages:
            if page not in self._due:
                self._due.add(page)
                page.doc.add_next_tick_callback(partial(self._redraw, page))

    def _redraw(self, page: Page) -> None:
        self._due.discard(page)
        page.update(self.state)


def _swatch(color: str, dashed: bool, label: str) -> str:
    """A legend entry in HTML: a short line in the line's colour and style, then its label."""
    style = "dashed" if dashed else "solid"
    return (f"<span style='white-space:nowrap;margin-left:1em'><span style='display:inline-block;"
            f"width:2em;vertical-align:middle;border-top:2px {style} {color}'></span> "
            f"{html.escape(label)}</span>")


def make_application(live: LiveView, title: str, window_s: float = DEFAULT_WINDOW_S,
                     faults=None, control=None) -> Application:
    """``faults``: where the fault rules' counts come from (``hil.watch.faults``), or None;
    ``control``: the run the panel drives (``hil.drive.control.RunControl``), or None: no
    panel (a recorded log)."""
    # What the browser keeps: the window's rows, and a quarter more.
    grid = Grid(live, math.ceil(1.25 * window_s * 2 / BUCKET_S))
    return Application(Dashboard(grid, title, window_s, faults, control))


# -- the tables --------------------------------------------------------------------------------
def rejections(state: LiveState, label: str) -> str:
    kinds = state.rejected.get(label, {})
    if kinds:
        return ", ".join(f"{kind} {n}" for kind, n in sorted(kinds.items()))
    return "unknown ID" if label in state.unknown_ids else "-"


def status_html(state: LiveState, live: LiveView, fault_rows=(),
                faults_heading: str = "Fault rules") -> str:
    """Boards, faults, EMERGENCY, then frames, load and rejections per message, then the fault
    rules (``hil.watch.faults.FaultRow``) when the run has any."""
    t = "-" if state.t_s is None else (f"{state.t_s:.2f} s (t = 0: the first frame, timestamp "
                                       f"{state.t0:.6f})")
    boards = [(name, b.state, f"{b.heard_s:.2f}") for name, b in sorted(state.boards.items())]
    warnings = "-" if state.master_warnings is None else f"0x{state.master_warnings:02X}"
    faults = [("master FaultCode", state.master_fault or "-"),
              ("master Warnings", warnings),
              ("EMERGENCY frames", state.emergencies),
              ("EMERGENCY last FaultCode", state.emergency_fault or "-"),
              ("error frames", state.error_frames),
              ("bus load, last second", f"{100 * state.bus_load:.1f} %")]
    known = [name for name in live.message_names if name in state.frames]
    labels = known + sorted(set(state.frames) - set(known))  # then IDs the DBC does not know
    messages = [(label, state.frames[label], f"{100 * state.load.get(label, 0.0):.2f} %",
                 rejections(state, label)) for label in labels]
    return (f"<p>bus time t = {t}</p>"
            "<div style='display:flex;gap:3em;flex-wrap:wrap'>"
            f"<div><h3>Boards</h3>{table(('board', 'state', 'last heard (t, s)'), boards)}</div>"
            f"<div><h3>Faults</h3>{table(('', ''), faults)}</div>"
            f"<div><h3>Messages</h3>"
            f"{table(('message', 'frames', 'load', 'rejected'), messages)}</div>"
            f"{_rules_table(fault_rows, faults_heading)}</div>")


def _rules_table(rows, heading: str) -> str:
    if not rows:
        return ""
    shown = [(r.rule, r.fault, r.injected, "-" if r.seen_at_s is None else f"{r.seen_at_s:.2f}")
             for r in rows]
    return (f"<div><h3>{html.escape(heading)}</h3>"
            f"{table(('rule', 'fault', 'injected', 'first seen (t, s)'), shown)}</div>")
