"""Who may connect: same-origin websockets only, loopback Host names on loopback, the token beyond it.

Raw clients (``websockets``, ``http.client``) against the real servers; ``test_browser.py`` checks
that a page from another local port cannot connect and that the token URL opens the page.
"""

from __future__ import annotations

import http.client
from urllib.parse import urlsplit

import pytest
import viser
from websockets.datastructures import Headers
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from endonav.web.guard import AccessGuard, is_loopback

SUBPROTOCOLS = [f"viser-v{viser.__version__}"]


def ws_open(url: str, origin: str | None = None, **kw) -> bytes:
    """Open viser's websocket and return its first frame (raises InvalidStatus if refused)."""
    with connect(url.replace("http://", "ws://"), origin=origin, subprotocols=SUBPROTOCOLS, open_timeout=10,
                 max_size=None, **kw) as ws:
        return ws.recv(timeout=10)


def refused_status(url: str, origin: str | None = None, **kw) -> int:
    with pytest.raises(InvalidStatus) as info:
        ws_open(url, origin, **kw)
    return info.value.response.status_code


def http_get(port: int, path: str = "/", **headers) -> http.client.HTTPResponse:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    conn.request("GET", path, headers=headers)
    response = conn.getresponse()
    response.body = response.read()
    conn.close()
    return response


# ------------------------------------------------------------------ policy alone
def test_loopback_hosts():
    assert all(is_loopback(h) for h in ("127.0.0.1", "localhost", "::1", "[::1]", "127.0.0.2"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "::", "", "192.168.1.5", "example.org"))
    assert AccessGuard("127.0.0.1").token is None and AccessGuard("0.0.0.0").token
    assert AccessGuard("0.0.0.0").token != AccessGuard("0.0.0.0").token  # one per run


def test_policy_on_loopback():
    guard = AccessGuard("127.0.0.1")
    ws = {"Upgrade": "websocket", "Host": "127.0.0.1:8080"}

    def refusal(path="/", **headers):
        return guard.refusal(path, Headers(**headers), 8080)

    assert refusal(**ws) is None  # a script: no Origin
    assert refusal(**ws, Origin="http://127.0.0.1:8080") is None
    assert refusal(Upgrade="websocket", Host="[::1]:8080", Origin="http://[::1]:8080") is None
    assert refusal(Upgrade="websocket", Host="localhost:8080", Origin="http://localhost:8080") is None
    for origin in ("http://evil.example", "http://127.0.0.1:9999", "http://localhost:8080", "null",
                   "file://", "http://127.0.0.1:8080/path"):
        assert refusal(**ws, Origin=origin).startswith("refused: a websocket from"), origin
    # DNS rebinding: the page and its websocket are same-origin with evil.example, its Host is not this machine
    assert refusal(Host="evil.example:8080").startswith("refused: Host 'evil.example:8080' is not this machine")
    assert refusal(Upgrade="websocket", Host="evil.example:8080", Origin="http://evil.example:8080") is not None
    assert refusal() is not None  # no Host at all


def test_policy_beyond_loopback():
    guard = AccessGuard("0.0.0.0", token="s3cret")
    host = {"Host": "viewer.lan:8080"}
    assert guard.url("http://viewer.lan:8080/") == "http://viewer.lan:8080/?token=s3cret"
    assert guard.refusal("/", Headers(**host), 8080).startswith("refused: this viewer needs its access token")
    assert guard.refusal("/?token=wrong", Headers(**host), 8080) is not None
    assert guard.refusal("/?token=s3cret", Headers(**host), 8080) is None
    assert guard.refusal("/", Headers(**host, Cookie="a=b; endonav-token-8080=s3cret"), 8080) is None
    assert guard.refusal("/", Headers(**host, Cookie="endonav-token-9090=s3cret"), 8080) is not None  # another port's
    ws = {**host, "Upgrade": "websocket", "Cookie": "endonav-token-8080=s3cret"}
    assert guard.refusal("/", Headers(**ws, Origin="http://viewer.lan:8080"), 8080) is None
    assert guard.refusal("/", Headers(**ws, Origin="http://evil.example"), 8080).startswith("refused: a websocket")


# ------------------------------------------------------------------ the viewer on loopback
def test_a_websocket_from_another_origin_is_refused(viewer):
    port = viewer.port
    assert refused_status(viewer.url, "http://evil.example") == 403
    assert refused_status(viewer.url, "http://127.0.0.1:1") == 403  # a page served from another local port
    assert refused_status(viewer.url, f"http://evil.example:{port}") == 403
    assert ws_open(viewer.url, f"http://127.0.0.1:{port}")  # the viewer's own page
    assert ws_open(viewer.url)  # a local script (no Origin)


def test_loopback_pages_refuse_foreign_host_names_and_cannot_be_framed(viewer):
    rebound = http_get(viewer.port, Host=f"evil.example:{viewer.port}")
    assert rebound.status == 403 and b"is not this machine" in rebound.body
    page = http_get(viewer.port)
    assert page.status == 200 and b"<html" in page.body
    assert page.getheader("X-Frame-Options") == "DENY"
    assert "frame-ancestors 'none'" in page.getheader("Content-Security-Policy")
    assert page.getheader("Set-Cookie") is None  # no token on loopback
    assert "token" not in viewer.url


# ------------------------------------------------------------------ the viewer beyond loopback
def test_beyond_loopback_the_token_is_required(remote_viewer):
    url, port = remote_viewer.url, remote_viewer.port
    token = remote_viewer.guard.token
    assert url == f"http://127.0.0.1:{port}/?token={token}"
    bare = f"http://127.0.0.1:{port}/"
    assert http_get(port).status == 403
    assert http_get(port, "/?token=nope").status == 403
    assert refused_status(bare) == 403
    assert refused_status(bare + "?token=nope") == 403
    assert refused_status(url, "http://evil.example") == 403  # the token does not excuse a foreign page

    page = http_get(port, urlsplit(url).path + "?" + urlsplit(url).query)
    assert page.status == 200 and b"<html" in page.body
    cookie = page.getheader("Set-Cookie")
    assert cookie.startswith(f"endonav-token-{port}={token};") and "HttpOnly" in cookie and "SameSite=Strict" in cookie
    assert ws_open(url, f"http://127.0.0.1:{port}")
    # the page's own websocket carries no query: the cookie lets it in
    assert ws_open(bare, f"http://127.0.0.1:{port}", additional_headers={"Cookie": cookie.split(";")[0]})
    assert http_get(port, "/", Cookie=cookie.split(";")[0]).status == 200
