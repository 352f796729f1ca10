"""Lexeme categories are one documented type: the table uses them, nothing else is accepted."""

from __future__ import annotations

import pytest

from endonav.command.lexicon import LEXEME_CATEGORIES, Lexeme, phrase_table


def test_every_category_in_the_phrase_table_is_a_declared_one():
    used = {lex.category for lex in phrase_table().values()}
    assert used <= LEXEME_CATEGORIES
    # the categories the chaining rules rely on are really produced by the table
    assert {"structure", "direction", "side", "and", "switch", "including", "filler"} <= used


def test_an_undeclared_category_is_refused():
    with pytest.raises(ValueError, match="unknown lexeme category 'toward'"):
        Lexeme("toward", "toward the")
