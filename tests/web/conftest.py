"""One viewer of the demo head for the web tests (starting one takes ~10 s)."""

from __future__ import annotations

import socket

import pytest


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def viewer():
    """A running :class:`ViewerApp` of the demo head on a free loopback port (2× playback)."""
    from endonav.anatomy.head import resolve_head
    from endonav.web.app import ViewerApp

    app = ViewerApp(resolve_head("demo"), head="demo", port=free_port(), playback_speed=2.0)
    yield app
    app.stop()


@pytest.fixture(scope="session")
def remote_viewer(viewer):
    """A viewer bound beyond loopback (``0.0.0.0``): every request needs its token (reached via 127.0.0.1)."""
    from endonav.web.app import ViewerApp

    app = ViewerApp(viewer.anatomy, head="demo", host="0.0.0.0", port=free_port())
    yield app
    app.stop()
