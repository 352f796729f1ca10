"""Acceptance: the offline interpreter gets >= 97 % of the command corpus exactly right."""

from __future__ import annotations

import collections

from tests.command.corpus_check import load_corpus, run_entry

CATEGORIES = {"empty", "meaningless", "outside_anatomy", "not_in_head", "not_a_target", "action", "distance", "override",
              "ambiguous", "no_side"}


def test_corpus_accuracy():
    corpus = load_corpus()
    assert len(corpus) >= 150
    wrong = []
    for entry in corpus:
        got = run_entry(entry)
        if got != entry["expect"]:
            wrong.append(f"{entry['text']!r}: expected {entry['expect']!r}, got {got!r}")
    accuracy = 1 - len(wrong) / len(corpus)
    print(f"\ncorpus: {len(corpus) - len(wrong)}/{len(corpus)} exactly right ({100 * accuracy:.1f} %)")
    for w in wrong:
        print("  wrong:", w)
    assert accuracy >= 0.97, "\n".join(wrong)


def test_corpus_covers_every_category():
    corpus = load_corpus()
    rejected = collections.Counter(e["expect"].split()[1] for e in corpus if e["expect"].startswith("reject"))
    assert set(rejected) == CATEGORIES
    kinds = " ".join(e["expect"] for e in corpus)
    for direction in ("entry", "nasopharynx", "lateral", "septal", "roof", "floor"):
        assert f"D {direction} " in kinds
    for magnitude in ("slightly", "moderately", "considerably"):
        assert f" {magnitude} " in kinds
    assert sum(";" in e["expect"] for e in corpus) >= 15  # chained commands
