"""Monitored execution, one control step at a time against blocks of steps (``SafetyMonitor.check_steps``).

Run:  .venv/bin/python benchmarks/bench_monitor.py [--exam EXAM_DIR] [--repeat N] [--blocks 32,64,128,256]

Pass: the demo head's left straight insertion (tests/robot/robot_cases.py: planned on the tissue view,
4 mm scope, the Panda placed beside the head), monitored in tissue mode as the planner's passes are: the
scope touches mucosa for most of its 57 s. With ``--exam DIR`` also every pass an ``endonav demo`` /
``endonav exam --out DIR`` run executed (``<side>/pass_<k>/joint_trajectory.json``, re-run on the exam's
head, scope, arm, base and safety model).

* step by step: the execution loop as it was before blocks, forward kinematics of one step, then
  :meth:`SafetyMonitor.check`;
* batched: :func:`endonav.sim.execute.execute` (forward kinematics and ``check_steps`` in blocks of
  ``BLOCK_STEPS``).

Each is run on a fresh monitor (median of ``--repeat``) after one warm-up run (the head's derived
fields: hard-tissue distance, nearest tissue label, wall vertex tree). ``identical``: tip frames, stop,
contact statistics and contact points are equal, bit for bit. Prints markdown tables (CPU time = process
time, wall = elapsed).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(1, str(Path(__file__).resolve().parent.parent))
from bench_exam import machine  # noqa: E402  (the examination benchmark's)
from bench_robot import _timed  # noqa: E402  (wall and CPU medians, as the robot benchmark times)
from tests.sim.test_monitor_batch import _stepwise as stepwise_log  # noqa: E402  (the tests' reference loop)


def _stepwise(setup, trajectory, monitor):
    """The execution loop one control step at a time (the tests' reference loop); tips, stop, contact points."""
    log = stepwise_log(setup, trajectory, monitor)
    return log.world_T_tip_mm, log.stop, log.contact


def _same(a, b) -> bool:
    """Whether two runs (tips, stop, monitor, contact points) agree bit for bit."""
    (tips_a, stop_a, mon_a, c_a), (tips_b, stop_b, mon_b, c_b) = a, b
    if not (np.array_equal(tips_a, tips_b) and stop_a == stop_b):
        return False
    if mon_a.tissue:
        return mon_a.contact_stats() == mon_b.contact_stats() and c_a.structures == c_b.structures and all(
            np.array_equal(getattr(c_a, k), getattr(c_b, k)) for k in c_a.ARRAYS)
    return True


def _demo_pass():
    """(setup, anatomy, side, scope, safety model, trajectory) of the demo head's left insertion."""
    from endonav.access.tissue import tissue_view
    from endonav.anatomy.contact import DEFAULT_SAFETY
    from endonav.anatomy.phantom import generate_phantom
    from endonav.endoscope.scope import Endoscope
    from endonav.robot.ik import solve_trajectory
    from endonav.robot.model import load_robot
    from endonav.robot.placement import place_base
    from endonav.robot.timing import time_parameterize
    from endonav.robot.trajectory import insertion_trajectory
    from endonav.sim.run import densify

    head = generate_phantom(0)
    view = tissue_view(head, DEFAULT_SAFETY)
    setup, _ = place_base(load_robot(), head)
    dense, _ = densify(list(insertion_trajectory(view, "left").poses))
    traj = time_parameterize(setup, solve_trajectory(setup, dense).q)
    return setup, view, "left", Endoscope(), None, traj


def _exam_passes(exam_dir: Path):
    """{name: (setup, anatomy, side, scope, safety model, trajectory)} of the passes an examination executed."""
    from endonav.anatomy.contact import SafetyModel
    from endonav.anatomy.head import resolve_head
    from endonav.endoscope.catalogue import scope_from_spec
    from endonav.robot.model import arm_for, load_arm
    from endonav.robot.timing import JointTrajectory

    d = json.loads((exam_dir / "exam.json").read_text())
    head = resolve_head(d["head"])
    if head.fingerprint != d["anatomy"]:
        raise SystemExit(f"{exam_dir} examined another version of head {d['head']!r} ({d['anatomy']}, now "
                         f"{head.fingerprint}); run the examination again")
    scope = scope_from_spec(f"{d['scope']['diameter_mm']:g}/{d['scope']['optics_deg']:g}", "--scope")
    setup = load_arm(arm_for(d["arm"], scope.optics_deg), endoscope=scope).with_base(
        np.asarray(d["robot_base"]["world_T_base_mm"], float))
    model = SafetyModel.from_json(d["safety"])
    out = {}
    for f in sorted(exam_dir.glob("*/pass_*/joint_trajectory.json")):
        side = f.parent.parent.name
        traj = JointTrajectory.from_json(json.loads(f.read_text()))
        out[f"exam {side} {f.parent.name.replace('_', ' ')}"] = (setup, head, side, scope, model, traj)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--exam", help="also time the passes an examination directory executed")
    ap.add_argument("--repeat", type=int, default=3, help="runs per timing (median)")
    ap.add_argument("--blocks", default="32,64,128,256", help="block sizes timed on the first pass")
    args = ap.parse_args()

    from endonav.sim.execute import BLOCK_STEPS, execute
    from endonav.sim.monitor import SafetyLimits, SafetyMonitor

    load0 = os.getloadavg()[0]
    passes = {"demo insertion left (4 mm)": _demo_pass()}
    if args.exam:
        passes.update(_exam_passes(Path(args.exam)))

    rows, sweep = [], []
    for name, (setup, anatomy, side, scope, model, traj) in passes.items():
        def monitor():
            return SafetyMonitor(anatomy, side, scope, setup.q_lower, setup.q_upper, setup.velocity_limit,
                                 setup.joint_names, SafetyLimits(), safety_model=model)

        def one(m=None):
            m = m or monitor()
            return (*_stepwise(setup, traj, m)[:2], m, m.contact_points() if m.tissue else None)

        def blocked(block=BLOCK_STEPS):
            m = monitor()
            log = execute(setup, traj, m, block_steps=block)
            return log.world_T_tip_mm, log.stop, m, log.contact

        ref = one()  # warm-up (the head's derived fields), and the reference
        _, cpu_step, wall_step = _timed(one, args.repeat)
        new, cpu_block, wall_block = _timed(blocked, args.repeat)
        rows.append((name, len(ref[0]), cpu_step, wall_step, cpu_block, wall_block, _same(ref, new),
                     ref[1].check if ref[1] else "none"))
        if not sweep:
            for b in (int(x) for x in args.blocks.split(",") if x.strip()):
                out, cpu, wall = _timed(lambda b=b: blocked(b), args.repeat)
                sweep.append((b, cpu, wall, _same(ref, out)))

    print(f"## Monitored execution (bench_monitor.py) — {time.strftime('%Y-%m-%d %H:%M %Z')}, {platform.machine()}, "
          f"{machine()}, load average {load0:.1f} at start, {os.getloadavg()[0]:.1f} at the end\n")
    print(f"100 Hz control; batched = blocks of {BLOCK_STEPS} steps; median of {args.repeat} runs after a warm-up; "
          "CPU = process time.\n")
    print("| pass | steps | stop | step by step CPU s | batched CPU s | speed-up (CPU) | step by step µs/step | "
          "batched µs/step | step by step wall s | batched wall s | identical |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[7]} | {r[2]:.2f} | {r[4]:.2f} | {r[2] / r[4]:.1f}× | {1e6 * r[2] / r[1]:.0f} | "
              f"{1e6 * r[4] / r[1]:.0f} | {r[3]:.2f} | {r[5]:.2f} | {'yes' if r[6] else 'NO'} |")
    if len(rows) > 1:
        n, c1, c2 = sum(r[1] for r in rows[1:]), sum(r[2] for r in rows[1:]), sum(r[4] for r in rows[1:])
        print(f"| all exam passes | {n} | | {c1:.2f} | {c2:.2f} | {c1 / c2:.1f}× | {1e6 * c1 / n:.0f} | "
              f"{1e6 * c2 / n:.0f} | {sum(r[3] for r in rows[1:]):.2f} | {sum(r[5] for r in rows[1:]):.2f} | "
              f"{'yes' if all(r[6] for r in rows[1:]) else 'NO'} |")
    print(f"\nBlock size, {rows[0][0]}:\n")
    print("| block steps | CPU s | wall s | identical |")
    print("|---:|---:|---:|---|")
    for b, c, w, same in sweep:
        print(f"| {b} | {c:.2f} | {w:.2f} | {'yes' if same else 'NO'} |")


if __name__ == "__main__":
    main()
