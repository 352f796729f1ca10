"""Benchmark: offline command interpretation time per command, after start-up.

Runs every command of tests/command/corpus.yaml through ``interpret`` (rules agent,
ontology atlas; then against the demo phantom's scene graph) and prints a table of
wall-clock times, plus the largest CPU time (the shared machine's scheduler adds
multi-millisecond wall-clock outliers that are not interpreter work).
Usage: ``.venv/bin/python benchmarks/bench_command.py``
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for tests.command.corpus_check

t0 = time.perf_counter()
from endonav.command.interpret import interpret, scene_view  # noqa: E402
from endonav.errors import EndoNavError  # noqa: E402


def run(corpus: list[dict], scene, label: str) -> None:
    times, cpu = [], []
    for entry in corpus:
        t, c = time.perf_counter(), time.process_time()
        try:
            interpret(entry["text"], scene, entry.get("side"))
        except EndoNavError:
            pass
        times.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
    times.sort()
    p95 = times[int(0.95 * (len(times) - 1))]
    print(f"| {label:<34} | {len(times):>8} | {statistics.mean(times):8.2f} | {statistics.median(times):8.2f} "
          f"| {p95:8.2f} | {times[-1]:8.2f} | {max(cpu):8.2f} |")


def main() -> None:
    interpret("inspekt the left midle turbinate", None, "left")  # start-up: phrase table, spelling index
    startup = (time.perf_counter() - t0) * 1e3
    print(f"start-up (import + first command): {startup:.0f} ms")
    from tests.command.corpus_check import load_corpus  # after the timing: reading YAML is not start-up

    corpus = load_corpus()
    print("| scene                              | commands | mean ms  | median ms| p95 ms   | max ms   | max CPU ms |")
    print("|------------------------------------|----------|----------|----------|----------|----------|------------|")
    run(corpus, None, "ontology atlas (no --head)")
    if "--no-phantom" not in sys.argv:
        from endonav.anatomy.phantom import generate_phantom
        from endonav.scene.graph import build_scene_graph

        view = scene_view(build_scene_graph(generate_phantom(0)))
        run(corpus, view, "demo phantom scene graph")


if __name__ == "__main__":
    main()
