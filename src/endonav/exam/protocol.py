"""Examination protocols as data: passes of natural-language commands.

A protocol is a YAML (or JSON) file::

    name: structured three-pass nasal endoscopy
    passes:
      - name: nasal cavity
        description: ...
        commands: [inspect the inferior turbinate, look at the septum, ...]

``load_protocol()`` without a path gives the paper's three-pass protocol
(``structured_exam.yaml`` beside this module). Commands are plain text and go
through the command interpreter when the examination runs.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import yaml

from endonav.errors import EndoNavError


@dataclass(frozen=True)
class ExamPass:
    """One pass: entry through the nostril, its commands in order, exit."""

    name: str
    commands: tuple[str, ...]
    description: str = ""

    def to_json(self) -> dict:
        return {"name": self.name, "description": self.description, "commands": list(self.commands)}


@dataclass(frozen=True)
class Protocol:
    """An examination protocol: passes run in order on each side."""

    name: str
    passes: tuple[ExamPass, ...]
    source: str = "built-in"

    def to_json(self) -> dict:
        return {"name": self.name, "source": self.source, "passes": [p.to_json() for p in self.passes]}


def parse_protocol(data, source: str = "<data>") -> Protocol:
    """Validate a protocol mapping (as read from YAML/JSON)."""
    if not isinstance(data, dict) or not isinstance(data.get("passes"), list) or not data["passes"]:
        raise EndoNavError(f"protocol {source}: expected a mapping with a non-empty 'passes' list")
    passes = []
    for i, p in enumerate(data["passes"], start=1):
        if not isinstance(p, dict):
            raise EndoNavError(f"protocol {source}: pass {i} must be a mapping with 'name' and 'commands'")
        cmds = p.get("commands")
        if not isinstance(cmds, list) or not cmds or not all(isinstance(c, str) and c.strip() for c in cmds):
            raise EndoNavError(f"protocol {source}: pass {i} needs a non-empty list of command strings")
        passes.append(ExamPass(str(p.get("name") or f"pass {i}"), tuple(c.strip() for c in cmds),
                               str(p.get("description", ""))))
    return Protocol(str(data.get("name", Path(source).stem)), tuple(passes), source)


def load_protocol(path: str | Path | None = None) -> Protocol:
    """Load a protocol file (YAML or JSON); ``None`` gives the built-in structured examination."""
    if path is None:
        text = resources.files("endonav.exam").joinpath("structured_exam.yaml").read_text()
        return parse_protocol(yaml.safe_load(text), "built-in")
    path = Path(path)
    if not path.is_file():
        raise EndoNavError(f"protocol file {path} does not exist")
    try:
        text = path.read_text()
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise EndoNavError(f"cannot read protocol {path}: {str(exc).splitlines()[0]}") from None
    return parse_protocol(data, str(path))

