"""Full examinations on several heads and scopes: coverage, upper bound, planning, execution and contact.

Runs the built-in three-pass examination on both sides of each head with each
scope of the catalogue, under the tissue-aware safety model (planning on the
tissue view, execution with contact monitoring), prints per-scope tables and
writes them, side by side with the paper's numbers, to ``docs/results.md``.
A pass that cannot be done is recorded as refused or failed (with its stage
and reason) and the examination goes on; each head × scope is written to its
own folder with ``resume=True``, so an interrupted run keeps what was done.

    python benchmarks/bench_exam.py                          # demo + phantom seeds 1–3 × 4.0/0, 2.7/0, 4.0/30
    python benchmarks/bench_exam.py --heads demo --scopes 2.7/0
    python benchmarks/bench_exam.py --heads-for 4.0/30=demo,phantom:1   # fewer heads for one scope
    python benchmarks/bench_exam.py --no-upper-bound-for 2.7/0          # skip the bound for one scope
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from endonav.anatomy.head import resolve_head
from endonav.endoscope.catalogue import scope_from_spec
from endonav.errors import EndoNavError
from endonav.evaluation.report import EVALUATED, markdown_table
from endonav.exam.run import ExamConfig, run_exam
from endonav.exam.state import pass_status

PAPER_MEAN = {  # paper Table II, mean ± SD over 3 specimens × 2 sides
    "nasal_cavity": "71.78 ± 3.26", "middle_turbinate": "65.45 ± 12.66", "middle_meatus": "62.05 ± 10.66",
    "inferior_turbinate": "65.00 ± 11.00", "eustachian_tube": "67.13 ± 18.42", "nasopharynx": "60.95 ± 5.61",
}
PAPER_PLANNING_S = "17, 14 and 23 s per pass (passes 1–3)"
PLANNING_TARGET_S, PLANNING_GOAL_S = 1.0, 0.3
BOUND_SHARE = 0.9  # coverage should reach this share of the visibility upper bound where both exist
SIDES = ("left", "right")
NOTES_HEADING = "## Reading the tables"


def machine() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor()
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def _split(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _dirname(text: str) -> str:
    return text.replace(":", "_").replace("/", "_")


def _num(v, fmt: str) -> str:
    return "–" if v is None else format(v, fmt)


def _short(text, n: int = 90) -> str:
    text = " ".join(str(text or "").split()).replace("|", "/")
    return text if len(text) <= n else text[: n - 1] + "…"


def _passes(state: dict | None):
    """``(side, record)`` of every recorded pass of an examination state."""
    for s, d in ((state or {}).get("sides") or {}).items():
        for p in d.get("passes", []):
            yield s, p


def run_one(anatomy, head: str, spec: str, out: Path, upper_bound: bool) -> tuple[dict | None, float, str | None]:
    """Run (or resume) one head × scope; returns (state or None, wall seconds of its first full run, error)."""
    wall_file = out / "wall.json"
    t0 = time.perf_counter()
    try:
        # The bound after each side's passes, not beside them: planning is timed with nothing else on its CPU.
        state = run_exam(anatomy, head, out, scope=scope_from_spec(spec), config=ExamConfig(upper_bound=upper_bound),
                         resume=True, bound_in_background=False, progress=lambda m: print(f"  [{time.perf_counter() - t0:6.1f} s] {m}", flush=True))
    except EndoNavError as exc:  # the whole run could not go on (not a refused pass: those are recorded)
        return None, time.perf_counter() - t0, str(exc).splitlines()[0]
    wall = time.perf_counter() - t0
    try:  # a resumed run took only what was left: keep the figure of the run that did the work
        saved = json.loads(wall_file.read_text())
        if saved.get("complete"):
            wall = saved["wall_s"]
        elif saved.get("wall_s"):
            wall += saved["wall_s"]
    except (OSError, ValueError, KeyError):
        pass
    wall_file.write_text(json.dumps({"wall_s": round(wall, 1), "complete": True}))
    return state, wall, None


def coverage_table(heads: list[str], runs: dict) -> tuple[list[str], list[list[str]], int, int]:
    """One scope's coverage by structure; returns header, rows, cells ≥ 90 % of the bound, cells with a bound."""
    header = ["Structure"] + [f"{h} {s[0].upper()}" for h in heads for s in SIDES] + \
        ["Mean ± SD", "Bound mean", "Cov./bound", "Paper mean"]
    rows, met, with_bound = [], 0, 0
    for name in EVALUATED:
        vals, bounds, rel = [], [], []
        row = [name.replace("_", " ")]
        for h in heads:
            state = runs[h]["state"]
            for s in SIDES:
                d = ((state or {}).get("sides") or {}).get(s, {})
                c, ub = d.get("coverage", {}).get(name), d.get("upper_bound", {}).get(name)
                row.append("–" if c is None else f"{c:.1f} / {ub:.1f}" if ub is not None else f"{c:.1f}")
                if c is not None:
                    vals.append(c)
                if ub is not None:
                    bounds.append(ub)
                if c is not None and ub:
                    with_bound += 1
                    rel.append(100 * c / ub)
                    met += c >= BOUND_SHARE * ub - 1e-9
        row += [f"{np.mean(vals):.1f} ± {np.std(vals):.1f}" if vals else "–",
                f"{np.mean(bounds):.1f}" if bounds else "–",
                f"{np.mean(rel):.0f} %" if rel else "–", PAPER_MEAN[name]]
        rows.append(row)
    return header, rows, met, with_bound


PASS_HEADER = ["Head", "Side", "Pass", "Status", "Stage: reason", "Planning (s)", "Execution (s)", "Path (mm)",
               "Plan safe", "Max indent. (mm)", "Peak force (N)", "Contact (mm)"]


def pass_rows(heads: list[str], runs: dict) -> list[list[str]]:
    rows = []
    for h in heads:
        if runs[h]["error"]:
            rows.append([h, "–", "–", "error", _short(runs[h]["error"])] + ["–"] * 7)
            continue
        for s, p in _passes(runs[h]["state"]):
            status = pass_status(p)
            contact = p.get("contact") or {}
            safety = p.get("safety") or {}
            rows.append([
                h, s, p["name"], status,
                "–" if status == "done" else _short(f"{p.get('stage')}: {p.get('reason')}"),
                _num(p.get("planning_s"), ".2f"), _num(p.get("execution_s"), ".1f"),
                _num(p.get("path_length_mm"), ".0f"),
                "–" if "ok" not in safety else "yes" if safety["ok"] else "NO",
                _num(contact.get("max_indentation_mm"), ".2f"), _num(contact.get("peak_force_n"), ".2f"),
                _num(contact.get("contact_length_mm"), ".0f")])
    return rows


def scope_summary(spec: str, heads: list[str], runs: dict, met: int, with_bound: int) -> dict:
    counts = {"done": 0, "refused": 0, "failed": 0}
    planned, refused_s, prep, walls, errors = [], [], [], [], 0
    first, later = [], []  # the first planned pass of each examination builds the head's tissue fields
    for h in heads:
        r = runs[h]
        walls.append(r["wall_s"])
        if r["error"]:
            errors += 1
            continue
        for d in (r["state"].get("sides") or {}).values():
            if d.get("preparation_s") is not None:
                prep.append(d["preparation_s"])
        n_planned = 0
        for s, p in _passes(r["state"]):
            status = pass_status(p)
            counts[status] = counts.get(status, 0) + 1
            if p.get("planning_s") is None:
                continue
            # done and failed passes were planned in full (a failed one failed on the robot); refused ones stopped early
            (refused_s if status == "refused" else planned).append(p["planning_s"])
            if status != "refused":
                (later if n_planned else first).append(p["planning_s"])
                n_planned += 1
    return {"scope": spec, "heads": heads, **counts, "errors": errors,
            "planning_mean_s": float(np.mean(planned)) if planned else None,
            "planning_median_s": float(np.median(planned)) if planned else None,
            "planning_max_s": float(np.max(planned)) if planned else None,
            "first_planned_mean_s": float(np.mean(first)) if first else None,
            "later_planned_mean_s": float(np.mean(later)) if later else None,
            "refusal_mean_s": float(np.mean(refused_s)) if refused_s else None,
            "preparation_mean_s": float(np.mean(prep)) if prep else None,
            "bound_met": met, "bound_cells": with_bound, "wall_s": float(np.sum(walls))}


SUMMARY_HEADER = ["Scope", "Heads", "Passes done / refused / failed", "Planning per planned pass: mean / median (max) s",
                  "≤ 1 s / ≤ 0.3 s", "First planned pass of an exam / later ones, mean s",
                  "Time to refuse, mean s", "Preparation per side, mean s",
                  "Cells ≥ 90 % of bound", "Wall (min)"]


def summary_row(sm: dict) -> list[str]:
    pm = sm["planning_mean_s"]
    verdict = "–" if pm is None else f"{'yes' if pm <= PLANNING_TARGET_S else 'no'} / " \
                                     f"{'yes' if pm <= PLANNING_GOAL_S else 'no'}"
    cells = f"{sm['bound_met']} / {sm['bound_cells']}" if sm["bound_cells"] else "–"
    n = f"{sm['done']} / {sm['refused']} / {sm['failed']}" + (f" ({sm['errors']} runs in error)" if sm["errors"] else "")
    return [sm["scope"], str(len(sm["heads"])), n,
            "–" if pm is None else f"{pm:.2f} / {sm['planning_median_s']:.2f} ({sm['planning_max_s']:.2f})", verdict,
            f"{_num(sm['first_planned_mean_s'], '.2f')} / {_num(sm['later_planned_mean_s'], '.2f')}",
            _num(sm["refusal_mean_s"], ".2f"), _num(sm["preparation_mean_s"], ".2f"), cells,
            f"{sm['wall_s'] / 60:.1f}"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--heads", default="demo,phantom:1,phantom:2,phantom:3")
    ap.add_argument("--scopes", default="4.0/0,2.7/0,4.0/30", help="scope catalogue specs, comma-separated")
    ap.add_argument("--heads-for", action="append", default=[], metavar="SCOPE=HEADS",
                    help="examine only these heads (comma-separated) with SCOPE; repeatable")
    ap.add_argument("--no-upper-bound", action="store_true", help="skip the visibility upper bound everywhere")
    ap.add_argument("--no-upper-bound-for", default="", metavar="SCOPES",
                    help="skip the visibility upper bound for these scopes (comma-separated)")
    ap.add_argument("--out", default="out/results")
    ap.add_argument("--write", default="docs/results.md", help="Markdown file to write ('' for none)")
    args = ap.parse_args(argv)
    heads = _split(args.heads)
    scopes = _split(args.scopes)
    heads_for = {}
    for item in args.heads_for:
        spec, _, hs = item.partition("=")
        heads_for[spec.strip()] = _split(hs)
    no_bound = set(_split(args.no_upper_bound_for))
    for spec in scopes:
        scope_from_spec(spec)  # a bad spec fails now, not after an hour
    t_all = time.perf_counter()
    Path(args.out).mkdir(parents=True, exist_ok=True)
    # The code the examinations run is the tree at the start (a commit made during the run does not count).
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                         check=False).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "src"],
                           capture_output=True, text=True, check=False).stdout.split("\n")
    dirty = [line[3:] for line in dirty if line.strip()]
    # What the numbers were computed with, when the source tree is not exactly a commit.
    Path(args.out, "src.diff").write_text(subprocess.run(["git", "diff", "--", "src"], capture_output=True,
                                                         text=True, check=False).stdout)
    results = {}
    for spec in scopes:
        results[spec] = {}
        for head in heads_for.get(spec, heads):
            # A fresh anatomy for every examination: what one examination builds on the head (free space,
            # shafts, tissue fields) must not make the next one's planning look faster than `endonav exam`'s.
            anatomy = resolve_head(head)
            bound = not args.no_upper_bound and spec not in no_bound
            out = Path(args.out) / _dirname(spec) / _dirname(head)
            print(f"== {head} × {spec}{'' if bound else ' (no upper bound)'}", flush=True)
            state, wall, error = run_one(anatomy, head, spec, out, bound)
            results[spec][head] = {"state": state, "wall_s": wall, "error": error, "upper_bound": bound}
            if error:
                print(f"   ERROR: {error}", flush=True)
            for s, p in _passes(state):
                if pass_status(p) != "done":
                    print(f"   {s} {p['name']}: {p['status']} at {p.get('stage')}: {p.get('reason')}", flush=True)
            print(f"   {wall:.0f} s wall", flush=True)
            Path(args.out, "results.json").write_text(json.dumps(results, indent=1))
    total_wall = time.perf_counter() - t_all

    sections, summaries = [], []
    for spec in scopes:
        hs = list(results[spec])
        cov_header, cov_rows, met, with_bound = coverage_table(hs, results[spec])
        rows = pass_rows(hs, results[spec])
        sm = scope_summary(spec, hs, results[spec], met, with_bound)
        summaries.append(sm)
        skipped = [h for h in hs if not results[spec][h]["upper_bound"]]
        sections += [f"## Scope {spec}", "",
                     (f"Heads: {', '.join(hs)}, both sides"
                      + (f"; no visibility upper bound for {', '.join(skipped)} (cells show coverage only)"
                         if skipped else "") + "."), "",
                     "### Coverage by structure (%)", "", markdown_table(cov_header, cov_rows), "",
                     (f"Cells with coverage ≥ 90 % of their upper bound: **{met} of {with_bound}** "
                      "(cells whose bound is 0 are not counted)."), "",
                     "### Passes", "", markdown_table(PASS_HEADER, rows), ""]
        print(f"\n## Scope {spec}\n")
        print(markdown_table(cov_header, cov_rows))
        print()
        print(markdown_table(PASS_HEADER, rows))
    summary_rows = [summary_row(sm) for sm in summaries]
    print()
    print(markdown_table(SUMMARY_HEADER, summary_rows))
    print(f"total wall time this invocation: {total_wall / 60:.1f} min")
    Path(args.out, "summary.json").write_text(json.dumps(summaries, indent=1))
    if args.write:
        cmd = " ".join(["python benchmarks/bench_exam.py"] + (argv if argv is not None else sys.argv[1:]))
        text = [
            "# Examination results", "",
            f"Recorded {datetime.date.today().isoformat()} on {machine()}, commit `{rev}`"
            + (f" with uncommitted changes in {', '.join(f'`{d}`' for d in dirty)}" if dirty else "")
            + f", with `{cmd}`. Wall time of the examinations: "
            f"{sum(sm['wall_s'] for sm in summaries) / 60:.0f} min.", "",
            ("Every examination is the built-in three-pass protocol through each nostril, planned on the tissue "
             "view of the safety model (the free space where the shaft may indent mucosa up to 1 mm and keeps "
             "0.5 mm from bone, cartilage and skin, with an estimated contact force under 2 N) and executed on the "
             "real head with the monitor measuring contact. A pass that cannot be done is recorded `refused` "
             "(planning said no: its stage — preparation, interpret, viewpoint, planning, safety — and reason) or "
             "`failed` (the robot could not carry the plan out, or the monitor stopped it), and the examination "
             "goes on with the next pass."), "",
            ("Coverage is the percentage of each structure's airway-facing surface samples (1 mm spacing) that the "
             "virtual endoscope observed, unoccluded and inside the aperture, along the executed trajectories "
             "(2 frames per second of simulated time, and the frame at each viewpoint). Cells read `coverage / "
             "visibility upper bound` (the union of the views of every feasible pose the converged search of "
             "`endonav.evaluation.upper_bound` finds: a 1 mm lattice of the side's tissue-view free space, tips "
             "hugging the wall and adaptive refinement, each tip with its shafts through 64 nostril points; and "
             "the examination's own poses; see docs/benchmarks.md for its convergence). The examination chooses its "
             "next-best views from that same search's witness poses (`ExamConfig.view_search`), so what it misses "
             "of the bound it misses in choosing at most 14 views per structure (added until they show 96 % of "
             "what can be seen), not in searching; mean ± SD is "
             "over all cells, including the zeros of passes left undone. The paper's column is its Table II mean "
             "over three CT specimens (its coverage is against surgeon-registered surfaces, ours against phantom "
             "surfaces, so the comparison is of magnitude, not like for like)."), "",
            "## Summary", "", markdown_table(SUMMARY_HEADER, summary_rows), "",
            ("Planning per planned pass (interpretation + viewpoints + next-best views + path + orientations + "
             "safety check) is the mean over passes that got a plan (done, or failed on the robot); a refused pass "
             "stops planning early and its time to refuse is shown apart. Target ≤ "
             f"{PLANNING_TARGET_S:g} s, goal {PLANNING_GOAL_S:g} s (paper: {PAPER_PLANNING_S}). The preparation "
             "(free-space graph, nostril shafts of the whole-airway lattice and of the next-best-view lattice, "
             "target surfaces, and the visibility upper bound's search, whose witness poses are the dense view "
             "candidates the passes choose from) is done once per head and side before its first pass and is not "
             "planning (these runs compute it in line: the demo computes the second side's beside). Execution "
             "time is the time-parameterized robot trajectory at 5 mm/s tip speed. In the pass tables, `Plan safe` "
             "is the independent safety check of the plan under the tissue model; max indentation, peak force and "
             "contact length (tip travel while any part of the scope indents mucosa) are what the execution "
             "monitor measured."), "",
        ] + sections
        out = Path(args.write)
        # The hand-written reading of the tables (from its heading on) outlives a re-run: it is kept.
        old = out.read_text() if out.exists() else ""
        kept = old[old.index(NOTES_HEADING):] if NOTES_HEADING in old else ""
        out.write_text("\n".join(text) + ("\n" + kept if kept else ""))
        print(f"wrote {args.write}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
