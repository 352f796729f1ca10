"""Densifying a pose trajectory and converting it to IK targets: batched against the per-pose loops it replaces.

Every leg the planner hands the arm is densified to 1 mm / 1° steps
(:func:`endonav.robot.reach.densify`) and each dense pose converted to a tip target in
the robot base frame (:func:`endonav.robot.model.world_poses_to_base_m`) before its
sequential IK. Until 2026-12-17 both ran pose by pose (a pinocchio ``exp3`` and a
``ScopePose.from_matrix`` per dense pose, a 4 × 4 frame and a 3 × 3 check per target); an
angled scope's legs, whose rolls turn in 1° steps, have thousands. This script times both on a
random 30° trajectory and checks that they agree.

    python benchmarks/bench_densify.py
"""

from __future__ import annotations

import datetime
import os
import time

import numpy as np
import pinocchio as pin

from endonav.endoscope.scope import ScopePose
from endonav.robot.model import load_robot, orthonormal, world_poses_to_base_m
from endonav.robot.reach import densify
from bench_roll_smoothing import _cpu


def densify_per_pose(poses, max_step_mm: float = 1.0, max_step_deg: float = 1.0):
    """The per-pose loop densify ran before (the reference)."""
    out, src = [poses[0]], [0]
    for i in range(1, len(poses)):
        a, b = poses[i - 1], poses[i]
        Ra, Rb = a.world_T_tip[:3, :3], b.world_T_tip[:3, :3]
        w = pin.log3(orthonormal(Ra.T @ Rb))
        n = int(np.ceil(max(np.linalg.norm(b.position_mm - a.position_mm) / max_step_mm,
                            np.rad2deg(np.linalg.norm(w)) / max_step_deg, 1.0)))
        for k in range(1, n):
            t = k / n
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = Ra @ pin.exp3(w * t), (1 - t) * a.position_mm + t * b.position_mm
            out.append(ScopePose.from_matrix(T, b.optics_deg))
            src.append(i)
        out.append(b)
        src.append(i)
    return out, np.array(src)


def target_per_pose(setup, pose):
    """The per-pose conversion to a base-frame target used before (the reference)."""
    world_T_tip_mm = pose.world_T_tip
    W = setup.world_T_base_mm
    R = W[:3, :3].T @ world_T_tip_mm[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-12:
        R = orthonormal(R)
    return pin.SE3(R, W[:3, :3].T @ (world_T_tip_mm[:3, 3] - W[:3, 3]) / 1000.0)


def main() -> None:
    rng = np.random.default_rng(1)
    setup = load_robot()
    print(f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, {_cpu()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}")
    print("| planned poses | dense poses | densify per pose (ms) | batched (ms) | targets per pose (ms) | batched (ms) "
          "| largest difference |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for n_planned, turn in ((40, 0.05), (120, 0.05), (120, 0.15)):
        p, z, up, poses = np.zeros(3), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]), []
        for _ in range(n_planned):
            p = p + rng.normal(0, 1.5, 3)
            z = z + rng.normal(0, turn, 3)
            z /= np.linalg.norm(z)
            up = up + rng.normal(0, 2 * turn, 3)
            poses.append(ScopePose.from_axis(p, z, up, 30.0))
        t0 = time.perf_counter()
        ref, _ = densify_per_pose(poses)
        t1 = time.perf_counter()
        new, _ = densify(poses)
        t2 = time.perf_counter()
        ref_t = [target_per_pose(setup, q) for q in new]
        t3 = time.perf_counter()
        new_t = world_poses_to_base_m(setup, new)
        t4 = time.perf_counter()
        diff = max(max(float(np.abs(a.world_T_tip - b.world_T_tip).max()) for a, b in zip(ref, new)),
                   max(float(np.abs(a.homogeneous - b.homogeneous).max()) for a, b in zip(ref_t, new_t)))
        print(f"| {n_planned} | {len(new)} | {1e3 * (t1 - t0):.1f} | {1e3 * (t2 - t1):.1f} | {1e3 * (t3 - t2):.1f} | "
              f"{1e3 * (t4 - t3):.1f} | {diff:.1e} |")


if __name__ == "__main__":
    main()
