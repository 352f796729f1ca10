"""Fingerprints of the examination plans, to check that a speed-up changed no result.

``record`` plans the built-in protocol's three passes on the demo head (each scope and side,
after the side's preparation, each pass from where the arm ended the previous one, as
:mod:`benchmarks.bench_plan_pass` does) and pickles what the plans are: per pass the objectives,
the commands left out, the viewpoints (poses and score terms, notes, regions), the trajectory
(every pose's tip, shaft axis, roll and optics), its labels and skipped stops, the joint path, the
legs' summaries and the safety report; a refused pass its stage and reason. ``compare`` reads two
such files and lists every difference (numbers beyond ``--tol``, anything else that differs;
times are not compared).

To compare two source trees, record each with its ``src`` first on the path::

    PYTHONPATH=/path/to/before/src python benchmarks/plan_fingerprints.py record before.pkl
    python benchmarks/plan_fingerprints.py record after.pkl
    python benchmarks/plan_fingerprints.py compare before.pkl after.pkl
"""

from __future__ import annotations

import argparse
import hashlib
import pickle
import sys
import tempfile
import time

import numpy as np


def _pose(p) -> np.ndarray:
    return np.concatenate([p.position_mm, p.shaft_axis, p.roll_up, [p.optics_deg]])


def record(out: str, scopes, sides) -> None:
    from endonav.anatomy.head import resolve_head
    from endonav.endoscope.catalogue import scope_from_spec
    from endonav.errors import PassInfeasible
    from endonav.exam.run import ExamConfig, Examination

    rec = {}
    for spec in scopes:
        for side in sides:
            exam = Examination(resolve_head("demo"), "demo", tempfile.mkdtemp(), (side,),
                               scope=scope_from_spec(spec), config=ExamConfig(upper_bound=False, save_frames=0))
            exam.prepare(side)
            exam.arm(side)
            q = None
            for p in exam.protocol.passes:
                key, skipped = (spec, side, p.name), []
                t = time.perf_counter()
                try:
                    objs, vps, plan, _ = exam.plan_pass(side, p, q_start=q, skipped=skipped)
                except PassInfeasible as exc:
                    rec[key] = {"error": (exc.stage, str(exc)), "skipped_cmds": skipped,
                                "time": time.perf_counter() - t}
                    print(key, "refused", exc.stage, flush=True)
                    continue
                traj = np.stack([_pose(x) for x in plan.trajectory.poses])
                rec[key] = {
                    "objectives": [o.describe() for o in objs], "skipped_cmds": skipped,
                    "vp": np.stack([_pose(v.pose) for v in vps]),
                    "vp_scores": np.array([[v.score, v.s_align, v.s_framing, v.visible_fraction, v.clearance_mm,
                                            v.n_positions, v.n_candidates, v.n_ray_cast] for v in vps], float),
                    "vp_notes": [v.notes for v in vps], "vp_region": [v.region for v in vps],
                    "names": plan.names, "labels": plan.trajectory.labels, "skipped": plan.skipped,
                    "traj": traj, "traj_hash": hashlib.sha1(np.round(traj, 9).tobytes()).hexdigest(),
                    "safety": plan.safety.to_json(),
                    "joints": None if plan.joints is None else np.asarray(plan.joints.q),
                    "joints_src": None if plan.joints is None else np.asarray(plan.joints.source_index),
                    "legs": [{k: v for k, v in leg.to_json().items() if k not in ("trajectory", "timings_s")}
                             for leg in plan.legs],
                    "time": time.perf_counter() - t,
                }
                if plan.joints is not None:
                    q = plan.joints.q[-1]
                print(key, f"{rec[key]['time']:.3f} s", rec[key]["traj_hash"][:10], len(traj),
                      "safe" if plan.safety.ok else "UNSAFE", flush=True)
    with open(out, "wb") as f:
        pickle.dump(rec, f)


def compare(a_path: str, b_path: str, tol: float) -> int:
    with open(a_path, "rb") as f:
        a = pickle.load(f)
    with open(b_path, "rb") as f:
        b = pickle.load(f)
    diffs = []

    def cmp(x, y, where):
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            x, y = np.asarray(x, float), np.asarray(y, float)
            if x.shape != y.shape:
                diffs.append(f"{where}: shape {x.shape} vs {y.shape}")
            elif x.size and (not np.array_equal(np.isnan(x), np.isnan(y)) or np.nanmax(np.abs(x - y)) > tol):
                diffs.append(f"{where}: differs by up to {np.nanmax(np.abs(x - y)):.3g}")
        elif isinstance(x, dict) and isinstance(y, dict):
            if set(x) != set(y):
                diffs.append(f"{where}: keys {sorted(set(x) ^ set(y))}")
            for k in set(x) & set(y):
                if k not in ("time", "traj_hash") and not str(k).endswith("_s"):  # timings are not results
                    cmp(x[k], y[k], f"{where}.{k}")
        elif isinstance(x, (list, tuple)) and isinstance(y, (list, tuple)):
            if len(x) != len(y):
                diffs.append(f"{where}: length {len(x)} vs {len(y)}")
            for i, (u, v) in enumerate(zip(x, y)):
                cmp(u, v, f"{where}[{i}]")
        elif isinstance(x, float) and isinstance(y, float):
            if not (x == y or abs(x - y) <= tol or (np.isnan(x) and np.isnan(y))):
                diffs.append(f"{where}: {x!r} vs {y!r}")
        elif x != y:
            diffs.append(f"{where}: {str(x)[:120]!r} vs {str(y)[:120]!r}")

    for k in sorted(set(a) ^ set(b)):
        diffs.append(f"{k}: only in {'the first' if k in a else 'the second'}")
    worst = 0.0
    for k in sorted(set(a) & set(b)):
        cmp(a[k], b[k], str(k))
        if "traj" in a[k] and "traj" in b[k] and a[k]["traj"].shape == b[k]["traj"].shape:
            worst = max(worst, float(np.abs(a[k]["traj"] - b[k]["traj"]).max()))
        ta, tb = a[k].get("time"), b[k].get("time")
        print(f"{k}: {'same trajectory hash' if a[k].get('traj_hash') == b[k].get('traj_hash') else 'DIFFERENT'}"
              + (f", {ta:.3f} s -> {tb:.3f} s" if ta and tb else ""))
    for d in diffs:
        print("  " + d)
    print(f"{len(set(a) & set(b))} passes compared, {len(diffs)} differences, "
          f"largest trajectory difference {worst:.3g}")
    return 1 if diffs else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("out")
    r.add_argument("--scopes", default="4.0/0,2.7/0,4.0/30")
    r.add_argument("--sides", default="left,right")
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    c.add_argument("--tol", type=float, default=1e-9)
    args = ap.parse_args(argv)
    if args.cmd == "record":
        record(args.out, [s for s in args.scopes.split(",") if s], [s for s in args.sides.split(",") if s])
        return 0
    return compare(args.a, args.b, args.tol)


if __name__ == "__main__":
    sys.exit(main())
