"""Benchmark: offline interpretation of very long words and very long commands (bounded work).

Times ``interpret(text)`` (rules agent, ontology atlas) on adversarial inputs: a
normal command followed by one 400-, 800- or 1600-letter word or 1200 random
letters, the worst commands still accepted (2000 characters of 20-letter random
words, the longest words that are still spell-checked; 199 tokens naming 50
targets) and a 100 kB command. The spelling cache is cleared before every
run, so each run pays for its own lookups. Besides the time it reports the work
of the misspelling matcher (deletion keys looked up, over all tokens) and the
peak Python memory of one run (tracemalloc).

Run: ``.venv/bin/python benchmarks/bench_interpret_bounds.py [--repeat 5]``; prints a markdown table.
"""

from __future__ import annotations

import argparse
import os
import platform
import random
import string
import time
import tracemalloc
from datetime import date
from statistics import median

from endonav.command import lexicon
from endonav.command.interpret import interpret
from endonav.command.rules import MAX_COMMAND_CHARS, MAX_COMMAND_TOKENS, split_words
from endonav.command.validate import CommandRejected

BASE = "inspect the left middle turbinate "


def _random_letters(n: int, seed: int = 0) -> str:
    rng = random.Random(seed)
    return "".join(rng.choice(string.ascii_lowercase) for _ in range(n))


def cases() -> list[tuple[str, str]]:
    """(label, command) pairs, the adversarial inputs of the module docstring."""
    width = lexicon.max_fuzzy_token()
    words, n = [], len(BASE)
    seed = 1
    while n + width + 1 <= MAX_COMMAND_CHARS:
        words.append(_random_letters(width, seed))
        n, seed = n + width + 1, seed + 1
    many = " and ".join(["left middle turbinate and right middle meatus"] * 25)  # 199 tokens, 50 targets
    chained = "inspect the left middle turbinate and then the middle meatus "
    return [
        ("normal command", BASE.strip()),
        ("+ 400 × 'a'", BASE + "a" * 400),
        ("+ 800 × 'a'", BASE + "a" * 800),
        ("+ 1600 × 'a'", BASE + "a" * 1600),
        ("+ 1200 random letters", BASE + _random_letters(1200)),
        (f"+ {len(words)} random {width}-letter words", BASE + " ".join(words)),
        ("25 × 'left middle turbinate and right middle meatus'", many),
        ("100 kB chained command", (chained * (100_000 // len(chained) + 1))[:100_000]),
    ]


def spelling_keys(text: str) -> int:
    """Deletion keys the spelling matcher looks up for the command (0 when it is refused first)."""
    if len(text) > MAX_COMMAND_CHARS:
        return 0
    words = split_words(text)
    if len(words) > MAX_COMMAND_TOKENS:
        return 0
    return sum(lexicon.spelling_lookup(norm).keys for _, norm in words)


def run_once(text: str) -> tuple[float, float, str]:
    """Wall and CPU seconds of one interpretation (cold spelling cache) and its outcome."""
    lexicon.correct_token.cache_clear()
    t, c = time.perf_counter(), time.process_time()
    try:
        outcome = f"{len(interpret(text, None, 'left'))} objective(s)"
    except CommandRejected as exc:
        outcome = f"refused: {exc.category}"
    return time.perf_counter() - t, time.process_time() - c, outcome


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs per input (median reported)")
    args = parser.parse_args()
    t0 = time.perf_counter()
    lexicon.load_tables()
    interpret("inspect the left middle turbinate")
    print(f"{date.today()}, {platform.machine()}, {platform.processor() or platform.node()}, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; start-up {time.perf_counter() - t0:.2f} s")
    print(f"limits: {MAX_COMMAND_CHARS} characters, {MAX_COMMAND_TOKENS} tokens; spelling lookup at most "
          f"{lexicon.max_lookup_keys()} keys per token of ≤ {lexicon.max_fuzzy_token()} letters")
    print("| input | characters | tokens | outcome | spelling keys | median ms | max CPU ms | peak MB |")
    print("|---|---:|---:|---|---:|---:|---:|---:|")
    for label, text in cases():
        runs = [run_once(text) for _ in range(args.repeat)]
        lexicon.correct_token.cache_clear()
        tracemalloc.start()
        run_once(text)
        peak = tracemalloc.get_traced_memory()[1] / 1e6
        tracemalloc.stop()
        tokens = len(split_words(text))
        print(f"| {label} | {len(text)} | {tokens} | {runs[0][2]} | {spelling_keys(text)} "
              f"| {1e3 * median(r[0] for r in runs):.2f} | {1e3 * max(r[1] for r in runs):.2f} | {peak:.2f} |",
              flush=True)


if __name__ == "__main__":
    main()
