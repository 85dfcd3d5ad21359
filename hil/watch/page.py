"""The dashboard's Bokeh document: line plots of the signals and a table of states and counts.

Each browser tab is one Bokeh session with a document of its own, built by ``build_document``.
Every ``UPDATE_MS`` a session's periodic callback asks the shared ``Recent`` for the points it
has not streamed yet (``Recent`` first takes what is new from ``LiveView.take_new``), streams
them into one ColumnDataSource per line (``stream(..., rollover=...)``: the browser keeps the
last window only) and rewrites the table. The x axis is t in seconds; each plot's x range is
shared and follows the newest point, ``window_s`` wide.
"""

from __future__ import annotations

import html
import math
from collections import deque
from itertools import islice
from typing import NamedTuple

from bokeh.application import Application
from bokeh.application.handlers.function import FunctionHandler
from bokeh.layouts import column, gridplot
from bokeh.models import ColumnDataSource, DataRange1d, Div
from bokeh.palettes import Category10_10
from bokeh.plotting import figure

from hil.watch.live import LiveState, LiveView

UPDATE_MS = 100
DEFAULT_WINDOW_S = 20.0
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


PLOTS = (
    Plot("Pitch", "deg", (
        Line("MASTER_TELEMETRY.ThetaHat", "ThetaHat (Kalman estimate)", RAD_TO_DEG),
        Line("MASTER_HMI.Pitch", "MASTER_HMI Pitch"))),
    Plot("Wheel torque", "N·m", (  # measured dashed, in its side's colour
        Line("MASTER_TORQUE_CMD_L.TorqueCmd", "L commanded"),
        Line("MASTER_TORQUE_CMD_R.TorqueCmd", "R commanded"),
        Line("MOTOR_L_STATUS.TorqueApplied", "L measured", color=0, dashed=True),
        Line("MOTOR_R_STATUS.TorqueApplied", "R measured", color=1, dashed=True))),
    Plot("Speed", "m/s", (Line("MASTER_HMI.Speed", "MASTER_HMI Speed"),)),
    Plot("Wheel speed", "rad/s", (Line("MOTOR_L_STATUS.WheelSpeed", "L"),
                                  Line("MOTOR_R_STATUS.WheelSpeed", "R"))),
    Plot("g1_hat", "kg·m²", (Line("MASTER_TELEMETRY.G1Hat", "G1Hat"),)),
    Plot("tau_hat", "rad/s²", (Line("MASTER_TELEMETRY.TauHat", "TauHat"),)),
)


class Recent:
    """The last ``max_points`` points of every series, shared by all sessions: a tab opened late
    shows the last window at once, and two tabs do not split ``take_new``'s points between
    them. Only the server's IOLoop thread uses it (sessions' callbacks all run there)."""

    def __init__(self, live: LiveView, max_points: int):
        self.live = live
        self.max_points = max_points
        self._t = {name: deque(maxlen=max_points) for name in live.series}
        self._v = {name: deque(maxlen=max_points) for name in live.series}
        self._total = dict.fromkeys(live.series, 0)  # points ever added, per series

    def update(self) -> LiveState:
        """Take what LiveView has new; returns its snapshot of the rest."""
        for name, (ts, vs) in self.live.take_new().items():
            self._t[name].extend(ts)
            self._v[name].extend(vs)
            self._total[name] += len(ts)
        return self.live.snapshot()

    def since(self, name: str, seen: int) -> tuple[list[float], list[float], int]:
        """The points of ``name`` after the first ``seen`` ever added (as many as are kept),
        and how many were ever added: the caller's next ``seen``."""
        if name not in self._t:  # a series this DBC does not carry
            return [], [], 0
        kept_t, kept_v, total = self._t[name], self._v[name], self._total[name]
        n = min(total - seen, len(kept_t))
        # From the newest end: the few new points of a deque of thousands, without a full walk.
        return (list(islice(reversed(kept_t), n))[::-1], list(islice(reversed(kept_v), n))[::-1],
                total)


class LineStream(NamedTuple):
    line: Line
    source: ColumnDataSource


def build_document(doc, recent: Recent, title: str, window_s: float = DEFAULT_WINDOW_S) -> None:
    """Fill one session's document: the plots, the table, the periodic update."""
    x_range = DataRange1d(follow="end", follow_interval=window_s, range_padding=0.0)
    streams: list[LineStream] = []
    seen: list[int] = []  # per line, how many of its series' points this session has streamed
    figures = []
    for plot in PLOTS:
        fig = figure(title=f"{plot.title} ({plot.unit})", x_range=x_range, height=230,
                     sizing_mode="stretch_width", x_axis_label="t (s)", y_axis_label=plot.unit,
                     tools="pan,xwheel_zoom,box_zoom,reset,save")
        for i, line in enumerate(plot.lines):
            source = ColumnDataSource(data={"t": [], "y": []})
            fig.line("t", "y", source=source, legend_label=line.label, line_width=1.5,
                     color=Category10_10[i if line.color is None else line.color],
                     line_dash="dashed" if line.dashed else "solid")
            streams.append(LineStream(line, source))
            seen.append(0)
        fig.legend.location = "top_left"
        fig.legend.click_policy = "hide"
        figures.append(fig)
    status = Div(text=status_html(recent.live.snapshot(), recent.live), sizing_mode="stretch_width")
    header = Div(text=f"<h2>escooter-sil watch</h2><p>{html.escape(title)}</p>")
    doc.add_root(column(header, gridplot(figures, ncols=2, sizing_mode="stretch_width"), status,
                        sizing_mode="stretch_width"))
    doc.title = f"escooter-sil watch: {title}"

    def update() -> None:
        state = recent.update()
        for i, (line, source) in enumerate(streams):
            ts, vs, seen[i] = recent.since(line.series, seen[i])
            if ts:
                ys = vs if line.scale == 1.0 else [v * line.scale for v in vs]
                source.stream({"t": ts, "y": ys}, rollover=recent.max_points)
        text = status_html(state, recent.live)
        if text != status.text:
            status.text = text

    doc.add_periodic_callback(update, UPDATE_MS)


def make_application(live: LiveView, title: str, window_s: float = DEFAULT_WINDOW_S) -> Application:
    recent = Recent(live, live.max_points)
    return Application(FunctionHandler(lambda doc: build_document(doc, recent, title, window_s)))


# -- the table --------------------------------------------------------------------------------
def _table(head: tuple[str, ...], rows: list[tuple]) -> str:
    cells = "".join(f"<th style='text-align:left;padding:0 1em 0 0'>{html.escape(h)}</th>"
                    for h in head)
    body = "".join("<tr>" + "".join(f"<td style='padding:0 1em 0 0'>{html.escape(str(c))}</td>"
                                    for c in row) + "</tr>" for row in rows)
    return f"<table style='font-family:monospace'><tr>{cells}</tr>{body}</table>"


def rejections(state: LiveState, label: str) -> str:
    kinds = state.rejected.get(label, {})
    if kinds:
        return ", ".join(f"{kind} {n}" for kind, n in sorted(kinds.items()))
    return "unknown ID" if label in state.unknown_ids else "-"


def status_html(state: LiveState, live: LiveView) -> str:
    """Boards, faults, EMERGENCY, then frames, load and rejections per message."""
    t = "-" if state.t_s is None else f"{state.t_s:.2f} s"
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
            f"<div><h3>Boards</h3>{_table(('board', 'state', 'last heard (t, s)'), boards)}</div>"
            f"<div><h3>Faults</h3>{_table(('', ''), faults)}</div>"
            f"<div><h3>Messages</h3>"
            f"{_table(('message', 'frames', 'load', 'rejected'), messages)}</div></div>")
