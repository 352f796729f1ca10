"""Run every benchmark in this folder, one after another (``make bench``).

Each ``bench_*.py`` prints its own table and appends or rewrites its section
of ``docs/benchmarks.md``; ``bench_exam.py`` runs on the demo head only here
(``python benchmarks/bench_exam.py`` alone for all result heads).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).parent
EXTRA_ARGS = {"bench_exam.py": ["--heads", "demo", "--write", ""]}


def main() -> int:
    failed = []
    for script in sorted(HERE.glob("bench_*.py")):
        print(f"\n### {script.name}", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call([sys.executable, str(script), *EXTRA_ARGS.get(script.name, [])])
        print(f"### {script.name}: exit {rc}, {time.perf_counter() - t0:.0f} s", flush=True)
        if rc:
            failed.append(script.name)
    if failed:
        print("failed: " + ", ".join(failed))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
