"""CLI commands of the scene stage: ``endonav describe``."""

from __future__ import annotations

import json

import typer


def register(app: typer.Typer) -> None:
    """Add this stage's commands to the endonav CLI."""
    from endonav.anatomy.head import HEAD_HELP

    @app.command()
    def describe(
        head: str = typer.Option("demo", "--head", help=HEAD_HELP),
        labelmap: str = typer.Option(None, "--labelmap", help="label map for a label volume "
                                     "(JSON file, 'nasalseg' or 'totalseg')"),
        as_json: bool = typer.Option(False, "--json", help="print the scene graph as JSON instead of text"),
    ) -> None:
        """Describe a head's anatomy relative to its nasal-cavity frames (the text an LLM prompt carries)."""
        from rich.console import Console

        from endonav.anatomy.head import resolve_head
        from endonav.scene.graph import build_scene_graph

        err = Console(stderr=True)
        with err.status(f"loading head {head} ..."):
            anatomy = resolve_head(head, labelmap)
        with err.status("building the scene graph ..."):
            graph = build_scene_graph(anatomy)
        if as_json:
            print(json.dumps(graph.to_json(), indent=2))
        else:
            print(graph.description(), end="")
