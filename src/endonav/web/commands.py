"""CLI commands of the web stage: ``endonav serve``."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add this stage's commands to the endonav CLI."""

    @app.command()
    def serve(
        head: str = typer.Option("demo", "--head", help="demo, phantom:SEED, or a head dir / label volume"),
        port: int = typer.Option(8080, "--port", help="TCP port (the next free one is used if taken)"),
        host: str = typer.Option("127.0.0.1", "--host", help="Interface to bind (loopback by default; any other "
                                 "needs the access token printed at start)"),
        speed: float = typer.Option(1.0, "--speed", help="Playback speed of executed motion (× simulated time)"),
        protocol: str = typer.Option(None, "--protocol", help="Examination protocol YAML/JSON (default built-in)"),
    ) -> None:
        """Serve the interactive viewer: type or speak commands, watch the plan and the endoscope view."""
        from rich.console import Console

        from endonav.errors import EndoNavError
        from endonav.exam.protocol import load_protocol
        from endonav.web.app import ViewerApp

        if not (0 < port < 65536):
            raise EndoNavError(f"port {port} is out of range; expected 1-65535")
        if not speed > 0:
            raise EndoNavError(f"--speed {speed} must be positive (1 = real time)")
        passes = load_protocol(protocol)
        console = Console(stderr=True)
        with console.status(f"loading head {head!r} and starting the viewer"):
            from endonav.anatomy.head import resolve_head

            anatomy = resolve_head(head)
            viewer = ViewerApp(anatomy, head=head, host=host, port=port, playback_speed=speed,
                               protocol=passes)
        for line in access_lines(viewer):
            console.print(line, markup=False, highlight=False, soft_wrap=True)  # URLs stay on one line
        viewer.serve_forever()


def access_lines(viewer) -> list[str]:
    """What ``endonav serve`` prints: where to open the viewer and who can.

    Beyond loopback the URLs carry the run's token (like Jupyter's): the page and its
    websocket refuse requests without it.
    """
    import socket

    lines = [f"EndoNav viewer of head {viewer.head} at {viewer.url} (Ctrl-C to stop)"]
    if viewer.guard.token is None:
        return lines
    if viewer.host.strip("[]") in ("", "0.0.0.0", "::"):
        lines.append(f"  from other machines: {viewer.guard.url(f'http://{socket.gethostname()}:{viewer.port}/')}")
    lines.append("  bound beyond loopback: anyone with this URL (token included) can drive the robot; "
                 "the connection is plain HTTP, not encrypted")
    return lines
