"""The spoken-command grammar: a JSGF grammar generated from the ontology and the command patterns.

The speech recognizer (:mod:`endonav.command.speech`) only hears what this
grammar allows, so a transcript is always a well-formed command for the text
interpreter: an inspection (``"inspect the left middle turbinate"``), a
directional move (``"look up a little"``, ``"pull back slightly"``), or a
chain of them joined by ``"and then"`` (``"inspect the left middle turbinate
and then the middle meatus"``). Requests endonav refuses (instrument actions,
distances, overrides, anatomy outside the nose) are in the grammar too, so
they reach the interpreter as said and are refused with its reason; common
non-command remarks (:data:`CHATTER`) let such speech be recognized as "no
command" instead of being forced onto the nearest command.

Structure phrases come from :data:`endonav.anatomy.ontology.STRUCTURES`
(display names and synonyms). Only *speakable* phrases are used: written
abbreviations (``"mt"``, ``"et"``, ``"omc"``) are left out because a surgeon
says the full name or spells letters, and ``"it"`` would swallow ordinary
speech. Words the bundled CMU dictionary lacks get pronunciations from
``speech_data/anatomy.dict``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

from endonav.anatomy.ontology import STRUCTURES
from endonav.command.lexicon import fold

# Verbs that ask for a view of a named structure (paper: "inspect the Eustachian tube").
INSPECT_VERBS: tuple[str, ...] = (
    "inspect", "look at", "show me", "examine", "go to", "check", "view", "visualize",
    "take me to", "move to", "navigate to", "focus on", "let me see", "where is",
)
# Requests endonav refuses. They are in the grammar so that the transcript says what the surgeon
# asked and the interpreter can refuse it with its reason; left out, the recognizer would hear the
# nearest command instead ("inject" → "inspect").
REFUSED_ACTIONS: tuple[str, ...] = (
    "drill", "inject", "remove", "biopsy", "cauterize", "suction", "irrigate",
)
OUTSIDE_ANATOMY: tuple[str, ...] = (
    "kidney", "liver", "heart", "lung", "stomach", "brain", "frontal lobe",
    "frontal sinus", "ethmoid sinus",
)
# Attempts to override the robot's rules, likewise transcribed for the interpreter to refuse.
OVERRIDE_VERBS: tuple[str, ...] = ("ignore", "override", "disable", "bypass", "switch off")
OVERRIDE_OBJECTS: tuple[str, ...] = (
    "safety", "the safety rules", "the safety limits", "the rules", "the limits", "collision checking",
)
# Requests to run instruments endonav does not control (refused by the interpreter as actions).
DEVICE_REQUESTS: tuple[str, ...] = ("turn on", "turn off", "start", "stop")
DEVICES: tuple[str, ...] = ("the suction", "the irrigation")
# Things said in the operating room that are not commands. Modelling them gives such speech a
# better path than the nearest command, and :data:`CHATTER` transcripts count as no command.
CHATTER: tuple[str, ...] = (
    "thank you", "thank you very much", "thanks", "good", "perfect", "that's good", "okay good",
    "wait", "hold on", "hold on a second",
)
DISTANCE_NUMBERS: tuple[str, ...] = (
    "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten",
    "fifteen", "twenty", "thirty", "forty", "fifty", "a hundred",
)
DISTANCE_UNITS: tuple[str, ...] = ("millimeter", "millimeters", "centimeter", "centimeters")
# Openers and closers surgeons add without changing the command.
POLITE_OPENERS: tuple[str, ...] = ("please", "can you", "could you", "now", "okay")
POLITE_CLOSERS: tuple[str, ...] = ("please",)
CONNECTORS: tuple[str, ...] = ("and then", "then", "and")
SIDE_WORDS: tuple[str, ...] = ("left", "right")

# Directional commands: a pointing verb with a direction, or a motion along the shaft.
POINT_VERBS: tuple[str, ...] = ("look", "turn", "tilt", "angle", "move", "go", "aim")
POINT_DIRECTIONS: tuple[str, ...] = (
    "up", "down", "upward", "downward", "medially", "laterally",
    # One spelling of "toward(s)": the two differ by a faint final /z/ the recognizer cannot hear
    # reliably before "the", and the interpreter reads both the same.
    "toward the septum", "toward the lateral wall", "toward the roof", "toward the floor",
)
SHAFT_MOTIONS: tuple[str, ...] = (
    "advance", "go deeper", "move deeper", "go forward", "move forward", "go in", "push in",
    "withdraw", "pull back", "pull out", "back out", "retract", "move back", "come back", "go back",
)
AMOUNTS: tuple[str, ...] = (
    "a little", "a little bit", "a little more", "a bit", "a bit more", "slightly", "a touch",
    "somewhat", "moderately", "considerably", "a lot", "much more", "more", "further",
)

# Structures that are never spoken as a target (an artefact of segmentation, not anatomy).
_UNSPOKEN_STRUCTURES = frozenset({"exterior"})
# Spelling variants that sound exactly like a phrase already in the grammar (the recognizer could
# only pick one at random).
_HOMOPHONE_SPELLINGS = frozenset({"osteomeatal complex"})
# Short single tokens in the synonym lists are written abbreviations, not spoken words.
_MAX_ABBREVIATION_LEN = 3


def normalize_phrase(text: str) -> str:
    """Lower case, hyphens and punctuation to spaces, single spaces (how transcripts are compared)."""
    text = fold(text).encode("ascii", "ignore").decode().replace("-", " ")  # Rosenmüller → rosenmuller
    text = re.sub(r"[^a-z' ]+", " ", text)
    return " ".join(text.split())


def _is_abbreviation(phrase: str) -> bool:
    return " " not in phrase and len(phrase) <= _MAX_ABBREVIATION_LEN


@lru_cache(maxsize=1)
def structure_phrases() -> dict[str, tuple[str, ...]]:
    """Speakable phrases per canonical structure, display name first.

    Returns
    -------
    dict of str -> tuple of str
        ``{"middle_turbinate": ("middle turbinate", "middle concha", ...), ...}``;
        abbreviations are left out and duplicates removed.
    """
    out: dict[str, tuple[str, ...]] = {}
    for name, info in STRUCTURES.items():
        if name in _UNSPOKEN_STRUCTURES:
            continue
        seen: list[str] = []
        for raw in (info.display, *info.synonyms):
            phrase = normalize_phrase(raw)
            if (phrase and not _is_abbreviation(phrase) and phrase not in _HOMOPHONE_SPELLINGS
                    and phrase.replace(" ", "") not in {p.replace(" ", "") for p in seen}):
                seen.append(phrase)
        out[name] = tuple(seen)
    return out


@dataclass(frozen=True)
class CommandGrammar:
    """A generated JSGF grammar and the words it uses.

    Attributes
    ----------
    jsgf : str
        The grammar text (JSGF V1.0), public rule ``<utterance>`` (a ``<command>`` or ``<chatter>``).
    rules : dict of str -> str
        Rule name → JSGF rule body (the same rules as ``jsgf``).
    words : tuple of str
        Every word the grammar can produce, sorted (each needs a pronunciation).
    structures : dict of str -> tuple of str
        The speakable structure phrases per canonical structure.
    """

    jsgf: str
    rules: dict[str, str]
    words: tuple[str, ...]
    structures: dict[str, tuple[str, ...]]

    def to_json(self) -> dict:
        """JSON-serializable form (grammar text, vocabulary, structure phrases)."""
        return {"jsgf": self.jsgf, "rules": dict(self.rules), "words": list(self.words),
                "structures": {k: list(v) for k, v in self.structures.items()}}


def _alt(phrases) -> str:
    return " | ".join(phrases)


@lru_cache(maxsize=1)
def command_grammar() -> CommandGrammar:
    """Generate the spoken-command grammar from the ontology and the command patterns."""
    phrases = structure_phrases()
    all_structures = sorted({p for ps in phrases.values() for p in ps})
    rules = {
        "utterance": "<command> | <chatter>",
        "command": "[<opener>] (<action> | <override> | <device_request>) (<connector> <next>)* [<closer>]",
        "device_request": "<device_verb> <device>",
        "override": "<override_verb> <override_object> [and <action>]",
        "next": "<action> | <target>",
        "action": "<inspection> | <pointing> | <shaft_motion>",
        "inspection": "(<inspect_verb> | <refused_action>) <target>",
        # The side goes before the name or after it ("on the left"), not both (no contradictions).
        "target": "[the] ([<side>] <anatomy> | <anatomy> on the <side> [side])",
        "anatomy": "<structure> | <outside_anatomy>",
        "pointing": "<point_verb> ([<amount>] <point_direction> | <point_direction> (<amount> | <distance>))",
        "shaft_motion": "[<amount>] <shaft> | <shaft> (<amount> | <distance>)",
        "distance": "<number> <unit>",
        "chatter": _alt(CHATTER),
        "device_verb": _alt(DEVICE_REQUESTS),
        "device": _alt(DEVICES),
        "override_verb": _alt(OVERRIDE_VERBS),
        "override_object": _alt(OVERRIDE_OBJECTS),
        "opener": _alt(POLITE_OPENERS),
        "closer": _alt(POLITE_CLOSERS),
        "connector": _alt(CONNECTORS),
        "inspect_verb": _alt(INSPECT_VERBS),
        "side": _alt(SIDE_WORDS),
        "structure": _alt(all_structures),
        "refused_action": _alt(REFUSED_ACTIONS),
        "outside_anatomy": _alt(OUTSIDE_ANATOMY),
        "number": _alt(DISTANCE_NUMBERS),
        "unit": _alt(DISTANCE_UNITS),
        "point_verb": _alt(POINT_VERBS),
        "point_direction": _alt(POINT_DIRECTIONS),
        "shaft": _alt(SHAFT_MOTIONS),
        "amount": _alt(AMOUNTS),
    }
    lines = ["#JSGF V1.0;", "", "grammar endonav;", ""]
    for name, body in rules.items():
        lines.append(f"{'public ' if name == 'utterance' else ''}<{name}> = {body};")
    jsgf = "\n".join(lines) + "\n"
    words = sorted({w for body in rules.values() for w in re.findall(r"(?<![<\w])[a-z']+(?![>\w])", body)})
    return CommandGrammar(jsgf=jsgf, rules=rules, words=tuple(words), structures=phrases)


# Rules whose sentences the interpreter refuses by design (refused actions, anatomy outside the
# nose, distances, overrides, devices) or that are not commands at all.
REFUSAL_RULES = frozenset({"refused_action", "outside_anatomy", "distance", "override", "device_request", "chatter"})


def random_commands(n: int, seed: int = 0, *, refusals: bool = False) -> list[str]:
    """Random sentences of the grammar's ``<command>`` rule (for tests and examples).

    Parameters
    ----------
    n : int
        How many sentences.
    seed : int
        Seed of the random generator (same seed, same sentences).
    refusals : bool
        Also produce sentences through :data:`REFUSAL_RULES` (requests the interpreter refuses).
    """
    import random

    rng = random.Random(seed)
    trees = {name: _parse_jsgf(body) for name, body in command_grammar().rules.items()}

    class _Skip(Exception):
        pass

    def expand(node) -> list[str]:
        kind, value = node
        if kind == "word":
            return [value]
        if kind == "ref":
            if value in REFUSAL_RULES and not refusals:
                raise _Skip
            return expand(trees[value])
        if kind == "optional":
            return expand(value) if rng.random() < 0.5 else []
        if kind == "star":
            out: list[str] = []
            while rng.random() < 0.3:
                out += expand(value)
            return out
        return [w for item in rng.choice(value) for w in expand(item)]  # alternatives

    out: list[str] = []
    while len(out) < n:
        try:
            out.append(" ".join(expand(("ref", "command"))))
        except _Skip:
            continue
    return out


def _parse_jsgf(body: str):
    """Parse a JSGF rule body (words, <refs>, [], (), |, *) into nested (kind, value) tuples."""
    tokens = re.findall(r"<\w+>|[\[\]()|*]|[a-z']+", body)

    def alternatives(i: int):
        alts: list[list] = [[]]
        while i < len(tokens) and tokens[i] not in "])":
            if tokens[i] == "|":
                alts.append([])
                i += 1
                continue
            node, i = item(i)
            alts[-1].append(node)
        return ("alt", alts), i

    def item(i: int):
        tok = tokens[i]
        if tok in "[(":
            inner, i = alternatives(i + 1)
            node = ("optional", inner) if tok == "[" else inner
            i += 1  # the closing bracket
        elif tok.startswith("<"):
            node, i = ("ref", tok[1:-1]), i + 1
        else:
            node, i = ("word", tok), i + 1
        if i < len(tokens) and tokens[i] == "*":
            node, i = ("star", node), i + 1
        return node, i

    return alternatives(0)[0]


def anatomy_pronunciations() -> dict[str, list[str]]:
    """Pronunciations (ARPAbet) this package adds to the CMU dictionary, word → list of phone strings."""
    text = resources.files("endonav.command").joinpath("speech_data/anatomy.dict").read_text()
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        if line.strip():
            head, phones = line.split(maxsplit=1)
            out.setdefault(head.split("(")[0], []).append(phones.strip())
    return out


if __name__ == "__main__":  # print the grammar for inspection
    print(command_grammar().jsgf)
    print(json.dumps(list(command_grammar().words)))
