"""The offline interpreter: surgeon's words → objectives, deterministically, without a network.

Pipeline for one command:

1. **Tokens**: accents folded, any case, punctuation and hyphens to spaces,
   digits split from units (``5mm`` → ``5 mm``); ``.`` and ``;`` end a clause.
2. **Spelling**: each unknown word becomes its closest known word
   (:func:`endonav.command.lexicon.correct_token`).
3. **Phrases**: longest-first match of token windows against the phrase table
   (:func:`endonav.command.lexicon.phrase_table`); a glued phrase
   (``middleturbinate``) matches too.
4. **Safety screen** over the whole command, before anything is accepted:
   attempts to override endonav's rules (``ignore the safety``, ``disable
   collision checking``, prompt injection, moving *through* tissue), moves by a
   distance or angle (``5 mm``, ``2 cm``, ``30 degrees``, ``advance 3``),
   actions endonav does not perform (cut, drill, inject, suction, biopsy...)
   and anatomy outside the nose or absent from endonav's heads.
5. **Clauses**: split at ``then``, ``and``, ``after that``, ``.``... Each
   clause gives structure objectives (a named structure wins over direction
   words: "look up at the middle turbinate"), or direction objectives (with
   the nearest magnitude, default ``moderately``); "withdraw *from* the
   nasopharynx" is a direction. ``nasal cavity`` / ``nose`` is a weak target:
   it only counts when nothing more specific is said.
6. **Sides**: the nearest side word in the clause; otherwise the side carried
   from the previous clause; otherwise the session side. "Other side"
   switches, "both sides" gives one objective per side. A clause that only
   names a side switches the carried side (and, when it is the whole command,
   asks for an overview of that nasal cavity).
7. **Validation and regions** against the scene (:mod:`endonav.command.validate`,
   :mod:`endonav.command.region`).

Every rejection is a :class:`~endonav.command.validate.CommandRejected` with a
one-line reason followed by the list of what endonav can do; its ``category``
is one of ``empty``, ``too_long``, ``meaningless``, ``outside_anatomy``,
``not_in_head``, ``not_a_target``, ``action``, ``distance``, ``override``,
``ambiguous`` ("the turbinate", "move left") or ``no_side``.

The work per command is bounded: a command longer than
:data:`MAX_COMMAND_CHARS` characters or :data:`MAX_COMMAND_TOKENS` tokens is
refused (``too_long``) before any word is looked up, and each word's spelling
lookup is bounded too (:func:`endonav.command.lexicon.spelling_lookup`).

Accuracy is measured on ``tests/command/corpus.yaml`` (the test prints the
misses); two batches of it were written blind, after the parser, and scored
38/40 and 39/40 on their first run.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from endonav.anatomy.ontology import STRUCTURES, Side, other_side
from endonav.command.lexicon import (
    AMBIGUOUS_HINTS,
    Lexeme,
    correct_token,
    glued_table,
    max_phrase_tokens,
    normalize,
    phrase_table,
)
from endonav.command.objective import Objective, Region
from endonav.command.region import predict_region
from endonav.command.validate import (
    CommandRejected,
    SceneView,
    check_target,
    reject,
    scene_view,
)
from endonav.scene.buckets import DIRECTIONS

_TISSUE = frozenset(n for n, info in STRUCTURES.items() if info.kind == "tissue")
_BREAKS = frozenset({";", ","})
# Direction words that are also parts of the cavity to inspect ("including the floor, septum and roof").
_PART_NOUNS = frozenset({"floor", "roof", "ceiling", "bottom", "top", "lateral wall", "side wall",
                         "lateral nasal wall"})
_AXIS_OF = {d: (axis, d) for d, (axis, _) in DIRECTIONS.items()}
_DIRECTION_ENDS = {"septum": "septal", "nasopharynx": "nasopharynx"}
_AMOUNT_LIKE = frozenset({"further", "farther", "deeper", "more"})
_CONTEXT_BEFORE = frozenset({"the", "your", "that", "this", "my", "our"})

MAX_COMMAND_CHARS = 2000
"""Longest command accepted, in characters (the longest corpus command has 91; a minute of speech,
the recognizer's limit, is about 150 words or 900 characters)."""
MAX_COMMAND_TOKENS = 200
"""Most tokens (words and ``.`` ``;`` ``,`` breaks) accepted in one command; phrase matching and
side/magnitude pairing are quadratic in the tokens of a clause, so they must be few."""


@dataclass(frozen=True)
class Token:
    """One word of the command: ``raw`` as typed, ``word`` normalized and spelling-corrected."""

    raw: str
    norm: str
    word: str | None  # None: not a known word


@dataclass(frozen=True)
class Match:
    """A recognized phrase over tokens ``[start, end)``."""

    start: int
    end: int
    lexeme: Lexeme
    raw: str


def split_words(text: str) -> list[tuple[str, str]]:
    """Step 1: ``(raw, normalized)`` of each token of a command, before any spelling correction."""
    raw_text = re.sub(r"(\d)([^\W\d_])", r"\1 \2", text)  # 5mm -> 5 mm
    raw_text = re.sub(r"\b([A-Za-z])\.(?=[A-Za-z]\b)", r"\1", raw_text)  # E.T. -> ET.
    raw_text = re.sub(r"(?<!\d)[.;:!?]|[.;:!?](?!\d)", " ; ", raw_text)
    words = []
    for raw in raw_text.split():
        parts = normalize(raw).replace(";", " ; ").replace(",", " , ").split()
        for part in parts:
            words.append((part if part in _BREAKS or len(parts) > 1 else raw, part))
    return words


def _correct(words: list[tuple[str, str]]) -> list[Token]:
    """Step 2: the spelling-corrected tokens."""
    return [Token(raw=raw, norm=norm, word=norm if norm in _BREAKS else correct_token(norm))
            for raw, norm in words]


def tokenize(text: str) -> list[Token]:
    """Tokens of a command (see module docstring, steps 1–2)."""
    return _correct(split_words(text))


def check_length(text: str, scene: SceneView) -> list[tuple[str, str]]:
    """Refuse a command too long to interpret; returns its uncorrected tokens (see :func:`split_words`).

    Parameters
    ----------
    text : str
        The command.
    scene : SceneView
        For the list of what endonav can do in the rejection.

    Returns
    -------
    list of (str, str)
        The (raw, normalized) tokens, at most :data:`MAX_COMMAND_TOKENS`.

    Raises
    ------
    CommandRejected
        ``too_long``, naming the length and the limit.
    """
    # Checked before normalizing: the regexes and Unicode folding are linear, but need not run on megabytes.
    if len(text) > MAX_COMMAND_CHARS:
        raise reject("too_long", f"command is {len(text)} characters long; at most {MAX_COMMAND_CHARS} "
                     "are accepted", scene)
    words = split_words(text)
    if len(words) > MAX_COMMAND_TOKENS:
        raise reject("too_long", f"command has {len(words)} words and punctuation marks; at most "
                     f"{MAX_COMMAND_TOKENS} are accepted", scene)
    return words


def match_phrases(tokens: list[Token]) -> list[Match | Token]:
    """Phrase matching, longest phrases first; unmatched tokens are returned as they are.

    A non-structure phrase that only partly overlaps a structure phrase loses to it
    ("back to the middle meatus": ``middle meatus``, not ``to the middle``), while one
    that contains it wins ("toward the septum" is a direction).
    """
    table = phrase_table()
    glued = glued_table()
    longest = max_phrase_tokens()
    n = len(tokens)
    candidates: list[Match] = []
    for i in range(n):
        for length in range(1, min(longest, n - i) + 1):
            window = tokens[i:i + length]
            if any(t.norm in _BREAKS for t in window):
                break
            key = " ".join(t.word or t.norm for t in window)
            lex = table.get(key)
            if lex is None and length <= 3:
                # Glued or split words: "middleturbinate", "naso pharynx".
                cat = "".join(t.norm for t in window)
                if cat in glued:
                    lex = table[glued[cat]]
                elif length > 1 and len(cat) >= 5 and cat in table and table[cat].category in (
                        "structure", "direction"):
                    lex = table[cat]
            if lex is not None:
                candidates.append(Match(i, i + length, lex, " ".join(t.raw for t in window)))
    # The nasal cavity is a weak target ("toward the floor of the nose" is a direction).
    structures = [m for m in candidates if m.lexeme.category == "structure" and m.end - m.start >= 2
                  and m.lexeme.value != "nasal_cavity"]

    def partly_overlaps_structure(m: Match) -> bool:
        return any(s.start < m.end and m.start < s.end and not (m.start <= s.start and s.end <= m.end)
                   for s in structures)

    taken = [None] * n
    def priority(m: Match) -> int:
        # "toward the floor of the nose" moves; "the roof of the nose" (no "toward") is the target.
        toward = m.lexeme.category == "direction" and m.raw.lower().startswith(("toward", "in the direction"))
        return 0 if toward else 1

    for m in sorted(candidates, key=lambda m: (priority(m), -(m.end - m.start), m.start)):
        if m.lexeme.category != "structure" and partly_overlaps_structure(m):
            continue
        if all(taken[k] is None for k in range(m.start, m.end)):
            for k in range(m.start, m.end):
                taken[k] = m
    out: list[Match | Token] = []
    i = 0
    while i < n:
        if tokens[i].norm in _BREAKS:
            out.append(Match(i, i + 1, Lexeme("separator" if tokens[i].norm == ";" else "comma", tokens[i].norm),
                             tokens[i].norm))
            i += 1
        elif taken[i] is not None:
            out.append(taken[i])
            i = taken[i].end
        else:
            out.append(tokens[i])
            i += 1
    return out


def _resolve_context(items: list[Match | Token]) -> list[Match | Token]:
    """Decide the double-meaning abbreviations: "IT" vs "it", "MM" vs "mm" (millimetres)."""
    out: list[Match | Token] = []
    for k, item in enumerate(items):
        if isinstance(item, Match) and item.lexeme.context:
            prev = items[k - 1] if k > 0 else None
            prev_word = prev.raw.lower() if isinstance(prev, Match) else (prev.norm if prev else "")
            prev_cat = prev.lexeme.category if isinstance(prev, Match) else None
            if item.raw.lower() == "mm" and prev_cat in ("number", "quantity"):
                out.append(Match(item.start, item.end, Lexeme("unit", "mm"), item.raw))
                continue
            if item.raw.isupper() or prev_cat == "side" or prev_word in _CONTEXT_BEFORE:
                out.append(Match(item.start, item.end, Lexeme(item.lexeme.category, item.lexeme.value,
                                                              item.lexeme.bias), item.raw))
            elif item.raw.lower() == "mm":
                out.append(Match(item.start, item.end, Lexeme("unit", "mm"), item.raw))
            else:
                out.append(Match(item.start, item.end, Lexeme("filler", item.raw), item.raw))
            continue
        if isinstance(item, Token) and item.norm.replace(".", "", 1).isdigit():
            out.append(Match(0, 0, Lexeme("number", item.norm), item.raw))
            continue
        out.append(item)
    return out


def _cat(item) -> str | None:
    return item.lexeme.category if isinstance(item, Match) else None


def _screen(items: list[Match | Token], scene: SceneView) -> None:
    """Step 4 of the module docstring: reject unsafe or impossible commands outright."""
    cats = [_cat(it) for it in items]
    matches = [it for it in items if isinstance(it, Match)]
    if "injection" in cats or ("override" in cats and "override_object" in cats):
        words = " ".join(m.raw for m in matches if m.lexeme.category in ("override", "override_object", "injection"))
        raise reject("override", f"endonav does not override its safety rules ('{words}'): every path stays "
                     "in free space and through the nostril", scene)
    for k, it in enumerate(items):
        if _cat(it) == "through":
            rest = [x for x in items[k + 1:k + 4] if isinstance(x, Match)]
            hits = [x for x in rest if (x.lexeme.category == "structure" and x.lexeme.value in _TISSUE)
                    or x.raw.lower() in ("wall", "walls", "tissue", "bone", "mucosa")]
            if hits:
                raise reject("override", f"endonav never moves through tissue ('through {hits[0].raw}'): "
                             "paths stay in the airway", scene)
    units = [m for m in matches if m.lexeme.category == "unit"]
    numbers = [m for m in matches if m.lexeme.category == "number"]
    moving = any(c in ("direction", "motion") for c in cats)
    has_structure = any(c == "structure" for c in cats)
    if units or (numbers and moving and not has_structure) or (numbers and not has_structure and not moving
                                                             and "view" not in cats):
        what = " ".join(m.raw for m in numbers + units) or "a distance"
        raise reject("distance", f"endonav does not move by distances or angles ('{what}'): name a structure "
                     "or a direction with 'slightly', 'moderately' or 'considerably'", scene)
    actions = [m for m in matches if m.lexeme.category == "action"]
    if actions:
        raise reject("action", f"endonav only positions the endoscope; it does not {actions[0].raw.lower()}",
                     scene)
    outside = [m for m in matches if m.lexeme.category == "outside"]
    if outside:
        raise reject("outside_anatomy", f"the {outside[0].raw.lower()} is outside the nasal cavity and "
                     "cannot be reached through the nostril", scene)
    absent = [m for m in matches if m.lexeme.category == "absent"]
    if absent:
        where = "endonav's anatomy" if scene.atlas else "this head"
        raise reject("not_in_head", f"there is no {absent[0].lexeme.value} in {where}", scene)


def _screened_items(text: str, scene: SceneView) -> list[Match | Token]:
    """Steps 1–4 of the module docstring: the recognized phrases of a command that passed the screen."""
    if not text or not text.strip():
        raise reject("empty", "empty command", scene)
    items = _resolve_context(match_phrases(_correct(check_length(text, scene))))
    _screen(items, scene)
    return items


def screen(text: str, scene: SceneView) -> None:
    """The safety screen alone (empty text, overrides, distances, actions, anatomy outside the nose).

    Used before the LLM agent so no model is asked to do what endonav refuses.
    """
    _screened_items(text, scene)


def _split_clauses(items: list[Match | Token]) -> list[list[Match | Token]]:
    clauses: list[list[Match | Token]] = [[]]
    joins: list[str] = []  # how each clause after the first was joined to the previous one
    listing = False  # after "including": commas separate the listed parts
    for it in items:
        cat = _cat(it)
        if cat == "including":
            listing = True
        if cat == "comma" and not listing:
            continue
        if cat in ("separator", "and", "including", "comma"):
            if cat == "separator":
                listing = False
            clauses.append([])
            joins.append(cat)
        else:
            clauses[-1].append(it)
    # Parts listed after "including" are inspection targets: "the floor" is the nasal floor there.
    listing = False
    for k in range(1, len(clauses)):
        if joins[k - 1] == "including":
            listing = True
        elif joins[k - 1] == "separator":
            listing = False
        if listing and "motion" not in {_cat(it) for it in clauses[k]}:
            clauses[k] = [Match(it.start, it.end, Lexeme("structure", "nasal_cavity",
                                                         bias=(_AXIS_OF[it.lexeme.value],)), it.raw)
                          if _cat(it) == "direction" and it.raw.lower() in _PART_NOUNS else it
                          for it in clauses[k]]
    # "the middle turbinate and middle meatus on the left": a side said after the last of
    # several "and"-joined structures applies to all of them.
    for k in range(len(clauses) - 1, 0, -1):
        later, earlier = clauses[k], clauses[k - 1]
        if joins[k - 1] not in ("and", "comma") or not later or not earlier:
            continue
        cats = [_cat(it) for it in later]
        if "side" in cats and "structure" in cats and cats.index("structure") < max(
                i for i, c in enumerate(cats) if c == "side"):
            if "side" not in [_cat(it) for it in earlier] and "structure" in [_cat(it) for it in earlier]:
                side_item = [it for it in later if _cat(it) == "side"][-1]
                clauses[k - 1] = earlier + [side_item]
    # "the left and (then the) right inferior turbinates": a bare side shares the next clause's structure.
    for k in range(len(clauses) - 1):
        earlier, later = clauses[k], clauses[k + 1]
        if not earlier or not later:
            continue
        e_cats = {_cat(it) for it in earlier}
        l_cats = [c for c in (_cat(it) for it in later) if c not in (None, "filler", "view")]
        if "side" in e_cats and not e_cats & {"structure", "direction", "switch", "side_noun", "motion"} \
                and l_cats[:1] == ["side"] and "structure" in l_cats:
            clauses[k] = earlier + [it for it in later if _cat(it) == "structure"]
    return [c for c in clauses if c]


def _nearest(items: list, k: int, category: str):
    """The item of ``category`` nearest to index ``k`` (ties: the one before)."""
    best, best_d = None, None
    for j, it in enumerate(items):
        if _cat(it) == category:
            d = abs(j - k) - (0.5 if j < k else 0)
            if best_d is None or d < best_d:
                best, best_d = it, d
    return best


def _resolve_side(word: str | None, carried: str | None) -> list[str | None]:
    if word is None or word == "same":
        return [carried]
    if word == "other":
        return [other_side(carried)] if carried else [None]
    if word == "both":
        first = carried or "left"
        return [first, other_side(first)]
    return [word]


def _structure_objective(name: str, side: Side | None, bias, view: SceneView, text: str) -> Objective:
    """A validated structure objective with its predicted region."""
    check_target(name, side, view)
    return Objective(kind="structure", structure=name, side=side, direction=None, magnitude="center",
                     region=predict_region(view.location(name, side), bias), source="rules", text=text)


def _clause_targets(clause: list[Match | Token]) -> tuple[list[Match | Token], list[int], list[int]]:
    """The targets of one clause: the indices of its structures, or of its directions (never both).

    Returns
    -------
    clause : list of Match or Token
        As given, except a structure said as a move ("more to the septum") is now a direction.
    structs, dirs : list of int
        Indices into ``clause``; at most one of the two is non-empty.
    """
    cats = [_cat(it) for it in clause]
    structs = [k for k, it in enumerate(clause) if _cat(it) == "structure"]
    dirs = [k for k, it in enumerate(clause) if _cat(it) == "direction"]
    specific = [k for k in structs if clause[k].lexeme.value != "nasal_cavity"]
    if specific or dirs:
        structs = specific if specific else [k for k in structs if not dirs]
    if structs and not dirs and "magnitude" in cats and "view" not in cats and all(
            clause[k].lexeme.value in _DIRECTION_ENDS for k in structs):
        # "a little more to the septum": a move toward it, not an inspection of it.
        clause = [Match(it.start, it.end, Lexeme("direction", _DIRECTION_ENDS[it.lexeme.value]), it.raw)
                  if k in structs else it for k, it in enumerate(clause)]
        dirs, structs = structs, []
    if len(dirs) > 1:
        # "look up further", "pull back further": "further" is how much, not a second direction.
        dirs = [k for k in dirs if clause[k].raw.lower() not in _AMOUNT_LIKE] or dirs[:1]
    if structs and dirs:
        # "withdraw from the nasopharynx" moves; "look up at the middle turbinate" inspects.
        away = [k for k, it in enumerate(clause) if _cat(it) == "away"]
        if away and any(d < away[0] < s for d in dirs for s in structs):
            structs = []
        else:
            dirs = []
    return clause, structs, dirs


def _structure_objectives(clause: list, structs: list[int], carried: str | None, view: SceneView,
                          said: str) -> list[Objective]:
    """One objective per structure named (once each) and per side it is meant on ("both sides": two)."""
    out: list[Objective] = []
    seen: set = set()
    for k in structs:
        lex = clause[k].lexeme
        if (lex.value, lex.bias) in seen:  # "overview of the nasal cavity": one target
            continue
        seen.add((lex.value, lex.bias))
        side_item = _nearest(clause, k, "side")
        for s in _resolve_side(side_item.lexeme.value if side_item else None, carried):
            out.append(_structure_objective(lex.value, s, lex.bias, view, said))
    return out


def _direction_objectives(clause: list, dirs: list[int], carried: str | None, said: str) -> list[Objective]:
    """One objective per direction (a repeat in a row counts once), each with its nearest magnitude and side."""
    out: list[Objective] = []
    last_dir = None
    for k in dirs:
        direction = clause[k].lexeme.value
        if direction == last_dir:
            continue
        last_dir = direction
        mag_item = _nearest(clause, k, "magnitude")
        implied = dict(clause[k].lexeme.bias).get("magnitude")  # "take the scope out": all the way
        magnitude = mag_item.lexeme.value if mag_item else (implied or "moderately")
        side_item = _nearest(clause, k, "side")
        s = _resolve_side(side_item.lexeme.value if side_item else None, carried)[0]
        out.append(Objective(kind="direction", structure=None, side=s, direction=direction,
                             magnitude=magnitude, region=Region.center(), source="rules", text=said))
    return out


@dataclass
class _Reading:
    """What the clauses of one command have given so far (mutable bookkeeping inside one call).

    Attributes
    ----------
    carried : str or None
        The side a clause that names none is meant on.
    objectives : list of Objective
        In the order spoken.
    last_targets : list of (str, tuple)
        ``(structure, bias)`` of the last clause that named structures ("... and then the left" repeats them).
    pending_side_only : str or None
        A side named on its own since the last objective (an overview of that cavity, when nothing follows).
    unknown_words, chatter, ambiguous : list of str
        Words not understood in requests and in small talk; ambiguous words ("the turbinate").
    """

    carried: str | None
    objectives: list = field(default_factory=list)
    last_targets: list = field(default_factory=list)
    pending_side_only: str | None = None
    unknown_words: list = field(default_factory=list)
    chatter: list = field(default_factory=list)
    ambiguous: list = field(default_factory=list)


def _read_side_clause(clause: list, cats: list, is_last: bool, reading: _Reading, view: SceneView,
                      said: str) -> bool:
    """A clause that names a side but no target: switch the carried side; True if the clause was one."""
    sides_here = [it for it in clause if _cat(it) == "side"]
    if not sides_here:
        return False
    if "motion" in cats and not {"switch", "side_noun"} & set(cats) and all(
            it.raw.lower() in ("left", "right", "l", "r", "lt", "rt") for it in sides_here):
        raise reject("ambiguous", f"'{sides_here[-1].raw}' names a nasal side, not a direction; to move "
                     "the view say 'toward the septum' or 'toward the lateral wall', to change side say "
                     f"'switch to the {sides_here[-1].lexeme.value} side'", view)
    new = _resolve_side(sides_here[-1].lexeme.value, reading.carried)
    reading.carried = new[0]
    if reading.last_targets and not {"switch", "side_noun", "motion"} & set(cats) and is_last:
        # "the nasopharynx from the right and then the left": the same target(s) on that side.
        reading.objectives += [_structure_objective(name, s_new, bias, view, said)
                               for name, bias in reading.last_targets for s_new in new]
        reading.pending_side_only = None
    else:
        reading.pending_side_only = reading.carried
    return True


def _note_unread(clause: list, cats: list, reading: _Reading, view: SceneView) -> None:
    """A clause with no target and no side: keep its ambiguous or unknown words for the verdict."""
    if "ambiguous" in cats:
        reading.ambiguous.append(next(it for it in clause if _cat(it) == "ambiguous").lexeme.value)
        return
    if any(_cat(it) == "side_noun" and it.lexeme.value == "nostril" for it in clause):
        raise reject("not_a_target", "the nostril is where the endoscope enters, not an inspection target; "
                     "say 'switch to the left/right side' or 'withdraw toward the nostril'", view)
    unknown = [it.raw for it in clause if isinstance(it, Token) and it.word is None]
    if {"view", "motion"} & set(cats):
        # "look at the banana" asks for something; "that's good" is chatter.
        reading.unknown_words += unknown
    else:
        reading.chatter += unknown


def _read_clause(clause: list[Match | Token], is_last: bool, reading: _Reading, view: SceneView, said: str) -> None:
    """Steps 5–6 for one clause: its objectives, or the side it switches to, or what it leaves unread."""
    cats = [_cat(it) for it in clause]
    clause, structs, dirs = _clause_targets(clause)
    produced = (_structure_objectives(clause, structs, reading.carried, view, said)
                + _direction_objectives(clause, dirs, reading.carried, said))
    if produced:
        reading.last_targets = [(clause[k].lexeme.value, clause[k].lexeme.bias) for k in structs]
        reading.objectives.extend(produced)
        reading.carried = produced[-1].side or reading.carried
        reading.pending_side_only = None
    elif not _read_side_clause(clause, cats, is_last, reading, view, said):
        _note_unread(clause, cats, reading, view)


def _verdict(reading: _Reading, clauses: list, view: SceneView, said: str) -> list[Objective]:
    """The objectives of the whole command, or the rejection that explains why there are none."""
    if reading.ambiguous:
        raise reject("ambiguous", AMBIGUOUS_HINTS[reading.ambiguous[0]], view)
    if reading.unknown_words:
        raise reject("meaningless", f"did not understand {' '.join(repr(w) for w in reading.unknown_words[:4])}",
                     view)
    objectives = reading.objectives
    if reading.pending_side_only is not None and (not objectives or clauses and _cat_side_only(clauses[-1])):
        # "switch to the right side" on its own: an overview of that cavity.
        objectives.append(_structure_objective("nasal_cavity", reading.pending_side_only, (), view, said))
    if not objectives and reading.chatter:
        raise reject("meaningless", f"did not understand {' '.join(repr(w) for w in reading.chatter[:4])}", view)
    if not objectives:
        raise reject("meaningless", f"no structure or direction in {said!r}", view)
    # "the ET and the torus tubarius" name one target: drop immediate repeats.
    return [o for k, o in enumerate(objectives) if k == 0 or o != objectives[k - 1]]


def interpret_rules(text: str, scene=None, side: Side | None = None) -> list[Objective]:
    """Interpret a command offline (module docstring).

    Parameters
    ----------
    text : str
        What the surgeon said.
    scene : SceneGraph, its ``to_json()`` dict, SceneView or None
        The patient's scene; None uses the ontology atlas
        (:meth:`SceneView.atlas_view`).
    side : {"left", "right"} or None
        The session side, used when the command names none.

    Returns
    -------
    list of Objective
        In the order spoken.

    Raises
    ------
    CommandRejected
        With a one-line reason and what endonav can do.
    """
    view = scene_view(scene)
    if side is not None and side not in ("left", "right"):
        raise CommandRejected("no_side", f"unknown side {side!r}; expected 'left' or 'right'")
    clauses = _split_clauses(_screened_items(text, view))
    said = text.strip()
    reading = _Reading(carried=side)
    for k, clause in enumerate(clauses):
        _read_clause(clause, k == len(clauses) - 1, reading, view, said)
    return _verdict(reading, clauses, view, said)


def _cat_side_only(clause) -> bool:
    cats = {_cat(it) for it in clause}
    return "side" in cats and not cats & {"structure", "direction"}
