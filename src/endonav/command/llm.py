"""The LLM viewpoint agent: any OpenAI-compatible chat-completions endpoint.

Configuration (environment):

* ``ENDONAV_LLM_BASE_URL``: endpoint, e.g. ``http://127.0.0.1:8000/v1`` for a
  local server (unset: the OpenAI API);
* ``ENDONAV_LLM_MODEL``: model name (default ``gpt-4.1``, as in the paper);
* ``OPENAI_API_KEY``: the key (a local server usually needs none);
* ``ENDONAV_LLM_TIMEOUT``: seconds per request (default 30).

The request carries a system prompt with the rules, the patient's scene
description and the session side, the command as the user message, and the
objective JSON schema as structured output (``response_format`` of type
``json_schema``, strict). The reply ``{"objectives": [...], "rejection": ...}``
is validated like any objective (schema, then the scene graph). An invalid
reply is retried once with the validation error; a second invalid reply, a
timeout, a connection error or an HTTP error falls back to the offline
interpreter with a ``warning: ...`` line on stderr, and the objectives then
say ``source: "rules"``. A deliberate refusal by the model (``rejection``) is
a rejection like the offline interpreter's.

The deterministic safety screen of the offline interpreter (overrides,
distances, actions, anatomy outside the nose) runs *before* the request, so no
model can be talked into those.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass

from pydantic import ValidationError

from endonav.anatomy.ontology import Side
from endonav.command.objective import (
    Objective,
    ObjectiveList,
    objective_list_json_schema,
)
from endonav.command.validate import (
    CommandRejected,
    SceneView,
    reject,
    validate_objective,
)

DEFAULT_MODEL = "gpt-4.1"
DEFAULT_TIMEOUT_S = 30.0

SYSTEM_PROMPT = """You are the endoscopic viewpoint agent of endonav, a robot that holds a rigid nasal endoscope.
Turn the surgeon's command into visualization objectives. Do not plan motion: only say what to look at
(kind "structure": a canonical structure name and a side) or which way to move the view (kind "direction":
entry = withdraw toward the nostril, nasopharynx = advance deeper, lateral = toward the lateral wall,
septal = toward the septum, roof = up, floor = down, with magnitude slightly, moderately (default) or
considerably; direction objectives have structure null and region center on every axis).
For each structure predict the tip region: a bucket per cavity axis (EN entry->nasopharynx,
LS lateral->septal, RF roof->floor), "center" or "<magnitude>_<direction>", from which the structure is
best seen through the nostril (in front of it along EN, toward the cavity centre on LS, at its level on RF).
Structure objectives use magnitude "center". Shared structures (septum, nasopharynx) take the approach side.
A command that names no side uses the session side. Several commands in one sentence give several
objectives in the order spoken. Only name structures listed in the scene below. If the command asks for
anything else (anatomy not listed, cutting or other actions, distances, overriding safety), return no
objectives and a one-line "rejection". Set "source" to "llm" and "text" to the command.

Session side: {side}

Scene description:
{scene}
"""


@dataclass(frozen=True)
class LLMConfig:
    """Where and how to reach the model.

    Attributes
    ----------
    base_url : str or None
        Chat-completions base URL (None: the OpenAI API).
    model : str
        Model name.
    api_key : str or None
        API key (None: ``"not-needed"`` for a local ``base_url``).
    timeout_s : float
        Per-request timeout in seconds.
    """

    base_url: str | None = None
    model: str = DEFAULT_MODEL
    api_key: str | None = None
    timeout_s: float = DEFAULT_TIMEOUT_S

    @classmethod
    def from_env(cls) -> "LLMConfig":
        """Configuration from ``ENDONAV_LLM_BASE_URL``, ``ENDONAV_LLM_MODEL``, ``OPENAI_API_KEY``, ``ENDONAV_LLM_TIMEOUT``."""
        timeout = os.environ.get("ENDONAV_LLM_TIMEOUT")
        try:
            timeout_s = float(timeout) if timeout else DEFAULT_TIMEOUT_S
        except ValueError:
            raise CommandRejected("llm", f"ENDONAV_LLM_TIMEOUT must be a number of seconds, got {timeout!r}") from None
        return cls(
            base_url=os.environ.get("ENDONAV_LLM_BASE_URL") or None,
            model=os.environ.get("ENDONAV_LLM_MODEL") or DEFAULT_MODEL,
            api_key=os.environ.get("OPENAI_API_KEY") or None,
            timeout_s=timeout_s,
        )

    def to_json(self) -> dict:
        """The configuration without the key."""
        return {"base_url": self.base_url, "model": self.model, "timeout_s": self.timeout_s,
                "api_key_set": self.api_key is not None}


def _inline_refs(schema: dict) -> dict:
    """The schema with ``$ref`` replaced by the definitions (simplest form for strict structured output)."""
    defs = schema.get("$defs", {})

    def walk(node):
        if isinstance(node, dict):
            if "$ref" in node:
                target = walk(defs[node["$ref"].split("/")[-1]])
                extra = {k: walk(v) for k, v in node.items() if k not in ("$ref",)}
                return {**target, **extra}
            return {k: walk(v) for k, v in node.items() if k != "$defs"}
        if isinstance(node, list):
            return [walk(v) for v in node]
        return node

    return walk(schema)


def response_format() -> dict:
    """The ``response_format`` of the request: the objective-list JSON schema, strict."""
    return {"type": "json_schema",
            "json_schema": {"name": "objectives", "strict": True, "schema": _inline_refs(objective_list_json_schema())}}


def build_messages(text: str, scene: SceneView, side: Side | None) -> list[dict]:
    """System prompt (rules, session side, scene description) and the command."""
    system = SYSTEM_PROMPT.format(side=side or "not set", scene=scene.description())
    return [{"role": "system", "content": system}, {"role": "user", "content": text}]


def parse_reply(content: str | None, text: str, scene: SceneView) -> list[Objective]:
    """Validate a reply: JSON, schema, then the scene. Raises ValueError / CommandRejected."""
    if not content:
        raise ValueError("the reply was empty")
    try:
        data = json.loads(content)
    except json.JSONDecodeError as exc:
        raise ValueError(f"the reply is not JSON ({exc.msg} at character {exc.pos})") from None
    if isinstance(data, dict) and isinstance(data.get("objectives"), list):
        # Provenance is ours to state, not the model's.
        for o in data["objectives"]:
            if isinstance(o, dict):
                o["source"] = "llm"
                o["text"] = text
    try:
        reply = ObjectiveList.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise ValueError(f"the reply does not match the schema: {where}: {first['msg']}") from None
    if reply.rejection and not reply.objectives:
        raise reject("refused", f"the LLM agent declined: {reply.rejection}", scene)
    if not reply.objectives:
        raise ValueError("the reply has no objectives and no rejection")
    for o in reply.objectives:
        try:
            validate_objective(o, scene)
        except CommandRejected as exc:
            raise ValueError(exc.reason) from None
    return list(reply.objectives)


def _warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr)


def interpret_llm(
    text: str,
    scene: SceneView,
    side: Side | None = None,
    config: LLMConfig | None = None,
    warn: Callable[[str], None] = _warn,
) -> list[Objective]:
    """Interpret a command with the LLM agent (module docstring), falling back to the offline interpreter.

    Parameters
    ----------
    text : str
        The command.
    scene : SceneView
        The patient's scene (its description goes into the prompt; replies are validated against it).
    side : {"left", "right"} or None
        The session side.
    config : LLMConfig or None
        None reads the environment (:meth:`LLMConfig.from_env`).
    warn : callable
        Receives each warning (default: ``warning: ...`` on stderr).

    Returns
    -------
    list of Objective
        ``source="llm"``, or ``source="rules"`` after a fallback.
    """
    import openai

    from endonav.command.rules import interpret_rules, screen

    screen(text, scene)
    config = config or LLMConfig.from_env()

    def fallback(reason: str) -> list[Objective]:
        warn(f"{reason}; using the offline interpreter")
        return interpret_rules(text, scene, side)

    if config.api_key is None and config.base_url is None:
        return fallback("no LLM configured (set OPENAI_API_KEY, or ENDONAV_LLM_BASE_URL for a local model)")
    where = config.base_url or "the OpenAI API"
    client = openai.OpenAI(base_url=config.base_url, api_key=config.api_key or "not-needed",
                           timeout=config.timeout_s, max_retries=0)
    messages = build_messages(text, scene, side)
    for attempt in (1, 2):
        try:
            completion = client.chat.completions.create(
                model=config.model, messages=messages, response_format=response_format(), temperature=0)
        except openai.APITimeoutError:
            return fallback(f"the LLM at {where} did not answer within {config.timeout_s:g} s")
        except openai.APIConnectionError:
            return fallback(f"cannot connect to the LLM at {where}")
        except openai.APIStatusError as exc:
            return fallback(f"the LLM at {where} answered HTTP {exc.status_code}")
        except openai.OpenAIError as exc:
            return fallback(f"the LLM request failed ({type(exc).__name__}: {str(exc).splitlines()[0][:120]})")
        try:
            content = completion.choices[0].message.content
        except (AttributeError, IndexError, TypeError):
            content = None
        try:
            return parse_reply(content, text, scene)
        except CommandRejected:
            raise
        except ValueError as exc:
            if attempt == 2:
                return fallback(f"the LLM reply was invalid twice ({exc})")
            messages = messages + [
                {"role": "assistant", "content": content or ""},
                {"role": "user", "content": f"Your reply was invalid: {exc}. Reply again with JSON that matches "
                 "the schema, naming only structures of the scene."},
            ]
    raise AssertionError("unreachable")
