"""Reachability in planning: examinations on phantom seeds with 0° and 30° optics, both sides.

Every pass is planned with the arm (viewpoints and extra views it holds, legs it
can follow, the joint trajectory solved in planning and executed as planned) and
the study counts what reaches execution unreachable (IK failures at execution:
the goal is none), what planning refused and why, the joint-limit margin and
manipulability of the planned joint paths, and planning time with the
reachability included. ``--compare`` also runs each examination the old way
(the arm meets the plan only at execution) for the IK-failure count beside it.

Each head × scope × mode is written to its own examination folder with
``resume=True`` (an interrupted study keeps what was done); the tables are
printed and, with ``--write``, put in ``docs/reach.md``.

    python benchmarks/bench_reach.py                       # seeds 0-9, 4.0/0 and 4.0/30, both sides
    python benchmarks/bench_reach.py --seeds 0-1 --scopes 4.0/30 --compare --write ''
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from endonav.anatomy.head import resolve_head
from endonav.endoscope.catalogue import scope_from_spec
from endonav.evaluation.report import EVALUATED, markdown_table
from endonav.exam.run import ExamConfig, Examination
from endonav.exam.state import pass_status

sys.path.insert(0, str(Path(__file__).parent))
from bench_exam import machine


def _seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def run_one(seed: int, scope_spec: str, arm_in_planning: bool, out: Path, arm: str) -> dict:
    """One examination (both sides, no upper bound); returns its exam.json content."""
    anatomy = resolve_head(f"phantom:{seed}")
    mode = "reach" if arm_in_planning else "execution-only"
    d = out / f"phantom{seed}_{scope_spec.replace('/', '-')}_{arm}_{mode}"
    cfg = ExamConfig(upper_bound=False, save_frames=0, arm_in_planning=arm_in_planning)
    exam = Examination(anatomy, f"phantom:{seed}", d, ("left", "right"), scope=scope_from_spec(scope_spec),
                       config=cfg, arm=arm)
    return exam.run(resume=True)


def summarize(states: list[dict]) -> dict:
    """Counts and distributions over the passes of several examinations."""
    passes = [p for s in states for side in s["sides"].values() for p in side["passes"]]
    status = Counter(pass_status(p) for p in passes)
    stages = Counter(p.get("stage") for p in passes if pass_status(p) != "done")
    planning = np.array([p["planning_s"] for p in passes if pass_status(p) == "done"])
    margins = np.array([p["joints"]["min_joint_margin"] for p in passes if p.get("joints")])
    manip = np.array([p["joints"]["min_manipulability"] for p in passes if p.get("joints")])
    cov = {k: [side["coverage"].get(k, 0.0) for s in states for side in s["sides"].values()] for k in EVALUATED}
    contact = [p["contact"] for p in passes if p.get("contact")]
    return {"passes": len(passes), "status": status, "stages": stages, "planning": planning, "margins": margins,
            "manip": manip, "coverage": cov, "executed": len(contact),
            "max_indentation": max((c["max_indentation_mm"] for c in contact), default=float("nan")),
            "min_hard": min((c["min_hard_clearance_mm"] for c in contact if c.get("min_hard_clearance_mm") is not None),
                            default=float("nan")),
            "peak_force": max((c["peak_force_n"] for c in contact), default=float("nan")),
            "ik_failures": sum(1 for p in passes if p.get("stage") == "ik"),
            "reasons": [(p["name"], p.get("stage"), p.get("reason", "")) for p in passes
                        if pass_status(p) != "done"]}


def _q(a: np.ndarray, f: float) -> str:
    return f"{np.quantile(a, f):.2f}" if len(a) else "–"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--scopes", default="4.0/0,4.0/30")
    ap.add_argument("--arm", default="auto", help="auto, panda or panda+roll")
    ap.add_argument("--compare", action="store_true", help="also run without the arm in planning")
    ap.add_argument("--out", default="out/reach")
    ap.add_argument("--write", default="docs/reach.md", help="Markdown file to write ('' for none)")
    args = ap.parse_args(argv)
    seeds, scopes = _seeds(args.seeds), [s.strip() for s in args.scopes.split(",") if s.strip()]
    out = Path(args.out)
    modes = [True, False] if args.compare else [True]
    results: dict[tuple, list] = {}
    t0 = time.perf_counter()
    for scope in scopes:
        for mode in modes:
            for seed in seeds:
                t = time.perf_counter()
                state = run_one(seed, scope, mode, out, args.arm)
                results.setdefault((scope, mode), []).append(state)
                done = sum(pass_status(p) == "done" for side in state["sides"].values() for p in side["passes"])
                print(f"phantom:{seed} {scope} {'reach' if mode else 'execution-only'}: {done}/6 done "
                      f"({time.perf_counter() - t:.0f} s)", flush=True)
    header = ["Scope", "Arm", "Planning", "Passes", "Done", "Refused", "Failed", "IK failures at execution",
              "Refused/failed by stage", "Planning s/pass (median, max)", "Min joint margin % (min, median)",
              "Min manipulability (min)", "Executed passes", "Max indentation (mm)", "Min hard clearance (mm)",
              "Peak force (N)"]
    rows = []
    for (scope, mode), states in results.items():
        s = summarize(states)
        arm = states[0].get("arm", "?")
        stages = ", ".join(f"{k} {v}" for k, v in sorted(s["stages"].items(), key=lambda kv: -kv[1])) or "–"
        rows.append([scope, arm, "with the arm" if mode else "arm at execution only", str(s["passes"]),
                     str(s["status"]["done"]), str(s["status"]["refused"]), str(s["status"]["failed"]),
                     str(s["ik_failures"]), stages,
                     f"{_q(s['planning'], 0.5)}, {_q(s['planning'], 1.0)}",
                     f"{100 * s['margins'].min():.1f}, {100 * np.median(s['margins']):.1f}" if len(s["margins"])
                     else "–", f"{s['manip'].min():.4f}" if len(s["manip"]) else "–", str(s["executed"]),
                     f"{s['max_indentation']:.2f}", f"{s['min_hard']:.2f}", f"{s['peak_force']:.2f}"])
    table = markdown_table(header, rows)
    cov_header = ["Scope", "Planning", *EVALUATED]
    cov_rows = [[scope, "with the arm" if mode else "arm at execution only",
                 *[f"{np.mean(summarize(st)['coverage'][k]):.1f}" for k in EVALUATED]]
                for (scope, mode), st in results.items()]
    cov_table = markdown_table(cov_header, cov_rows)
    reasons = []
    for (scope, mode), states in results.items():
        for state in states:
            for side, d in state["sides"].items():
                for p in d["passes"]:
                    if pass_status(p) != "done":
                        reasons.append(f"- {state['head']} {side} {scope} ({'with the arm' if mode else 'execution only'}), "
                                       f"{p['name']}: {p['status']} at {p.get('stage')}: {p.get('reason', '')[:200]}")
    print(table)
    print(cov_table)
    print("\n".join(reasons))
    if args.write:
        text = (f"# Reachability in planning\n\nMade by `python benchmarks/bench_reach.py --seeds {args.seeds} "
                f"--scopes {args.scopes} --arm {args.arm}{' --compare' if args.compare else ''}` on "
                f"{datetime.date.today()}, {machine()}; {time.perf_counter() - t0:.0f} s. Phantom seeds "
                f"{args.seeds}, decongested, both sides, the built-in three-pass examination, tissue-aware "
                "safety model, no upper bound.\n\n" + table + "\n\nMean coverage per side (%):\n\n" + cov_table
                + "\n\nPasses left undone:\n\n" + ("\n".join(reasons) or "none") + "\n")
        Path(args.write).write_text(text)
        print(f"wrote {args.write}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
