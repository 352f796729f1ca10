"""Run the command corpus through the offline interpreter (shared by the test and the benchmark)."""

from __future__ import annotations

from pathlib import Path

import yaml

from endonav.command.interpret import interpret
from endonav.command.validate import CommandRejected

CORPUS = Path(__file__).with_name("corpus.yaml")


def load_corpus() -> list[dict]:
    """Corpus entries: ``{"text", "side", "expect"}``."""
    return yaml.safe_load(CORPUS.read_text())


def summarize(objectives) -> str:
    """Objectives in the corpus notation (``S structure side`` / ``D direction magnitude side``)."""
    parts = []
    for o in objectives:
        if o.kind == "structure":
            parts.append(f"S {o.structure} {o.side}")
        else:
            parts.append(f"D {o.direction} {o.magnitude} {o.side or '-'}")
    return "; ".join(parts)


def run_entry(entry: dict, scene=None) -> str:
    """What the interpreter gives for one entry, in corpus notation."""
    try:
        return summarize(interpret(entry["text"], scene, entry.get("side")))
    except CommandRejected as exc:
        return f"reject {exc.category}"
