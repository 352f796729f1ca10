"""Planning time with the arm in planning, against planning without it (and its IK at execution).

For each pass of the built-in examination on one head, both sides and each
scope: plan the pass without the arm (geometry only) and time the IK that
execution then needs; plan it with the arm (reachable viewpoints and extra
views, legs followed by IK as they are planned, rolled the other way where a
joint winds up); report both, the share of the arm's IK (``reach``) and the
poses the arm was asked about. Per side the free space and shafts are built
first (``prepare``, not counted), as in the examination.

    python benchmarks/bench_reach_planning.py                    # demo head, 2.7/0 and 2.7/30
    python benchmarks/bench_reach_planning.py --head phantom:1 --scopes 4.0/0
"""

from __future__ import annotations

import argparse
import datetime
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from endonav.anatomy.head import resolve_head
from endonav.endoscope.catalogue import scope_from_spec
from endonav.errors import PassInfeasible
from endonav.evaluation.report import markdown_table
from endonav.exam.run import ExamConfig, Examination

sys.path.insert(0, str(Path(__file__).parent))
from bench_exam import machine


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--head", default="demo")
    ap.add_argument("--scopes", default="2.7/0,2.7/30")
    ap.add_argument("--sides", default="left,right")
    args = ap.parse_args(argv)
    anatomy = resolve_head(args.head)
    rows, with_arm, without = [], [], []
    for spec in [s.strip() for s in args.scopes.split(",") if s.strip()]:
        scope = scope_from_spec(spec)
        for side in args.sides.split(","):
            exams = {mode: Examination(anatomy, args.head, Path(tempfile.mkdtemp()), (side,), scope=scope,
                                       config=ExamConfig(upper_bound=False, arm_in_planning=mode))
                     for mode in (False, True)}
            for ex in exams.values():
                ex.prepare(side)
            setup = exams[True].robot()
            for k, p in enumerate(exams[True].protocol.passes, start=1):
                times = {}
                for mode, ex in exams.items():
                    try:
                        _, _, plan, s = ex.plan_pass(side, p)
                    except PassInfeasible as exc:
                        times[mode] = (None, exc.stage, None, None)
                        continue
                    ik_s = None
                    if not mode:  # what execution then spends on IK
                        from endonav.robot.ik import solve_trajectory
                        from endonav.robot.reach import densify

                        t0 = time.perf_counter()
                        try:
                            solve_trajectory(setup, densify(list(plan.trajectory.poses))[0])
                            ik_s = time.perf_counter() - t0
                        except Exception:  # noqa: BLE001 - an unreachable pose: the old way fails at execution
                            ik_s = float("nan")
                    times[mode] = (s, "done", plan.timings_s.get("reach"), ik_s)
                arm = exams[True].arm(side)
                a, b = times[False], times[True]
                if a[0] is not None:
                    without.append(a[0])
                if b[0] is not None:
                    with_arm.append(b[0])
                rows.append([spec, side, f"{k} {p.name}",
                             f"{a[0]:.2f}" if a[0] is not None else a[1],
                             "–" if a[3] is None else ("unreachable" if np.isnan(a[3]) else f"{a[3]:.2f}"),
                             f"{b[0]:.2f}" if b[0] is not None else b[1],
                             f"{b[2]:.2f}" if b[2] is not None else "–", str(arm.asked)])
                print(rows[-1], flush=True)
    header = ["Scope", "Side", "Pass", "Planning without the arm (s)", "IK at execution then (s)",
              "Planning with the arm (s)", "of which legs' IK (s)", "Poses asked (cumulative)"]
    print(markdown_table(header, rows))
    print(f"median planning per pass: without the arm {np.median(without):.2f} s, with it {np.median(with_arm):.2f} s; "
          f"{datetime.datetime.now():%Y-%m-%d %H:%M}, {machine()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
