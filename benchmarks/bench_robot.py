"""Robot stage benchmark: IK per pose and per pass, TOPP-RA timing, monitored execution, placement.

Run:  .venv/bin/python benchmarks/bench_robot.py [--planner] [--exam EXAM_DIR]

Passes: the straight insertion test passes of both nostrils of the demo head
(entry along the nasal floor, ±30° roll at depth, exit), densified to
≤ 1 mm / 1° between poses as execution does; with ``--planner`` also the
planner's trajectories to the left/right choana (``plan_pass``: entry, to the choana, exit), and with ``--exam DIR`` the
three passes per side an ``endonav exam --out DIR`` run planned.
Prints a markdown table (CPU time = process time, wall = elapsed). The timing is run twice: as endonav
evaluates TOPP-RA's solution (all samples at once) and with toppra's own ``ParametrizeConstAccel`` (one
sample at a time) in its place, the peer implementation of the same parametrization; both must give the
same duration.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import time

import numpy as np

from endonav.access.context import side_context


def _timed(fn, repeat=1):
    walls, cpus, out = [], [], None
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return out, float(np.median(cpus)), float(np.median(walls))


def _with_toppras_parametrizer(fn):
    """``fn()`` with toppra's ParametrizeConstAccel evaluating the solution instead of endonav's."""
    import endonav.robot.timing as timing
    from toppra.parametrizer import ParametrizeConstAccel

    ours = timing._ConstAccelTiming
    timing._ConstAccelTiming = ParametrizeConstAccel
    try:
        return fn()
    finally:
        timing._ConstAccelTiming = ours


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--planner", action="store_true", help="also time the planner's choana trajectories")
    ap.add_argument("--exam", help="also time the passes planned in an exam directory (<side>/pass_<k>/plan.json)")
    args = ap.parse_args()

    from endonav.anatomy.contact import DEFAULT_SAFETY
    from endonav.anatomy.phantom import generate_phantom
    from endonav.endoscope.scope import Endoscope
    from endonav.robot.ik import solve_ik, solve_ik_cold, solve_trajectory
    from endonav.robot.model import load_robot, world_pose_to_base_m
    from endonav.robot.placement import place_base
    from endonav.robot.timing import time_parameterize
    from endonav.robot.trajectory import insertion_trajectory
    from endonav.sim.execute import execute
    from endonav.sim.monitor import SafetyMonitor
    from endonav.sim.run import densify

    head = generate_phantom(0)
    head.sdf  # built once, not part of any timing
    robot = load_robot()
    (setup, placement), cpu_place, wall_place = _timed(lambda: place_base(robot, head))

    passes = {f"insertion {s}": (s, list(insertion_trajectory(head, s).poses)) for s in ("left", "right")}
    if args.planner:
        from endonav.access.entry import entry_axis
        from endonav.planning.pass_plan import plan_pass
        from endonav.planning.planner import PlannerConfig

        for s, goal in (("left", (-7.0, -70.0, 12.0)), ("right", (7.0, -70.0, 12.0))):
            try:
                scope = Endoscope()
                ent = entry_axis(side_context(head, s, scope, PlannerConfig().clearance_mm(scope)))
                goal_pose = scope.pose(goal, np.asarray(goal) - ent.inside.position_mm)
                pp = plan_pass(head, s, [goal_pose], scope, names=["choana"])
                passes[f"planner pass to choana {s}"] = (s, list(pp.trajectory.poses))
            except Exception as exc:  # the planner is another stage: report, do not fail the bench
                print(f"(planner {s} skipped: {exc})")

    if args.exam:
        from pathlib import Path

        from endonav.robot.trajectory import load_plan

        for f in sorted(Path(args.exam).glob("*/pass_*/plan.json")):
            (_, traj), = load_plan(f)
            passes[f"exam {traj.side} {f.parent.name.replace('_', ' ')}"] = (traj.side, list(traj.poses))

    rows = []
    data = setup.model.createData()
    for name, (side, poses) in passes.items():
        dense, _ = densify(poses)
        ik, cpu_ik, wall_ik = _timed(lambda: solve_trajectory(setup, dense), repeat=3)
        # One warm-started DLS solve: re-solve each pose from the previous solution (what the loop does).
        targets = [world_pose_to_base_m(setup, p) for p in dense]
        w = time.process_time()
        for i in range(1, len(targets)):
            solve_ik(setup, targets[i], ik.q[i - 1], data=data)
        per_solve_ms = 1e3 * (time.process_time() - w) / (len(targets) - 1)
        _, cpu_cold, wall_cold = _timed(lambda: solve_ik_cold(setup, targets[len(targets) // 2], data=data))
        traj, cpu_topp, wall_topp = _timed(lambda: time_parameterize(setup, ik.q))
        peer, cpu_peer, _ = _timed(lambda: _with_toppras_parametrizer(lambda: time_parameterize(setup, ik.q)))
        if peer.duration != traj.duration or not np.array_equal(peer.q, traj.q):
            raise SystemExit(f"{name}: toppra's parametrizer gives another trajectory ({peer.duration} s against "
                             f"{traj.duration} s)")
        # the examination's tissue-aware monitor (mucosa may be pressed within limits, bone never)
        mon = SafetyMonitor(head, side, Endoscope(), setup.q_lower, setup.q_upper,
                            setup.velocity_limit, setup.joint_names, safety_model=DEFAULT_SAFETY)
        log, cpu_exec, wall_exec = _timed(lambda: execute(setup, traj, mon))
        rows.append((name, len(poses), len(dense), 1e3 * cpu_ik / len(dense), per_solve_ms,
                     float(ik.iterations[1:].mean()), 1e3 * cpu_ik, 1e3 * cpu_cold, cpu_topp,
                     cpu_peer, traj.duration, cpu_exec, len(log.times), log.completed))

    cpu = "unknown"
    try:
        cpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        cpu = next(ln.split(":", 1)[1].strip() for ln in cpu.splitlines() if ln.startswith("Model name"))
    except Exception:
        pass
    print(f"## Robot (bench_robot.py) — {time.strftime('%Y-%m-%d')}, {platform.machine()}, {cpu}, "
          f"{os.cpu_count()} cores shared, load average {os.getloadavg()[0]:.1f} at start\n")
    print(f"Panda (example-robot-data), scope mount 225 mm; base placement: {placement.description}, "
          f"{placement.reached}/{placement.total} test poses, joint margin {100 * placement.min_margin:.0f}%; "
          f"placement search over {placement.candidates} bases: {wall_place:.2f} s wall ({cpu_place:.2f} s CPU).\n")
    print("CPU times (process time; the machine is shared, wall times are several times larger).\n")
    print("| pass | planned poses | dense poses | IK ms/pose (trajectory loop) | one warm DLS solve ms | "
          "mean iterations | IK total ms per pass | cold-start solve ms | TOPP-RA s | TOPP-RA s, toppra's parametrizer | "
          "execution time s | execute+monitor s (100 Hz) | steps | completed |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.3f} | {r[4]:.3f} | {r[5]:.2f} | {r[6]:.0f} | {r[7]:.1f} | "
              f"{r[8]:.2f} | {r[9]:.2f} | {r[10]:.1f} | {r[11]:.2f} | {r[12]} | {'yes' if r[13] else 'NO'} |")


if __name__ == "__main__":
    main()
