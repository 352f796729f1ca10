"""Who may load the viewer and drive the robot through its websocket.

viser accepts every websocket that reaches its port, and any message on it
can type a command and press Submit and Execute.  Browsers let any page open
a websocket to any address (no CORS for websockets), so without a check a
page from another site, or from another port of this machine, could move the
scope.  :class:`AccessGuard` refuses, before the websocket handshake completes
(HTTP 403):

* a websocket whose ``Origin`` is not the viewer's own page (same scheme-less
  ``host:port`` as the request's ``Host``).  Browsers always send ``Origin``
  on websockets; clients without one are scripts, not pages a user visited;
* on loopback (the default), any request whose ``Host`` is not a loopback
  name or address: a DNS-rebinding page (``evil.example`` resolving to
  127.0.0.1) is same-origin with itself, but its ``Host`` gives it away;
* beyond loopback (``--host 0.0.0.0`` etc.), any request without the per-run
  random token, given as ``?token=...`` (the URL printed at start, as Jupyter
  does) or by the cookie the page gets when it is opened with it.

The check is installed into viser's server by :func:`start_viser`: viser
exposes no hook for it, so the websockets ``serve`` call that viser makes
while starting is wrapped to put the guard in front of viser's own
``process_request``.  This is the one place that touches viser's internals;
:func:`start_viser` fails loudly if the hook did not take.
"""

from __future__ import annotations

import hmac
import ipaddress
import logging
import secrets
import threading
from http import HTTPStatus
from urllib.parse import parse_qs, urlsplit

log = logging.getLogger(__name__)

#: names that always mean this machine
LOOPBACK_NAMES = ("localhost",)
#: headers added to every page and asset the viewer serves
PAGE_HEADERS = {
    # no framing by other sites: a framed viewer is same-origin, so clicks tricked into it would count
    "X-Frame-Options": "DENY",
    "Content-Security-Policy": "frame-ancestors 'none'",
    # the token is in the page URL: do not hand it to anything the page links to
    "Referrer-Policy": "no-referrer",
    "X-Content-Type-Options": "nosniff",
}


def is_loopback(host: str) -> bool:
    """Whether binding to ``host`` serves this machine only (``127.0.0.1``, ``::1``, ``localhost``)."""
    name = host.strip().strip("[]").lower()
    if name in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:  # a host name: it may resolve to anything
        return False


def _authority(value: str) -> tuple[str, int | None] | None:
    """``host[:port]`` (``[v6]:port`` too) → (lower-case host, port); ``None`` if malformed."""
    try:
        parts = urlsplit("//" + value.strip())
        port = parts.port
    except ValueError:
        return None
    if not parts.hostname or parts.username is not None or parts.path or parts.query:
        return None
    return parts.hostname.lower(), port


def _single(headers, name: str) -> str | None:
    """The one value of a header, ``None`` if absent; ``""`` if repeated (never valid here)."""
    values = headers.get_all(name)
    if not values:
        return None
    return values[0] if len(values) == 1 else ""


class AccessGuard:
    """The viewer's access policy for one server.

    Parameters
    ----------
    host : str
        The interface the server binds. Loopback needs no token; anything else gets one.
    token : str, optional
        The token to require beyond loopback (default: a fresh random one, 32 URL-safe characters).

    Attributes
    ----------
    loopback : bool
        The server is reachable from this machine only.
    token : str or None
        What a request beyond loopback must carry (``None`` on loopback).
    """

    def __init__(self, host: str, token: str | None = None):
        self.host = host
        self.loopback = is_loopback(host)
        self.token = None if self.loopback else (token or secrets.token_urlsafe(24))

    def url(self, base: str) -> str:
        """``base`` (``http://host:port/``) with the token appended when one is required."""
        return base if self.token is None else f"{base}?token={self.token}"

    def cookie_name(self, port: int) -> str:
        # cookies ignore ports: one name per port keeps two viewers on one machine apart
        return f"endonav-token-{port}"

    # ------------------------------------------------------------ policy
    def refusal(self, path: str, headers, port: int) -> str | None:
        """Why a request must be refused, or ``None`` to let it through.

        Parameters
        ----------
        path : str
            Request target with its query (``/?token=...``).
        headers : websockets.datastructures.Headers
            Request headers.
        port : int
            The port the request arrived on (names the token cookie).

        Returns
        -------
        str or None
            A one-line reason (sent as the body of the 403 response).
        """
        host = _single(headers, "Host")
        if self.loopback:
            authority = _authority(host or "")
            if authority is None or not is_loopback(authority[0]):
                return (f"refused: Host {host!r} is not this machine; the viewer serves "
                        f"http://127.0.0.1:{port}/ (loopback) only")
        if (_single(headers, "Upgrade") or "").lower() == "websocket":
            origin = _single(headers, "Origin")
            if origin is not None and not self._same_origin(origin, host):
                return (f"refused: a websocket from {origin!r}; only the viewer's own page "
                        f"(http://{host}) may connect")
        if self.token is not None and not self._has_token(path, headers, port):
            return ("refused: this viewer needs its access token; open the URL "
                    "'endonav serve' printed (http://host:port/?token=...)")
        return None

    @staticmethod
    def _same_origin(origin: str, host: str | None) -> bool:
        parts = urlsplit(origin.strip())
        return (parts.scheme in ("http", "https") and bool(host) and not parts.path
                and parts.netloc.lower() == host.strip().lower())

    def _has_token(self, path: str, headers, port: int) -> bool:
        offered = self._query_token(path) or self._cookie_token(headers, port)
        return offered is not None and hmac.compare_digest(offered.encode(), self.token.encode())

    @staticmethod
    def _query_token(path: str) -> str | None:
        values = parse_qs(urlsplit(path).query).get("token")
        return values[0] if values else None

    def _cookie_token(self, headers, port: int) -> str | None:
        name = self.cookie_name(port)
        for header in headers.get_all("Cookie"):
            for item in header.split(";"):
                key, _, value = item.strip().partition("=")
                if key == name:
                    return value
        return None

    # ------------------------------------------------------------ websockets hook
    def wrap(self, process_request):
        """Put the guard in front of a websockets ``process_request`` (viser's page server).

        Refused requests get HTTP 403 with the reason; pages and assets get
        :data:`PAGE_HEADERS`, and, when opened with a valid ``?token=``, the
        cookie that lets the page's websocket and assets in.
        """

        def guarded(connection, request):
            port = connection.local_address[1]
            reason = self.refusal(request.path, request.headers, port)
            if reason is not None:
                log.warning("%s (from %s, %s)", reason, connection.remote_address[0], request.path.split("?")[0])
                return connection.respond(HTTPStatus.FORBIDDEN, reason + "\n")
            response = process_request(connection, request)
            if response is not None:  # a page or asset (websockets upgrades return None)
                for key, value in PAGE_HEADERS.items():
                    response.headers[key] = value
                if self.token is not None and self._query_token(request.path) is not None:
                    response.headers["Set-Cookie"] = (f"{self.cookie_name(port)}={self.token}; Path=/; "
                                                      "HttpOnly; SameSite=Strict")
            return response

        return guarded


_START_LOCK = threading.Lock()


def start_viser(guard: AccessGuard, **kwargs):
    """Start a ``viser.ViserServer(**kwargs)`` with ``guard`` checking every request.

    viser starts its websockets server on its own thread inside the
    constructor and waits for it, so ``websockets.asyncio.server.serve`` is
    wrapped for exactly that long (under a lock); only calls made with
    viser's own page server as ``process_request`` are changed.

    Raises
    ------
    RuntimeError
        viser did not start through that call (a viser version this module does not know).
    """
    import viser
    import websockets.asyncio.server as ws_server

    serve = ws_server.serve
    hooked = threading.Event()

    def guarded_serve(*args, process_request=None, **kw):
        if process_request is not None and getattr(process_request, "__module__", "") == "viser.infra._infra":
            process_request = guard.wrap(process_request)
            hooked.set()
        return serve(*args, process_request=process_request, **kw)

    with _START_LOCK:
        ws_server.serve = guarded_serve
        try:
            server = viser.ViserServer(**kwargs)
        finally:
            ws_server.serve = serve
    if not hooked.is_set():
        server.stop()
        raise RuntimeError(f"viser {viser.__version__} did not start its server through websockets' serve(); "
                           "the viewer's access guard could not be installed, so it is not served")
    return server


__all__ = ["AccessGuard", "start_viser", "is_loopback", "PAGE_HEADERS"]
