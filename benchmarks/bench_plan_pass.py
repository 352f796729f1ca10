"""Planning time per examination pass, by stage, after the side's preparation (demo head).

For each scope and side, a fresh demo head is examined as ``endonav exam`` does it
(:class:`endonav.exam.run.Examination`, tissue-aware planning, the arm in planning):
the side is prepared (free space, shafts, tissue fields, target surfaces: not planning),
the robot base is placed (once per examination: not planning either; where the examination
surveys the passes' viewpoints to place it, the seconds of each surveyed viewpoint a pass
reuses are counted in that pass's planning time, as the examination counts them), and then
the three passes of the built-in protocol are planned in order, each from where the arm
ended the previous one. Only the planning of the passes is timed; nothing is executed.

Each pass's planning time is what the examination records as its ``planning_s`` (the
wall time of :meth:`Examination.plan_pass`, plus the seconds of any viewpoint chosen
ahead of the pass and reused by it). It is broken down by stage:

* ``interpret``, ``viewpoint`` — the command pass's own laps (:attr:`CommandPass.timings_s`;
  ``viewpoint`` holds the viewpoints, the next-best views and any reused ahead of the pass);
* ``astar`` (free-space lookup and A* with lazy shaft reachability), ``smooth``
  (shortcut smoothing and resampling), ``proposals``, ``dp`` (orientation DP and pose
  finishing), ``reach`` (the arm's IK along the legs) and ``safety`` (the independent check
  of the joined pass) — the plan's :attr:`PassPlan.timings_s`;
* ``other`` — the rest: a pass planned again after leaving out a command no pose serves
  (its failed attempts), and the glue between the stages.

``cpu s`` is the process CPU time of :meth:`Examination.plan_pass` (without what was chosen
ahead): on a shared machine it moves less with the load than the wall time. It does not count
the child that plans a pass's later legs on the other core (``--legs ahead``, the examination's
default: :mod:`endonav.planning.legs_ahead`); ``--legs in-line`` plans every leg in this process,
``--legs both`` runs each scope × side both ways, one after the other, and shows them side by side.

Every scope × side is run ``--repeats`` times on a fresh head (nothing a run builds on the
head makes the next one faster) and the median of each number is shown. A refused pass
is shown with the time it took to refuse. The machine's load average is recorded before
and after, since the machine may be shared.

    python benchmarks/bench_plan_pass.py                      # 4.0/0, 2.7/0, 4.0/30 × left, right × 3
    python benchmarks/bench_plan_pass.py --scopes 2.7/0 --sides left --repeats 1
    python benchmarks/bench_plan_pass.py --json out/bench_plan_pass.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from endonav.anatomy.head import resolve_head
from endonav.endoscope.catalogue import scope_from_spec
from endonav.errors import PassInfeasible

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_exam import PLANNING_GOAL_S, PLANNING_TARGET_S, machine  # noqa: E402  (the examination benchmark's)

STAGES = ("interpret", "viewpoint", "astar", "smooth", "proposals", "dp", "reach", "safety", "other")


def load() -> tuple[float, float, float]:
    try:
        return os.getloadavg()
    except OSError:  # pragma: no cover  (not on every platform)
        return (float("nan"),) * 3


class _Recorder:
    """Wraps :func:`endonav.planning.command_pass.plan_commands` to keep the last command pass's timings."""

    def __init__(self):
        import endonav.planning.command_pass as cp

        self.module, self.original, self.last = cp, cp.plan_commands, None

    def __enter__(self):
        def plan_commands(*args, **kwargs):
            done = self.original(*args, **kwargs)
            self.last = dict(done.timings_s)
            return done

        self.module.plan_commands = plan_commands
        return self

    def __exit__(self, *exc):
        self.module.plan_commands = self.original


def stages(planning_s: float, wall_s: float, command_times: dict, plan_times: dict) -> dict:
    """The pass's planning time split into :data:`STAGES` (see the module docstring)."""
    ct, pt = command_times or {}, plan_times or {}
    out = {
        "interpret": ct.get("interpret", 0.0),
        "viewpoint": ct.get("viewpoint", 0.0) + max(0.0, planning_s - wall_s),  # with what was chosen ahead
        "astar": pt.get("freespace", 0.0) + pt.get("astar", 0.0),
        "smooth": pt.get("smoothing", 0.0) + pt.get("resample", 0.0),
        "proposals": pt.get("proposals", 0.0),
        "dp": pt.get("dp", 0.0),
        "reach": pt.get("reach", 0.0),
        "safety": pt.get("safety", 0.0),
    }
    out["other"] = max(0.0, planning_s - sum(out.values()))
    return out


def run_side(spec: str, side: str, legs_ahead: bool = True) -> tuple[list[dict], dict]:
    """Prepare one side of a fresh demo head and plan its passes; per pass a record, and the setup times."""
    from endonav.exam.run import ExamConfig, Examination

    t0 = time.perf_counter()
    anatomy = resolve_head("demo")
    with tempfile.TemporaryDirectory() as tmp:
        exam = Examination(anatomy, "demo", Path(tmp), (side,), scope=scope_from_spec(spec),
                           config=ExamConfig(upper_bound=False, save_frames=0), progress=None,
                           legs_ahead=legs_ahead)
        setup = {"load_s": time.perf_counter() - t0}
        records = []
        try:
            setup["preparation_s"] = exam.prepare(side)
        except PassInfeasible as exc:
            return [{"pass": p.name, "status": "refused", "stage": exc.stage, "planning_s": None}
                    for p in exam.protocol.passes], setup
        t1 = time.perf_counter()
        exam.arm(side)  # the robot base, placed once per examination before its first pass
        setup["placement_s"] = time.perf_counter() - t1
        q = None
        with _Recorder() as rec:
            for p in exam.protocol.passes:
                rec.last = None
                t, c = time.perf_counter(), time.process_time()
                try:
                    _, _, plan, planning_s = exam.plan_pass(side, p, q_start=q)
                except PassInfeasible as exc:
                    records.append({"pass": p.name, "status": "refused", "stage": exc.stage,
                                    "planning_s": time.perf_counter() - t + getattr(exam, "_ahead_s", 0.0),
                                    "cpu_s": time.process_time() - c})
                    continue
                wall, cpu = time.perf_counter() - t, time.process_time() - c
                records.append({"pass": p.name, "status": "planned", "planning_s": planning_s, "wall_s": wall,
                                "cpu_s": cpu, "stages": stages(planning_s, wall, rec.last, plan.timings_s),
                                "n_poses": len(plan.trajectory), "safe": bool(plan.safety.ok)})
                if plan.joints is not None:
                    q = plan.joints.q[-1]
    return records, setup


def _median(values):
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def _fmt(v, spec=".3f") -> str:
    return "–" if v is None else format(v, spec)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scopes", default="4.0/0,2.7/0,4.0/30", help="scope catalogue specs, comma-separated")
    ap.add_argument("--sides", default="left,right")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--legs", choices=("ahead", "in-line", "both"), default="ahead",
                    help="plan later legs on the other core (the examination's default), in line, or both ways")
    ap.add_argument("--json", default="", help="also write the numbers to this JSON file")
    args = ap.parse_args(argv)
    scopes = [s.strip() for s in args.scopes.split(",") if s.strip()]
    sides = [s.strip() for s in args.sides.split(",") if s.strip()]
    for spec in scopes:
        scope_from_spec(spec)  # a bad spec fails now
    load_before = load()
    print(f"machine: {machine()}")
    print(f"load average before (1, 5, 15 min): {load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f}",
          flush=True)
    modes = {"ahead": ["ahead"], "in-line": ["in line"], "both": ["in line", "ahead"]}[args.legs]
    runs = {}
    t_all = time.perf_counter()
    for spec in scopes:
        for side in sides:
            for r in range(args.repeats):
                for mode in modes:
                    recs, setup = run_side(spec, side, legs_ahead=mode == "ahead")
                    runs.setdefault((spec, side, mode), []).append((recs, setup))
                    done = ", ".join(_fmt(x["planning_s"], ".2f") for x in recs)
                    print(f"  {spec} {side} legs {mode} run {r + 1}: passes {done} s (preparation "
                          f"{_fmt(setup.get('preparation_s'), '.1f')} s, "
                          f"placement {_fmt(setup.get('placement_s'), '.1f')} s)", flush=True)
    load_after = load()

    header = ["scope", "side", "legs", "pass", "status", "planning s", "cpu s", *STAGES]
    rows, out = [], []
    per_scope: dict[str, list] = {}
    for (spec, side, mode), reps in runs.items():
        for k, first in enumerate(reps[0][0]):
            recs = [rep[0][k] for rep in reps]
            statuses = sorted({x["status"] for x in recs})
            status = statuses[0] if len(statuses) == 1 else "/".join(statuses)
            med = _median([x["planning_s"] for x in recs])
            cpu = _median([x.get("cpu_s") for x in recs])
            st = {s: _median([x["stages"][s] for x in recs if "stages" in x]) for s in STAGES}
            if status == "planned":
                per_scope.setdefault((spec, mode), []).append(med)
            elif status == "refused":
                status = f"refused ({first.get('stage')})"
            rows.append([spec, side, mode, first["pass"], status, _fmt(med), _fmt(cpu), *(_fmt(st[s]) for s in STAGES)])
            out.append({"scope": spec, "side": side, "legs": mode, "pass": first["pass"], "status": status, "planning_s": med,
                        "cpu_s": cpu, "stages_s": st, "runs": recs})
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    line = lambda cells: "  ".join(str(c).ljust(w) for c, w in zip(cells, widths))  # noqa: E731
    print()
    print(f"Planning per pass after preparation, median of {args.repeats} (s); demo head, arm in planning")
    print(line(header))
    print(line(["-" * w for w in widths]))
    for row in rows:
        print(line(row))
    print()
    print("Mean planning per planned pass (target ≤ 1 s, goal ≤ 0.3 s):")
    for (spec, mode), vals in per_scope.items():
        m = sum(vals) / len(vals)
        target = "met" if m <= PLANNING_TARGET_S else "missed"
        goal = "met" if m <= PLANNING_GOAL_S else "missed"
        print(f"  {spec}, legs {mode}: {m:.3f} s over {len(vals)} passes, max {max(vals):.3f} s (target {target}, goal {goal})")
    print(f"load average before: {' '.join(f'{v:.2f}' for v in load_before)}; "
          f"after: {' '.join(f'{v:.2f}' for v in load_after)} (1, 5, 15 min; {os.cpu_count()} cores)")
    print(f"wall time {time.perf_counter() - t_all:.0f} s")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({
            "machine": machine(), "load_before": load_before, "load_after": load_after, "repeats": args.repeats,
            "passes": out,
            "setup": [{"scope": spec, "side": side, "legs": mode, **setup} for (spec, side, mode), reps in runs.items()
                      for _, setup in reps],
        }, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
