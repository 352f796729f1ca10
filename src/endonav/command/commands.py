"""CLI commands of the command stage: ``endonav interpret`` and ``endonav transcribe``."""

from __future__ import annotations

import json
import sys

import typer

INTERPRET_HELP = (
    "Turn a surgeon's command into visualization objective(s).\n\n"
    "Without --head the command is checked against the ontology's inspection targets and regions come from "
    "the typical-location atlas (fast, no head needed); with --head it is checked against that head's scene "
    "graph. TEXT '-' reads one command per line from stdin (batch: one JSON object per line, "
    "{\"error\": ...} for a rejected line, exit 0)."
)

TRANSCRIBE_HELP = (
    "Transcribe a spoken command from a WAV recording (offline, pocketsphinx's bundled US-English "
    "model and a grammar generated from the ontology).\n\n"
    "Prints the command text, or 'no command recognized' (exit code 1) when the recording holds "
    "silence, noise or speech that is not a command. Any WAV works: stereo is mixed to mono and "
    "other sample rates are resampled to 16 kHz. --interpret passes the text to the interpreter "
    "(as 'endonav interpret')."
)


def check_side_option(side: str | None) -> None:
    """Refuse a ``--side`` other than left/right (before any head is loaded)."""
    from endonav.anatomy.ontology import check_side

    if side is not None:
        check_side(side, "--side")


def _load_scene(head: str | None, labelmap: str | None):
    """The scene graph of a head, or None (ontology atlas) without --head."""
    if head is None:
        return None
    from rich.console import Console

    from endonav.anatomy.head import resolve_head
    from endonav.scene.graph import build_scene_graph

    err = Console(stderr=True)
    with err.status(f"loading head {head} ..."):
        anatomy = resolve_head(head, labelmap)
    with err.status("building the scene graph ..."):
        return build_scene_graph(anatomy)


def register(app: typer.Typer) -> None:
    """Add this stage's commands to the endonav CLI."""

    @app.command(help=INTERPRET_HELP)
    def interpret(
        text: str = typer.Argument(None, help="the command, e.g. \"inspect the left middle turbinate\"; '-' for stdin"),
        head: str = typer.Option(None, "--head", help="demo, phantom:SEED, a saved head directory, a mesh "
                                 "directory or a label volume (default: the ontology atlas, no head)"),
        labelmap: str = typer.Option(None, "--labelmap", help="label map for a label volume "
                                     "(JSON file, 'nasalseg' or 'totalseg')"),
        side: str = typer.Option(None, "--side", help="session side used when a command names none: left|right"),
        agent: str = typer.Option("rules", "--agent", help="rules (offline, default) or llm "
                                  "(ENDONAV_LLM_BASE_URL, ENDONAV_LLM_MODEL, OPENAI_API_KEY)"),
        as_json: bool = typer.Option(False, "--json", help="print the objectives as JSON"),
        schema: bool = typer.Option(False, "--schema", help="print the objective JSON schema and exit"),
    ) -> None:
        from endonav.command.interpret import AGENTS, scene_view
        from endonav.command.interpret import interpret as run
        from endonav.command.objective import objective_json_schema
        from endonav.errors import EndoNavError

        if schema:
            print(json.dumps(objective_json_schema(), indent=2))
            return
        check_side_option(side)
        if agent not in AGENTS:
            raise EndoNavError(f"--agent must be 'rules' or 'llm', got {agent!r}")
        if text is None:
            raise EndoNavError("missing command text; give it in quotes, or '-' to read commands from stdin")
        view = scene_view(_load_scene(head, labelmap))
        if text == "-":
            for line in sys.stdin:
                line = line.strip()
                if not line:
                    continue
                try:
                    objectives = run(line, view, side, agent)
                except EndoNavError as exc:
                    out = {"text": line, "error": str(exc)}
                else:
                    out = {"text": line, "objectives": [o.to_json() for o in objectives]}
                print(json.dumps(out), flush=True)
            return
        objectives = run(text, view, side, agent)
        if as_json:
            print(json.dumps([o.to_json() for o in objectives], indent=2))
            return
        for i, o in enumerate(objectives, 1):
            r = o.region
            print(f"{i}. {o.describe()}  [region EN={r.EN} LS={r.LS} RF={r.RF}; source {o.source}]")

    @app.command("transcribe", help=TRANSCRIBE_HELP)
    def transcribe_command(
        wav: str = typer.Argument(..., help="the recording, e.g. command.wav"),
        as_json: bool = typer.Option(False, "--json", help="print the transcript (and objectives) as JSON"),
        interpret: bool = typer.Option(False, "--interpret", help="also interpret the transcript into objectives"),
        side: str = typer.Option(None, "--side", help="session side for --interpret when the command names none"),
        head: str = typer.Option(None, "--head", help="head for --interpret (default: the ontology atlas)"),
    ) -> None:
        from endonav.command.speech import transcribe
        from endonav.errors import EndoNavError

        check_side_option(side)
        result = transcribe(wav)
        out: dict = {"transcript": result.to_json()}
        objectives = None
        if result.recognized and interpret:
            from endonav.command.interpret import interpret as run
            from endonav.command.interpret import scene_view

            try:
                objectives = run(result.text, scene_view(_load_scene(head, None)), side)
            except EndoNavError as exc:
                if not as_json:
                    print(result.text)
                    raise
                out["error"] = str(exc)
                print(json.dumps(out, indent=2))
                print(f"error: {exc}", file=sys.stderr)
                raise typer.Exit(2) from None
            out["objectives"] = [o.to_json() for o in objectives]
        if as_json:
            print(json.dumps(out if interpret else out["transcript"], indent=2))
        elif not result.recognized:
            print(result.reason)
        else:
            print(result.text)
            for i, o in enumerate(objectives or (), 1):
                r = o.region
                print(f"{i}. {o.describe()}  [region EN={r.EN} LS={r.LS} RF={r.RF}]")
        if not result.recognized:
            raise typer.Exit(1)
