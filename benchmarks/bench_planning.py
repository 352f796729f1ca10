"""Planning benchmark: time per examination pass on the demo head, and OMPL on the same queries.

For each side of the demo head (phantom seed 0) the three passes of the
structured examination (paper: overall cavity — floor, septum, roof; middle
turbinate and middle meatus; posterior cavity — choana, nasopharynx,
Eustachian tube) are planned with :func:`endonav.planning.plan_pass`: entry,
each objective's viewpoint, return, exit, checked by the independent safety
check. Viewpoints are the planner's stand-in goals in front of each structure
(:func:`endonav.planning.targets.standin_goal`), so the numbers measure
planning only. Each pass is planned ``--repeats`` times with the per-node
shaft-reachability cache cleared first (every pass pays its own probing); the
free-space graph is built once per side and reported separately, like the SDF.

The same start → goal tip queries are then given to OMPL (RRTConnect,
followed by OMPL's path simplifier, and RRT*) in R³ with a state validity
checker on the same SDF (trilinear ``φ ≥ d_min`` at the tip, inside the
approach side's airway) and a motion-validation resolution of ¼ voxel, with
the same per-query time budget. OMPL plans the tip only (it does not know the
nostril constraint); the A* column is the tip path stage (A* with lazy shaft
reachability + shortcut smoothing) of our planner.

Usage::

    .venv/bin/python benchmarks/bench_planning.py [--repeats 3] [--budget 1.0] [--no-ompl]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import subprocess
import time

import numpy as np

from endonav.access.context import side_context
from endonav.access.freespace import free_space
from endonav.anatomy.ontology import structure_key
from endonav.anatomy.phantom import generate_phantom
from endonav.endoscope.scope import Endoscope
from endonav.planning.pass_plan import plan_pass
from endonav.planning.planner import PlannerConfig
from endonav.planning.targets import standin_goal

PASSES = {
    "pass 1 (floor, septum, roof)": ["inferior_meatus", "septum", "nasal_cavity"],
    "pass 2 (middle turbinate, middle meatus)": ["middle_turbinate", "middle_meatus"],
    "pass 3 (choana, nasopharynx, Eustachian tube)": ["choana", "nasopharynx", "eustachian_tube"],
}
SHARED = {"septum", "nasopharynx"}


def machine() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        model = next(ln.split(":", 1)[1].strip() for ln in out.splitlines() if ln.startswith("Model name"))
    except Exception:  # pragma: no cover
        model = platform.processor() or "unknown CPU"
    return f"{os.cpu_count()}-core {platform.machine()}, {model}"


def scalar_sdf(anatomy, side: str, d_min: float):
    """Pure-Python trilinear ``φ(x) ≥ d_min`` and side-airway check for OMPL's callback."""
    inv = np.linalg.inv(anatomy.affine)
    A = [[float(v) for v in row] for row in inv[:3]]
    S = anatomy.sdf
    L = anatomy.labels
    ni, nj, nk = S.shape
    air = {e.id for e in anatomy.label_table if e.kind == "air" and e.side in (side, None)}

    def phi(x, y, z):
        fi = A[0][0] * x + A[0][1] * y + A[0][2] * z + A[0][3]
        fj = A[1][0] * x + A[1][1] * y + A[1][2] * z + A[1][3]
        fk = A[2][0] * x + A[2][1] * y + A[2][2] * z + A[2][3]
        i, j, k = math.floor(fi), math.floor(fj), math.floor(fk)
        if i < 0 or j < 0 or k < 0 or i >= ni - 1 or j >= nj - 1 or k >= nk - 1:
            return -10.0
        u, v, w = fi - i, fj - j, fk - k
        g = S.item
        c00 = g(i, j, k) * (1 - u) + g(i + 1, j, k) * u
        c10 = g(i, j + 1, k) * (1 - u) + g(i + 1, j + 1, k) * u
        c01 = g(i, j, k + 1) * (1 - u) + g(i + 1, j, k + 1) * u
        c11 = g(i, j + 1, k + 1) * (1 - u) + g(i + 1, j + 1, k + 1) * u
        return (c00 * (1 - v) + c10 * v) * (1 - w) + (c01 * (1 - v) + c11 * v) * w

    def valid(x, y, z):
        if phi(x, y, z) < d_min:
            return False
        fi = A[0][0] * x + A[0][1] * y + A[0][2] * z + A[0][3]
        fj = A[1][0] * x + A[1][1] * y + A[1][2] * z + A[1][3]
        fk = A[2][0] * x + A[2][1] * y + A[2][2] * z + A[2][3]
        return L.item(int(round(fi)), int(round(fj)), int(round(fk))) in air

    return valid


def ompl_query(valid, lo, hi, p0, p1, planner: str, budget_s: float, resolution_mm: float):
    """One OMPL query: (success, wall time s, path length mm, path points (M, 3) or None)."""
    from ompl import base as ob
    from ompl import geometric as og

    space = ob.RealVectorStateSpace(3)
    b = ob.RealVectorBounds(3)
    for a in range(3):
        b.setLow(a, float(lo[a]))
        b.setHigh(a, float(hi[a]))
    space.setBounds(b)
    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(lambda s: valid(s[0], s[1], s[2]))
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(resolution_mm / space.getMaximumExtent())
    st, gl = space.allocState(), space.allocState()
    for a in range(3):
        st[a], gl[a] = float(p0[a]), float(p1[a])
    ss.setStartAndGoalStates(st, gl)
    ss.setPlanner(og.RRTConnect(si) if planner == "RRTConnect" else og.RRTstar(si))
    t = time.perf_counter()
    solved = ss.solve(budget_s)
    ok = bool(solved) and ss.haveExactSolutionPath()
    if ok and planner == "RRTConnect":
        ss.simplifySolution(max(0.0, budget_s - (time.perf_counter() - t)))
    dt = time.perf_counter() - t
    if not ok:
        return False, dt, float("nan"), None
    path = ss.getSolutionPath()
    pts = np.array([[path.getState(i)[a] for a in range(3)] for i in range(path.getStateCount())])
    return True, dt, float(path.length()), pts


def rigid_fraction(anatomy, side, scope, d_min, pts) -> float:
    """Fraction of 1 mm waypoints along a tip path that some straight shaft through the nostril reaches."""
    from endonav.access.shafts import shaft_proposals_batch
    from endonav.planning.smoothing import resample

    w = resample(pts, 1.0)
    props = shaft_proposals_batch(side_context(anatomy, side, scope, d_min), w, 128)
    return float(np.mean([len(p) > 0 for p in props]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--budget", type=float, default=1.0, help="OMPL time budget per query (s)")
    ap.add_argument("--no-ompl", action="store_true")
    args = ap.parse_args()

    t = time.perf_counter()
    anatomy = generate_phantom(0)
    anatomy.sdf, anatomy.wall
    setup_s = time.perf_counter() - t
    scope = Endoscope(diameter_mm=4.0)
    cfg = PlannerConfig()
    d_min = cfg.clearance_mm(scope)
    load0 = os.getloadavg()[0]
    print(f"# planning benchmark — {time.strftime('%Y-%m-%d %H:%M')}, {machine()}, load {load0:.1f}")
    print(f"demo head (phantom seed 0, setup incl. SDF and wall {setup_s:.1f} s); scope 4 mm 0°, d_min {d_min} mm")

    rows, queries = [], []
    for side in ("left", "right"):
        t = time.perf_counter()
        fs = free_space(anatomy, side, d_min, cfg.grid_step_mm)
        print(f"{side}: free-space graph {fs.n_nodes} nodes, {fs.n_edges} edges, built in {time.perf_counter() - t:.2f} s")
        for name, structs in PASSES.items():
            keys = [s if s in SHARED else structure_key(s, side) for s in structs]
            goals = [standin_goal(anatomy, side, k, scope, d_min) for k in keys]
            walls, cpus, pp = [], [], None
            for _ in range(args.repeats):
                side_context(anatomy, side, scope, d_min, cfg.grid_step_mm).shaft_status[:] = 0
                w0, c0 = time.perf_counter(), time.process_time()
                pp = plan_pass(anatomy, side, goals, scope, cfg, names=keys)
                walls.append(time.perf_counter() - w0)
                cpus.append(time.process_time() - c0)
            stage = dict(pp.timings_s)  # of the last repeat
            rows.append((side, name, statistics.mean(walls), statistics.mean(cpus), pp.path_length_mm,
                         len(pp.trajectory), pp.safety.ok, stage))
            for leg in pp.legs:
                if np.linalg.norm(leg.waypoints_mm[-1] - leg.waypoints_mm[0]) < 1e-6:
                    continue  # two objectives share a viewpoint: nothing to plan for the tip
                queries.append((side, name, leg.waypoints_mm[0], leg.waypoints_mm[-1],
                                leg.timings_s["astar"] + leg.timings_s["smoothing"], leg.smoothed_length_mm))

    print("\n| side | pass | wall s (mean) | CPU s (mean) | path mm | poses | safe | A* / smooth / proposals / DP / safety s |")
    print("|---|---|---:|---:|---:|---:|---|---|")
    for side, name, w, c, length, n, ok, st in rows:
        print(f"| {side} | {name} | {w:.3f} | {c:.3f} | {length:.0f} | {n} | {'yes' if ok else 'NO'} | "
              f"{st.get('astar', 0):.3f} / {st.get('smoothing', 0):.3f} / {st.get('proposals', 0):.3f} / "
              f"{st.get('dp', 0):.3f} / {st.get('safety', 0):.3f} |")
    mw = statistics.mean(r[2] for r in rows)
    mc = statistics.mean(r[3] for r in rows)
    print(f"\nmean per pass: wall {mw:.3f} s, CPU {mc:.3f} s (target ≤ 1 s; paper 17 / 14 / 23 s)")

    # Orientation proposals alone: one batch for 100 waypoints along a pass (what the planner does per leg).
    from endonav.access.shafts import shaft_proposals_batch

    wps = rows and np.concatenate([leg.waypoints_mm for leg in pp.legs])[:100]
    for n_max in (32, 64):
        ts = []
        for _ in range(3):
            c0 = time.process_time()
            props = shaft_proposals_batch(side_context(anatomy, "right", scope, d_min), wps, n_max)
            ts.append(time.process_time() - c0)
        print(f"orientation proposals, {len(wps)} waypoints, n_max {n_max}: {1000 * min(ts):.0f} ms CPU "
              f"({1000 * min(ts) / len(wps):.2f} ms per waypoint, {np.mean([len(p) for p in props]):.1f} proposals each)")

    if args.no_ompl:
        return
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_NONE)
    print(f"\nOMPL on the same {len(queries)} start → goal tip queries (budget {args.budget:.1f} s each, "
          f"validity φ ≥ {d_min} mm on the same SDF, motion resolution 0.125 mm)")
    from endonav.planning.astar import plan_tip_path
    from endonav.planning.smoothing import polyline_length, shortcut

    res = {"ours: shaft-reachable A* + smoothing": [], "A* + smoothing, tip only": [], "RRTConnect + simplify": [], "RRT*": []}
    for side, name, p0, p1, t_ours, len_ours in queries:
        fs = free_space(anatomy, side, d_min, cfg.grid_step_mm)
        lo, hi = fs.nodes_mm.min(0) - 3.0, fs.nodes_mm.max(0) + 3.0
        lo, hi = np.minimum(lo, np.minimum(p0, p1) - 1), np.maximum(hi, np.maximum(p0, p1) + 1)
        valid = scalar_sdf(anatomy, side, d_min)
        res["ours: shaft-reachable A* + smoothing"].append((True, t_ours, len_ours, None))
        t = time.perf_counter()
        tip = shortcut(anatomy, plan_tip_path(anatomy, fs, p0, p1).points_mm, d_min)
        res["A* + smoothing, tip only"].append((True, time.perf_counter() - t, polyline_length(tip), tip))
        for planner, key in (("RRTConnect", "RRTConnect + simplify"), ("RRTstar", "RRT*")):
            res[key].append(ompl_query(valid, lo, hi, p0, p1, planner, args.budget, 0.125))
        for key in ("A* + smoothing, tip only", "RRTConnect + simplify", "RRT*"):
            r = res[key][-1]
            res[key][-1] = r[:3] + (rigid_fraction(anatomy, side, scope, d_min, r[3]) if r[0] else float("nan"),)
    print("\n| planner | success | mean time s | mean path mm (successes) | mean path / ours | "
          "waypoints a straight shaft reaches |")
    print("|---|---:|---:|---:|---:|---:|")
    ours = np.array([r[2] for r in res["ours: shaft-reachable A* + smoothing"]])
    for key, rr in res.items():
        ok = np.array([r[0] for r in rr])
        tt = np.array([r[1] for r in rr])
        ll = np.array([r[2] for r in rr])
        fr = np.array([r[3] if r[3] is not None else 1.0 for r in rr])
        ratio = np.nanmean(ll[ok] / ours[ok]) if ok.any() else float("nan")
        mean_len = np.nanmean(ll[ok]) if ok.any() else float("nan")
        print(f"| {key} | {ok.sum()}/{len(ok)} | {tt.mean():.3f} | {mean_len:.1f} | {ratio:.2f} | "
              f"{100 * np.nanmean(fr[ok]):.0f} % |")
    print(f"\nload average at the end: {os.getloadavg()[0]:.1f} (2 cores shared with other work)")


if __name__ == "__main__":
    main()
