"""CLI commands of the web stage: ``endonav serve``."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add this stage's commands to the endonav CLI."""

    @app.command()
    def serve(
        head: str = typer.Option("demo", "--head", help="demo, phantom:SEED, or a head dir / label volume"),
        port: int = typer.Option(8080, "--port", help="TCP port (the next free one is used if taken)"),
        host: str = typer.Option("127.0.0.1", "--host", help="Interface to bind (loopback by default)"),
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
        console.print(f"EndoNav viewer of head [bold]{head}[/bold] at [bold]http://{host}:{viewer.port}/[/bold] "
                      "(Ctrl-C to stop)")
        viewer.serve_forever()
