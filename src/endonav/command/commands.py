"""CLI commands of the command stage."""

import typer


def register(app: typer.Typer) -> None:
    """Add this stage's commands to the endonav CLI."""
