"""The dashboard's Bokeh server on 127.0.0.1, and what feeds its LiveView: a bus or a log.

The server is Bokeh's own machinery (``BaseServer`` around a ``BokehTornado`` application and
a tornado ``HTTPServer``), assembled here rather than through ``bokeh.server.server.Server``
because of the websocket origins: ``Server`` fixes its allow-list in its constructor, before a
port 0 has become a real port, and without one it allows only ``localhost:PORT``, so the page
at ``http://127.0.0.1:PORT/`` would load but its websocket be refused (403) and no plot ever
move. Binding first (``bokeh.server.util.bind_sockets``, what ``Server`` itself calls) gives
the port, then the allow-list is exactly ``127.0.0.1:PORT`` and ``localhost:PORT``.

Only the one who started the server may use it, as with Jupyter's token: the page has controls
(a run's page drives the run), and 127.0.0.1 alone does not keep out another user of this
machine or a web page that a browser on it opens. So each server has a token of its own
(``secrets.token_urlsafe``), printed in its URL (``http://127.0.0.1:PORT/?token=TOKEN``). A
request for the page (or ``/autoload.js``, ``/metadata``) without that ``token`` argument gets
403 and creates no session. The page's websocket carries no URL argument: it carries the session
token (a JWT) that the page was served with, in its ``Sec-WebSocket-Protocol`` header, and the
server signs its sessions with a secret of its own (``sign_sessions``), so a websocket whose
session token this server did not sign, i.e. that no page served with the token opened, gets
403 before the upgrade; the origin allow-list above still applies too. Both checks are one
Bokeh auth provider (``TokenAuth``): its ``get_user_async`` runs in every Bokeh handler's
``prepare``, before the page, a session or a websocket upgrade, and refuses with 403 rather
than redirect to a login page. Bokeh's static files (its JavaScript, no data) stay open.

The IOLoop runs in the calling thread (``asyncio.run``: tornado's IOLoop is asyncio's loop).
Frames come from another thread: ``BusFeed`` (the bus in an ``EdgeBus``, drained by the
orchestrator's ``BatchingNotifier``) or ``LogFeed`` (a recorded log, paced by
``can.MessageSync``). ``serve`` returns on a signal (``hil.signals.StopSignals``: its flag is
looked at every ``POLL_S``), after ``duration_s``, or raises what stopped the feed.
"""

from __future__ import annotations

import asyncio
import hmac
import secrets
import sys
import threading
import time
from collections.abc import Iterable
from typing import NamedTuple, NoReturn
from urllib.parse import quote

import can
from bokeh.server.auth_provider import AuthProvider
from bokeh.server.server import BaseServer
from bokeh.server.tornado import BokehTornado
from bokeh.server.util import bind_sockets
from bokeh.server.views.ws import WSHandler
from bokeh.util.token import check_token_signature
from tornado.httpserver import HTTPServer
from tornado.ioloop import IOLoop
from tornado.web import HTTPError, RequestHandler

from hil.errors import EscooterError
from hil.running.realtime.tap import BatchingNotifier
from hil.transport.edge import EdgeBus
from hil.transport.spec import BusSpec, open_bus

ADDRESS = "127.0.0.1"  # never another: the page is for this machine only
POLL_S = 0.1  # how often the loop looks at the stop flag, the duration and the feed
# A log's silences longer than this are shortened to it (can.MessageSync's skip), so that a
# stop never waits long on a sleeping feed.
MAX_GAP_S = 1.0
CLOSE_TIMEOUT_S = 2.0
# run --watch: the page lingers this long after the run so that the periodic updates
# show the run's last frames and final states (the tables every 400 ms) before the server goes.
FINAL_UPDATE_S = 0.5


class Paced(NamedTuple):
    """A logged frame with the time MessageSync paces it by (its timestamp / speed)."""

    timestamp: float
    message: can.Message


class LogFeed:
    """Replays recorded frames into ``listener`` from a thread: at the recorded pace times
    ``speed``, or as fast as possible with ``speed`` 0. The frames keep their own timestamps."""

    def __init__(self, frames: Iterable[can.Message], listener: can.Listener, speed: float = 1.0):
        self.frames = frames
        self.listener = listener
        self.speed = speed
        self.fed = 0
        self.error: BaseException | None = None  # what ended the replay early (a garbled log)
        self.finished = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="log-feed", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        speed = self.speed
        paced = (Paced(m.timestamp / speed if speed else 0.0, m) for m in self.frames)
        try:
            # MessageSync reads only an item's timestamp (python-can types items as Messages).
            synced: Iterable[Paced] = can.MessageSync(  # type: ignore[assignment]
                paced, timestamps=speed > 0, gap=0.0, skip=MAX_GAP_S)  # type: ignore[arg-type]
            for item in synced:
                if self._stop.is_set():
                    break
                self.listener.on_message_received(item.message)
                self.fed += 1
        except Exception as exc:  # LogReadError, or a bug: reported by serve, not lost in a thread
            self.error = exc
        finally:
            self.finished.set()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()


class BusFeed:
    """Every frame on a live bus into ``listener``. The bus opens at construction (a bus that
    cannot be opened is refused before anything is served); frames flow from ``start``."""

    error = None  # a transport failure ends the notifier's thread; the view then stands still

    def __init__(self, spec: BusSpec, listener: can.Listener):
        self.spec = spec
        self.listener = listener
        # No known_ids: a frame the DBC does not know reaches the view, which counts it.
        self.bus = EdgeBus(open_bus(spec))
        self.notifier: BatchingNotifier | None = None
        self.finished = threading.Event()  # a bus never finishes

    def start(self) -> None:
        self.notifier = BatchingNotifier(self.bus, [self.listener])

    def stop(self) -> None:
        if self.notifier is not None:
            self.notifier.stop()
        self.bus.shutdown()


class TokenAuth(AuthProvider):
    """Bokeh's auth hook as a token check (see the module's docstring): a websocket must bring a
    session token signed with ``secret_key``, any other Bokeh request the ``token`` argument.
    Anything else is refused with 403 in the handler's ``prepare``, before its work begins."""

    USER = "owner"  # who passes: the one who started the server

    def __init__(self, token: str, secret_key: bytes):
        self.token = token.encode()
        self.secret_key = secret_key
        super().__init__()

    @property
    def get_user_async(self):
        return self._user

    @property
    def get_login_url(self):  # required beside a user hook; never reached: _user never says None
        return self._refuse

    async def _user(self, handler: RequestHandler) -> str:
        if isinstance(handler, WSHandler):
            allowed = self._signed_session(handler.request.headers.get("Sec-WebSocket-Protocol"))
        else:
            given = handler.get_argument("token", "")
            allowed = hmac.compare_digest(given.encode(), self.token)
        if not allowed:
            self._refuse(handler)
        return self.USER

    def _signed_session(self, subprotocols: str | None) -> bool:
        """The header BokehJS sends, ``bokeh, <session token>``, with a token this server
        signed."""
        parts = [part.strip() for part in (subprotocols or "").split(",")]
        if len(parts) != 2 or parts[0] != "bokeh":
            return False
        try:
            return check_token_signature(parts[1], secret_key=self.secret_key, signed=True)
        except Exception:  # not a token at all (bad base64, JSON, non-ASCII)
            return False

    @staticmethod
    def _refuse(handler: RequestHandler) -> NoReturn:
        raise HTTPError(403, reason="no valid token: open the URL the server printed")


class DashboardServer:
    """A Bokeh server for ``application`` at / on 127.0.0.1:``port`` (0: a free port; ``port``
    is then the real one), only for whoever has ``token`` (None: a new random one); ``url``
    carries it. Construct it inside the running event loop."""

    def __init__(self, application, port: int, token: str | None = None):
        self.token = secrets.token_urlsafe(16) if token is None else token
        if not self.token:  # an empty one would let in a bare ?token=
            raise ValueError("the dashboard's token must not be empty")
        try:
            sockets, self.port = bind_sockets(ADDRESS, port)
        except OSError as exc:
            raise EscooterError(f"--port {port}: cannot listen on {ADDRESS}:{port} "
                                f"({exc.strerror or exc}); --port 0 picks a free one") from None
        root = f"http://{ADDRESS}:{self.port}/"
        self.url = f"{root}?token={quote(self.token, safe='')}"
        origins = [f"{ADDRESS}:{self.port}", f"localhost:{self.port}"]
        secret_key = secrets.token_bytes(32)  # this server's: its session tokens, no other's
        self.tornado_app = BokehTornado({"/": application}, extra_websocket_origins=origins,
                                        absolute_url=root, secret_key=secret_key,
                                        sign_sessions=True, generate_session_ids=True,
                                        auth_provider=TokenAuth(self.token, secret_key))
        self.http_server = HTTPServer(self.tornado_app)
        self.http_server.add_sockets(sockets)
        self.server = BaseServer(IOLoop.current(), self.tornado_app, self.http_server)
        self.server.start()

    async def stop(self) -> None:
        self.server.stop()  # its periodic jobs, then the HTTP server stops accepting
        try:  # what the pages still have open; a connection that will not close cannot hold us
            await asyncio.wait_for(self.http_server.close_all_connections(), CLOSE_TIMEOUT_S)
        except asyncio.TimeoutError:
            pass


class ServedBeside:
    """The page served from a thread of its own while someone else feeds its LiveView (`run
    --watch`: the run's tap is one of its listeners). ``start`` returns once the URL is known
    (``url``, with the server's token); ``stop`` ends it."""

    def __init__(self, application, port: int = 0, token: str | None = None):
        self.application = application
        self.port = port
        self.token = token
        self.server: DashboardServer | None = None  # once started
        self.url: str | None = None
        self._error: BaseException | None = None
        self._ready = threading.Event()
        self._done = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._serve()), name="watch",
                                        daemon=True)

    def start(self) -> str:
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            raise self._error
        assert self.url is not None  # set before ready, when there is no error
        return self.url

    async def _serve(self) -> None:
        try:
            server = DashboardServer(self.application, self.port, self.token)
        except BaseException as exc:  # raised in the caller's thread by start
            self._error = exc
            self._ready.set()
            return
        self.server, self.url, self.token = server, server.url, server.token
        self._ready.set()
        try:
            while not self._done.is_set():
                await asyncio.sleep(POLL_S)
            await asyncio.sleep(FINAL_UPDATE_S)
        finally:
            await server.stop()

    def stop(self) -> None:
        self._done.set()
        self._thread.join(FINAL_UPDATE_S + CLOSE_TIMEOUT_S + 1.0)


def serve(application, feed, port: int, duration_s: float | None, stop, stream=sys.stderr,
          done_line=None, token: str | None = None) -> None:
    """Serve the page, feed it, print the URL (with the token) on ``stream`` once serving;
    return on a stop signal (``stop.stopped``) or after ``duration_s``; raise what broke the
    feed. ``done_line(feed)``, when the feed finishes (a log's end), is a line to print."""
    asyncio.run(_serve(application, feed, port, duration_s, stop, stream, done_line, token))


async def _serve(application, feed, port, duration_s, stop, stream, done_line, token) -> None:
    try:
        server = DashboardServer(application, port, token)
    except BaseException:
        feed.stop()
        raise
    try:
        print(server.url, file=stream, flush=True)
        feed.start()
        deadline = None if duration_s is None else time.monotonic() + duration_s
        said_done = False
        while not stop.stopped and feed.error is None:
            if deadline is not None and time.monotonic() >= deadline:
                break
            if feed.finished.is_set() and not said_done and done_line is not None:
                said_done = True
                if feed.error is None:
                    print(done_line(feed), file=stream, flush=True)
            await asyncio.sleep(POLL_S)
    finally:
        feed.stop()
        await server.stop()
    if feed.error is not None:
        raise feed.error
