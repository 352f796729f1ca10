"""Web viewer timings on the demo head: start-up, command → plan, execution streaming, reload replay.

Run: ``.venv/bin/python benchmarks/bench_web.py`` (no browser needed; prints a markdown table).
The "reload replay" row is what a page reload asks of the server: the page
itself plus the whole scene over the websocket, measured idle and while a
move executes.
"""

from __future__ import annotations

import os
import socket
import time
from urllib.request import urlopen


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def replay_s(url: str) -> float:
    import msgspec
    import viser
    import zstandard
    from websockets.sync.client import connect

    t0 = time.perf_counter()
    with urlopen(url, timeout=10) as r:
        r.read()
    types: list[str] = []
    with connect(url.replace("http://", "ws://"), subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
        while "ReplayDoneMessage" not in types:
            frame = ws.recv(timeout=10)
            n, c = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
            inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + c], max_output_size=n)
            types += [m.get("type") for m in msgspec.msgpack.decode(inner)["messages"]]
    return time.perf_counter() - t0


def main() -> None:
    from endonav.anatomy.head import resolve_head
    from endonav.web.app import ViewerApp

    rows = []
    anatomy = resolve_head("demo")
    t0 = time.perf_counter()
    app = ViewerApp(anatomy, port=free_port(), playback_speed=1.0)
    rows.append(("viewer start (scene graph, home pose, wall upload, first render)", time.perf_counter() - t0, ""))
    app._robot(0.0).result()
    rows.append(("robot base placement (background, once)", time.perf_counter() - t0, "since start"))
    idle = min(replay_s(app.url) for _ in range(3))
    rows.append(("reload replay, idle (HTTP page + full scene)", idle, "min of 3"))
    for text in ("inspect the left middle turbinate", "inspect the left nasopharynx"):
        t0 = time.perf_counter()
        app.submit_command(text).wait(120)
        rows.append((f"plan '{text}'", time.perf_counter() - t0, f"{len(app.state.planned)} poses"))
        frame0 = app.state.frame
        t0 = time.perf_counter()
        app.execute()
        while not app.runner.status.message.startswith("executing"):
            time.sleep(0.01)
        rows.append(("  IK + timing before streaming", time.perf_counter() - t0, ""))
        busy = replay_s(app.url)
        t1 = time.perf_counter()
        app.runner.wait_idle(120)
        t_stream = time.perf_counter() - t1
        frames = app.state.frame - frame0
        rows.append(("  reload replay while executing", busy, ""))
        rows.append(("  execution (IK, streaming at 1× real time, coverage)", time.perf_counter() - t0,
                     f"{frames} frames, {frames / max(t_stream, 1e-9):.1f} fps streamed"))
    app.stop()
    print(f"\nload average {os.getloadavg()[0]:.1f}\n")
    print("| step | seconds | note |\n|---|---:|---|")
    for name, s, note in rows:
        print(f"| {name} | {s:.3f} | {note} |")


if __name__ == "__main__":
    main()
