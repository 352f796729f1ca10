"""Bounded work per command: very long words and very long commands (security issue, row 3).

The bounds are on work, not time: deletion keys the misspelling matcher looks
up and candidate words it compares, and whether a refused command reaches the
matcher at all.
"""

from __future__ import annotations

import io
import json
import random
import string

import pytest

from endonav.cli.main import main
from endonav.command import lexicon, rules
from endonav.command.interpret import interpret
from endonav.command.lexicon import (
    correct_token,
    max_fuzzy_token,
    max_lookup_keys,
    osa_distance,
    spelling_lookup,
)
from endonav.command.rules import MAX_COMMAND_CHARS, MAX_COMMAND_TOKENS, screen
from endonav.command.validate import CommandRejected, SceneView
from endonav.errors import EndoNavError

BASE = "inspect the left middle turbinate"
KEY_BOUND = 250  # a fixed number: fails if the per-token bound grows (it is 211 for 20-letter tokens)
CANDIDATE_BOUND = 32


def _random_letters(n: int, seed: int = 0) -> str:
    rng = random.Random(seed)
    return "".join(rng.choice(string.ascii_lowercase) for _ in range(n))


@pytest.fixture
def lookups(monkeypatch):
    """Every :func:`spelling_lookup` made while interpreting (the spelling cache is emptied first)."""
    seen = []

    def recording(token):
        out = spelling_lookup(token)
        seen.append(out)
        return out

    correct_token.cache_clear()
    monkeypatch.setattr(lexicon, "spelling_lookup", recording)
    yield seen
    correct_token.cache_clear()


def test_per_token_bound_is_small():
    assert max_fuzzy_token() == lexicon.longest_fuzzy_word() + 2
    assert max_lookup_keys() <= KEY_BOUND


@pytest.mark.parametrize("token", ["a" * 1600, _random_letters(1200), _random_letters(400, 3), "a" * 400])
def test_long_word_examines_nothing(token):
    out = spelling_lookup(token)
    assert out.word is None and out.keys == 0 and out.candidates == ()


@pytest.mark.parametrize("token", [_random_letters(n, n) for n in range(5, 21)]
                         + ["salpingopharyngealxy", "turbinte", "ouwards", "nasopharyngael", "eustacian"])
def test_lookup_work_is_bounded(token):
    out = spelling_lookup(token)
    assert 0 < out.keys <= max_lookup_keys() <= KEY_BOUND
    assert len(out.candidates) <= CANDIDATE_BOUND


def test_length_cut_is_exact():
    # 20 letters, 2 edits from the longest word: still corrected; 21 letters, 3 edits: cannot be.
    longest = max((w for w in lexicon.vocabulary() if not w.isdigit()), key=len)
    assert len(longest) == lexicon.longest_fuzzy_word()
    assert correct_token(longest + "xy") == longest
    assert spelling_lookup(longest + "xyz") == lexicon.SpellingLookup(None)
    assert osa_distance(longest + "xyz", longest) == 3


def test_spelling_results_unchanged():
    assert correct_token("turbinte") == "turbinate"
    assert correct_token("nasopharyngael") == "nasopharyngeal"
    assert correct_token("middel") == "middle"
    assert correct_token("light") == "light" and correct_token("xyzzy") is None
    assert spelling_lookup("turbinte").word == correct_token("turbinte")


@pytest.mark.parametrize("word", ["a" * 400, "a" * 800, "a" * 1600, _random_letters(1200)])
def test_command_with_long_word_is_answered_without_fuzzy_work(word, lookups):
    (o,) = interpret(f"{BASE} {word}")
    assert o.describe() == "inspect the left middle turbinate"
    assert sum(x.keys for x in lookups) == 0 and not any(x.candidates for x in lookups)


def test_worst_accepted_command_work_is_bounded(lookups):
    # The most spell-checking one command can ask for: as many longest still-checked words as fit.
    width = max_fuzzy_token()
    words = [_random_letters(width, seed) for seed in range(MAX_COMMAND_CHARS // (width + 1) - 2)]
    text = f"{BASE} {' '.join(words)}"
    assert len(text) <= MAX_COMMAND_CHARS
    assert interpret(text)[0].structure == "middle_turbinate"
    assert len(words) <= len(lookups) <= MAX_COMMAND_TOKENS  # every random word was looked up
    assert sum(x.keys for x in lookups) <= MAX_COMMAND_TOKENS * KEY_BOUND
    assert sum(len(x.candidates) for x in lookups) <= MAX_COMMAND_TOKENS * CANDIDATE_BOUND


def _hundred_kb() -> str:
    chained = "inspect the left middle turbinate and then the middle meatus "
    return (chained * (100_000 // len(chained) + 1))[:100_000]


def test_100kb_command_refused_in_one_line(lookups):
    with pytest.raises(CommandRejected) as exc:
        interpret(_hundred_kb())
    assert isinstance(exc.value, EndoNavError) and exc.value.category == "too_long"
    msg = str(exc.value)
    assert "\n" not in msg
    assert exc.value.reason == f"command is 100000 characters long; at most {MAX_COMMAND_CHARS} are accepted"
    assert lookups == []  # refused before any word is looked up


def test_too_many_tokens_refused(lookups):
    text = "up " * (MAX_COMMAND_TOKENS + 1)
    assert len(text) <= MAX_COMMAND_CHARS
    with pytest.raises(CommandRejected) as exc:
        interpret(text)
    assert exc.value.category == "too_long" and "\n" not in str(exc.value)
    assert f"has {MAX_COMMAND_TOKENS + 1} words" in exc.value.reason
    assert f"at most {MAX_COMMAND_TOKENS} are accepted" in exc.value.reason
    assert lookups == []


def test_limits_are_inclusive():
    text = BASE + " " + "and then up " * ((MAX_COMMAND_TOKENS - 5) // 3)
    assert len(rules.split_words(text)) <= MAX_COMMAND_TOKENS
    assert interpret(text)[-1].direction == "roof"
    padded = BASE.ljust(MAX_COMMAND_CHARS)
    assert interpret(padded)[0].structure == "middle_turbinate"
    with pytest.raises(CommandRejected, match=f"is {MAX_COMMAND_CHARS + 1} characters long"):
        interpret(padded + " ")


def test_llm_screen_refuses_long_commands_first():
    with pytest.raises(CommandRejected) as exc:
        screen(_hundred_kb(), SceneView.atlas_view())
    assert exc.value.category == "too_long"


def test_cli_long_command_exit_2(capsys):
    assert main(["interpret", _hundred_kb(), "--side", "left"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: command is 100000 characters long; at most ")
    assert err.count("\n") == 1 and "Traceback" not in err


def test_cli_long_word_answered(capsys):
    assert main(["interpret", f"{BASE} {'a' * 1600}", "--json"]) == 0
    (o,) = json.loads(capsys.readouterr().out)
    assert o["structure"] == "middle_turbinate" and o["side"] == "left"


def test_cli_batch_long_line_is_an_error_line(capsys, monkeypatch):
    monkeypatch.setattr("sys.stdin", io.StringIO(_hundred_kb() + "\nlook up\n"))
    assert main(["interpret", "-", "--side", "left", "--json"]) == 0
    first, second = (json.loads(x) for x in capsys.readouterr().out.splitlines())
    assert "at most" in first["error"] and second["objectives"][0]["direction"] == "roof"
