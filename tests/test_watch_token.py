"""The watch page is only for the one who started it (hil.watch.server, as Jupyter's token):
the page needs the URL's token, the websocket a session token this server signed (one only a
page served with the token holds) and an allowed Origin; refusals are 403 and create no session;
the server listens on 127.0.0.1 alone."""

from __future__ import annotations

import asyncio
import re
import socket
import urllib.error
import urllib.request
from urllib.parse import urlsplit

import pytest

pytest.importorskip("bokeh")

from bokeh.util.token import generate_jwt_token, generate_session_id  # noqa: E402
from tornado.httpclient import HTTPClientError, HTTPRequest  # noqa: E402
from tornado.websocket import websocket_connect  # noqa: E402

import can_dbc  # noqa: E402
from hil.watch.live import LiveView  # noqa: E402
from hil.watch.page import make_application  # noqa: E402
from hil.watch.server import ServedBeside  # noqa: E402

DB = can_dbc.load()
SESSION_TOKEN = re.compile(r'"token":"([^"]+)"')  # the session token BokehJS opens /ws with


@pytest.fixture
def served():
    """A page served beside the test (as run --watch serves it), its Dashboard handler; the
    server is stopped whatever the test did."""
    application = make_application(LiveView(DB), "token test")
    page = ServedBeside(application)
    page.start()
    try:
        yield page, application.handlers[0]
    finally:
        page.stop()


def get(url: str) -> tuple[int, str]:
    """The status and body of a GET (an HTTP error's status too)."""
    try:
        with urllib.request.urlopen(url, timeout=10) as response:
            return response.status, response.read().decode()
    except urllib.error.HTTPError as exc:
        return exc.code, ""


def root(url: str) -> str:
    return url.split("?", 1)[0]


def websocket(port: int, origin: str, subprotocols: list[str] | None) -> str:
    """'open' or the HTTP status a websocket handshake at /ws gets."""

    async def attempt() -> str:
        request = HTTPRequest(f"ws://127.0.0.1:{port}/ws", headers={"Origin": origin},
                              request_timeout=10)
        try:
            conn = await websocket_connect(request, subprotocols=subprotocols)
        except HTTPClientError as exc:
            return str(exc.code)
        conn.close()
        return "open"

    return asyncio.run(attempt())


def test_the_url_carries_a_fresh_token_or_the_one_given():
    application = make_application(LiveView(DB), "token test")
    first, second = ServedBeside(application), ServedBeside(application, token="given-token")
    try:
        url = first.start()
        assert re.fullmatch(r"http://127\.0\.0\.1:\d+/\?token=[\w-]{22}", url), url
        assert url.endswith(f"?token={first.token}") and first.server.token == first.token
        assert second.start().endswith("/?token=given-token")
        assert first.token != "given-token"
    finally:
        first.stop()
        second.stop()
    with pytest.raises(ValueError, match="empty"):  # one that a bare ?token= would match
        ServedBeside(application, token="").start()


def test_the_page_needs_the_token_and_a_refusal_creates_no_session(served):
    page, handler = served
    url = page.url
    for wrong in (root(url), f"{root(url)}?token=", f"{url}x", f"{root(url)}?token={page.token[:-1]}",
                  f"{root(url)}?tok={page.token}", f"{root(url)}?token=%C3%A9",
                  f"{root(url)}autoload.js?bokeh-autoload-element=x&bokeh-absolute-url={root(url)}",
                  f"{root(url)}metadata"):
        assert get(wrong)[0] == 403, wrong
    assert len(handler.pages) == 0  # no session was made

    status, body = get(url)
    assert status == 200 and "<html" in body.lower() and "bokeh" in body.lower()
    assert len(handler.pages) == 1
    # Bokeh's static files (its JavaScript, no data) stay open: the page loads them as it is.
    script = re.search(r'src="/(static/js/bokeh\.min\.js[^"]*)"', body).group(1)
    assert get(root(url) + script)[0] == 200


def test_the_websocket_needs_a_session_token_this_server_signed_and_an_allowed_origin(served):
    page, handler = served
    port = page.server.port
    own = f"http://127.0.0.1:{port}"
    assert websocket(port, own, None) == "403"  # no session token
    assert websocket(port, own, ["bokeh"]) == "403"
    assert websocket(port, own, ["bokeh", "garbage"]) == "403"
    assert websocket(port, own, ["bokeh", "ab\u00e9.cd"]) == "403"
    # Bokeh's default, unsigned token (what any client can make) and one signed by another key.
    assert websocket(port, own, ["bokeh", generate_jwt_token(generate_session_id())]) == "403"
    other = b"k" * 32
    forged = generate_jwt_token(generate_session_id(secret_key=other, signed=True),
                                secret_key=other, signed=True)
    assert websocket(port, own, ["bokeh", forged]) == "403"
    # The URL's token is for the page: it does not open the websocket.
    assert websocket(port, own, ["bokeh", page.token]) == "403"
    assert len(handler.pages) == 0

    status, body = get(page.url)
    assert status == 200
    token = SESSION_TOKEN.search(body).group(1)
    assert websocket(port, own, ["bokeh", token]) == "open"
    assert websocket(port, f"http://localhost:{port}", ["bokeh", token]) == "open"
    # The origin allow-list still holds, even with a good session token.
    assert websocket(port, "http://example.com", ["bokeh", token]) == "403"
    assert websocket(port, f"http://127.0.0.1:{port + 1}", ["bokeh", token]) == "403"
    assert len(handler.pages) == 1  # the page's own session, no other


def other_address() -> str | None:
    """An address of this machine that is not loopback, if it has one (the route out: a UDP
    connect sends nothing)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect(("10.255.255.255", 1))
            address = probe.getsockname()[0]
        except OSError:
            return None
    return None if address.startswith("127.") or address == "0.0.0.0" else address


def test_the_server_listens_on_127_0_0_1_only(served):
    page, _ = served
    assert urlsplit(page.url).hostname == "127.0.0.1"
    bound = [sock.getsockname() for sock in page.server.http_server._sockets.values()]
    assert bound == [("127.0.0.1", page.server.port)]
    address = other_address()
    if address is not None:
        with pytest.raises(OSError):
            socket.create_connection((address, page.server.port), timeout=2).close()
