"""The front door of command interpretation: text → validated objectives.

>>> from endonav.command.interpret import interpret
>>> [o.describe() for o in interpret("inspect the left MT and then the middle meatus")]
['inspect the left middle turbinate', 'inspect the left middle meatus']

``scene`` is the patient's scene graph (``endonav.scene.graph.SceneGraph``, its
``to_json()`` dict, or a :class:`~endonav.command.validate.SceneView`); without
one, targets are checked against the ontology's inspection targets and regions
come from the typical-location atlas (:data:`endonav.command.region.TYPICAL_LOCATIONS`).
"""

from __future__ import annotations

from collections.abc import Callable

from endonav.anatomy.ontology import Side
from endonav.command.objective import Objective
from endonav.command.validate import CommandRejected, scene_view
from endonav.errors import EndoNavError

AGENTS = ("rules", "llm")


def interpret(text: str, scene=None, side: Side | None = None, agent: str = "rules", *,
              llm_config=None, warn: Callable[[str], None] | None = None) -> list[Objective]:
    """Interpret one spoken or typed command.

    Parameters
    ----------
    text : str
        What the surgeon said (may chain several commands: "... and then ...").
    scene : SceneGraph, dict, SceneView or None
        The patient's scene graph; None validates against the ontology atlas.
    side : {"left", "right"} or None
        The session side (used when the command names no side).
    agent : {"rules", "llm"}
        The offline interpreter (default) or the LLM agent (falls back to the
        offline interpreter, with a warning, when the LLM fails).
    llm_config : endonav.command.llm.LLMConfig, optional
        LLM endpoint; default from the environment.
    warn : callable, optional
        Receives LLM fallback warnings (default: ``warning: ...`` on stderr).

    Returns
    -------
    list of Objective
        Validated against the scene, in the order spoken.

    Raises
    ------
    CommandRejected
        (an :class:`~endonav.errors.EndoNavError`) with a one-line reason and
        the list of what endonav can do; category ``too_long`` for a command over
        :data:`~endonav.command.rules.MAX_COMMAND_CHARS` characters or
        :data:`~endonav.command.rules.MAX_COMMAND_TOKENS` tokens (both agents).
    """
    if agent not in AGENTS:
        raise EndoNavError(f"unknown agent {agent!r}; expected 'rules' or 'llm'")
    if side is not None and side not in ("left", "right"):
        raise EndoNavError(f"unknown side {side!r}; expected 'left' or 'right'")
    if not isinstance(text, str):
        raise CommandRejected("empty", f"a command must be text, got {type(text).__name__}")
    view = scene_view(scene)
    if agent == "llm":
        from endonav.command.llm import interpret_llm

        kwargs = {} if warn is None else {"warn": warn}
        return interpret_llm(text, view, side, llm_config, **kwargs)
    from endonav.command.rules import interpret_rules

    return interpret_rules(text, view, side)
