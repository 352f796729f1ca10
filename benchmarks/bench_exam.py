"""Full examinations on several heads: coverage, upper bound, planning and execution times.

Runs the built-in three-pass examination on both sides of each head, prints
Table II/III-style tables and writes them, side by side with the paper's
numbers, to ``docs/results.md``.

    python benchmarks/bench_exam.py                 # demo head and phantom seeds 1–3
    python benchmarks/bench_exam.py --heads demo    # one head
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from endonav.anatomy.head import resolve_head
from endonav.evaluation.report import EVALUATED, markdown_table
from endonav.exam.run import run_exam

PAPER_MEAN = {  # paper Table II, mean ± SD over 3 specimens × 2 sides
    "nasal_cavity": "71.78 ± 3.26", "middle_turbinate": "65.45 ± 12.66", "middle_meatus": "62.05 ± 10.66",
    "inferior_turbinate": "65.00 ± 11.00", "eustachian_tube": "67.13 ± 18.42", "nasopharynx": "60.95 ± 5.61",
}
PAPER_PLANNING_S = "17, 14 and 23 s per pass (passes 1–3)"


def machine() -> str:
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor()
    import os

    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


NOTES_HEADING = "## Reading the tables"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--heads", default="demo,phantom:1,phantom:2,phantom:3")
    ap.add_argument("--out", default="out/results")
    ap.add_argument("--write", default="docs/results.md", help="Markdown file to write ('' for none)")
    args = ap.parse_args(argv)
    heads = [h.strip() for h in args.heads.split(",") if h.strip()]
    results = {}
    for head in heads:
        t0 = time.perf_counter()
        anatomy = resolve_head(head)
        out = Path(args.out) / head.replace(":", "_")
        print(f"== {head}", flush=True)
        state = run_exam(anatomy, head, out, resume=True, progress=lambda m: print("  " + m, flush=True))
        results[head] = state
        print(f"   {time.perf_counter() - t0:.0f} s wall", flush=True)

    cov_header = ["Structure"] + [f"{h} {s[0].upper()}" for h in heads for s in ("left", "right")] + \
        ["Mean ± SD", "Cov./bound mean", "Paper mean"]
    cov_rows = []
    all_ok = True
    for name in EVALUATED:
        vals, rel = [], []
        row = [name.replace("_", " ")]
        for h in heads:
            for s in ("left", "right"):
                d = results[h]["sides"].get(s, {})
                c, ub = d.get("coverage", {}).get(name), d.get("upper_bound", {}).get(name)
                row.append("–" if c is None else f"{c:.1f} / {ub:.1f}" if ub else f"{c:.1f}")
                if c is not None:
                    vals.append(c)
                    if ub:
                        rel.append(100 * c / ub)
                    all_ok &= c >= 65 and (not ub or c >= 0.8 * ub)
        row += [f"{np.mean(vals):.1f} ± {np.std(vals):.1f}", f"{np.mean(rel):.0f} %" if rel else "–",
                PAPER_MEAN[name]]
        cov_rows.append(row)
    time_header = ["Head", "Side", "Pass", "Planning (s)", "Execution (s)", "Path (mm)", "Safe"]
    time_rows, planning, preparation = [], [], []
    for h in heads:
        for s, d in results[h]["sides"].items():
            if "preparation_s" in d:
                preparation.append(d["preparation_s"])
            for p in d["passes"]:
                planning.append(p["planning_s"])
                time_rows.append([h, s, p["name"], f"{p['planning_s']:.2f}", f"{p['execution_s']:.1f}",
                                  f"{p['path_length_mm']:.0f}", "yes" if p["safety"]["ok"] else "NO"])
    print(markdown_table(cov_header, cov_rows))
    print(markdown_table(time_header, time_rows))
    print(f"mean planning time per pass: {np.mean(planning):.2f} s; all coverage targets met: {all_ok}")
    if args.write:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
        text = [
            "# Examination results", "",
            f"Recorded {datetime.date.today().isoformat()} on {machine()}, commit `{rev}`, with "
            f"`python benchmarks/bench_exam.py --heads {args.heads}`.", "",
            "Coverage is the percentage of each structure's airway-facing surface samples (1 mm spacing) that the "
            "virtual endoscope observed, unoccluded and inside the aperture, along the executed trajectories "
            "(2 frames per second of simulated time, and the frame at each viewpoint). Cells read `coverage / visibility upper bound` (the union of "
            "every feasible pose on a 3 mm lattice of the reachable free space with its nostril-pivot "
            "orientations, and the examination's own poses). The paper's column is its Table II mean over three "
            "CT specimens (its coverage is against surgeon-registered surfaces, ours against phantom surfaces, so "
            "the comparison is of magnitude, not like for like).", "",
            "## Coverage by structure (%)", "", markdown_table(cov_header, cov_rows), "",
            f"All structures ≥ 65 % and ≥ 80 % of their upper bound: **{'yes' if all_ok else 'no'}**.", "",
            "## Planning and execution per pass", "", markdown_table(time_header, time_rows), "",
            f"Mean planning time per pass (interpretation + viewpoints + path + orientations + safety check): "
            f"**{np.mean(planning):.2f} s** (paper: {PAPER_PLANNING_S}). Execution time is the time-parameterized "
            "robot trajectory at 5 mm/s tip speed. Once per head and side, before its first pass, the free-space "
            "graph, the nostril shafts of the whole-airway lattice and the SDF are built (like the scene graph, "
            "they serve every later command): "
            + (f"{np.mean(preparation):.2f} s on average ({min(preparation):.2f}–{max(preparation):.2f} s), "
               "reported apart." if preparation else "not recorded in these runs."), "",
        ]
        out = Path(args.write)
        # The hand-written reading of the tables (from its heading on) outlives a re-run: it is kept.
        old = out.read_text() if out.exists() else ""
        kept = old[old.index(NOTES_HEADING):] if NOTES_HEADING in old else ""
        out.write_text("\n".join(text) + ("\n" + kept if kept else ""))
        Path(args.out, "results.json").write_text(json.dumps(results, indent=1))
        print(f"wrote {args.write}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
