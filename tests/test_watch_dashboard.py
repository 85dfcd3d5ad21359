"""The watch page's one periodic job: however many tabs are open, the grid advances once per
update and every tab streams the same rows (hil.watch.page.Dashboard)."""

from __future__ import annotations

import asyncio
import math

import pytest

pytest.importorskip("bokeh")

import numpy as np  # noqa: E402
from bokeh.application import Application  # noqa: E402
from tornado.httpclient import AsyncHTTPClient  # noqa: E402

import can_dbc  # noqa: E402
from firmware.hal.can_port import CanPort  # noqa: E402
from hil.watch.live import LiveView  # noqa: E402
from hil.watch.page import BUCKET_S, UPDATE_MS, Dashboard, Grid  # noqa: E402
from hil.watch.server import DashboardServer  # noqa: E402

DB = can_dbc.default_database()
TELEMETRY = "MASTER_TELEMETRY"
THETA = f"{TELEMETRY}.ThetaHat"


class CountingView(LiveView):
    """A LiveView that counts how often its new points are taken: each take is one advance of
    the grid."""

    takes = 0

    def take_new(self):
        self.takes += 1
        return super().take_new()


class Master:
    """MASTER_TELEMETRY frames as the master sends them (Counter and CRC), one per millisecond."""

    def __init__(self, view: LiveView):
        self.view = view
        self.port = CanPort(DB, "MASTER")
        self.signals = [s.name for s in DB.get_message_by_name(TELEMETRY).signals
                        if s.name not in ("Counter", "CRC")]
        self.t = 0.0

    def send(self, seconds: float) -> None:
        for _ in range(round(seconds / 1e-3)):
            values = dict.fromkeys(self.signals, 0.0)
            values["ThetaHat"] = 0.01 * np.sin(self.t)
            self.view.on_message_received(self.port.encode(TELEMETRY, values, 100.0 + self.t))
            self.t += 1e-3


def run_next_tick_callbacks(doc) -> int:
    """What the server's IOLoop does for a session: run the callbacks a tick scheduled."""
    pending = list(doc.session_callbacks)
    for callback in pending:
        doc.remove_next_tick_callback(callback)
        callback.callback()
    return len(pending)


def test_two_tabs_stream_the_same_rows_of_one_advance_per_tick():
    view = CountingView(DB)
    grid = Grid(view, max_rows=10_000)
    dashboard = Dashboard(grid, "test")
    app = Application(dashboard)
    first, second = app.create_document(), app.create_document()
    assert [page.doc for page in dashboard.pages] == [first, second]
    assert first.session_callbacks == second.session_callbacks == []  # no job of their own
    master = Master(view)
    for tick in range(1, 4):
        master.send(0.2)
        before = grid.total
        dashboard.tick()
        assert view.takes == tick  # one advance, not one per tab
        assert grid.total - before == 2 * round(0.2 / BUCKET_S) - 2 * (tick == 1)
        assert run_next_tick_callbacks(first) == run_next_tick_callbacks(second) == 1
        assert view.takes == tick  # the pages only read the grid
        for page in dashboard.pages:
            data = page.fast.source.data
            theta = data[page.fast.column_of[next(line for line in page.fast.lines
                                                     if line.series == THETA)]]
            assert list(data["t"]) == list(grid.t)  # every row made, once
            assert np.allclose(theta, np.degrees(list(grid.columns[THETA])), equal_nan=True)
    assert (list(dashboard.pages[0].fast.source.data["t"])
            == list(dashboard.pages[1].fast.source.data["t"]))

    # A busy host: two ticks before the pages' redraws run give each page one redraw, which
    # shows the newest state; redraws never pile up.
    for _ in range(2):
        master.send(0.1)
        dashboard.tick()
    assert len(first.session_callbacks) == len(second.session_callbacks) == 1
    assert run_next_tick_callbacks(first) == run_next_tick_callbacks(second) == 1
    newest = view.snapshot().t_s
    for page in dashboard.pages:
        assert list(page.fast.source.data["t"]) == list(grid.t)
        assert page.clock.data["t"].tolist() == [newest]

    # A tab whose session is gone gets no more updates; the other still does.
    for callback in list(second.session_destroyed_callbacks):
        callback(None)
    assert [page.doc for page in dashboard.pages] == [first]
    master.send(0.1)
    dashboard.tick()
    assert run_next_tick_callbacks(second) == 0 and run_next_tick_callbacks(first) == 1
    assert view.takes == 6


def test_the_server_advances_the_grid_by_itself_from_its_start_to_its_stop():
    """A real server with two sessions (two page loads): its job ticks every UPDATE_MS and both
    pages show the grid's rows; once it stops, the grid stands still."""
    view = CountingView(DB)
    grid = Grid(view, max_rows=10_000)
    dashboard = Dashboard(grid, "test")
    master = Master(view)

    async def serve() -> tuple[int, int, int]:
        server = DashboardServer(Application(dashboard), 0)
        try:
            client = AsyncHTTPClient()
            for _ in range(2):
                assert (await client.fetch(server.url)).code == 200
            assert len(dashboard.pages) == 2
            master.send(0.5)
            before = view.takes
            await asyncio.sleep(6 * UPDATE_MS / 1e3)
        finally:
            await server.stop()
        ticks = view.takes
        await asyncio.sleep(3 * UPDATE_MS / 1e3)
        return before, ticks, view.takes

    before, ticks, later = asyncio.run(serve())
    assert 1 <= ticks - before <= 7 and later == ticks  # at most one per UPDATE_MS
    # 500 frames, the newest at t = 0.499 s: every bucket before the newest's is complete
    assert grid.total == 2 * math.floor(0.499 / BUCKET_S)
    for page in dashboard.pages:
        assert list(page.fast.source.data["t"]) == list(grid.t)
