"""Roll smoothing of an angled scope's legs: the closed form against the Jacobi sweeps it replaces.

The planner smooths the roll angles along a leg (ends pinned) with Jacobi sweeps until no
step exceeds half the orientation step limit (:func:`endonav.planning.planner._smooth_rolls`).
Until 2026-12-17 it ran the sweeps (blockwise, a few hundred a leg, up to 2000);
:func:`endonav.planning.planner._laplacian_smoothed` now computes the state after ``k`` sweeps
in closed form (sine transform) and finds the fewest ``k`` by bisection. This script times both
on random roll sequences of leg-like lengths and checks that they agree.

    python benchmarks/bench_roll_smoothing.py
"""

from __future__ import annotations

import datetime
import math
import os
import platform
import time

import numpy as np

from endonav.planning.planner import _laplacian_smoothed


def sweeps(ang: np.ndarray, lim: float, max_sweeps: int) -> np.ndarray:
    """The Jacobi sweeps as the planner ran them, checking before each one (the reference)."""
    ang = ang.copy()
    for _ in range(max_sweeps):
        if np.abs(np.diff(ang)).max() <= lim:
            break
        ang[1:-1] = 0.5 * ang[1:-1] + 0.25 * (ang[:-2] + ang[2:])
    return ang


def _cpu() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    rng = np.random.default_rng(0)
    lim = math.radians(0.5 * 15.0)  # half the planner's 15° orientation step
    print(f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, {_cpu()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}")
    print("| poses in the leg | roll spread | sweeps needed | sweeps (ms) | closed form (ms) | largest difference (rad) |")
    print("|---:|---|---:|---:|---:|---:|")
    for n in (20, 60, 150, 300):
        for spread, scale in (("twist of 1 rad", 1.0), ("random rolls", 3.0)):
            cases = [np.unwrap(np.linspace(0, scale, n) + rng.normal(0, 0.3 * scale, n)) for _ in range(20)]
            t0 = time.perf_counter()
            ref = [sweeps(a, lim, 2000) for a in cases]
            t1 = time.perf_counter()
            new = [_laplacian_smoothed(a, lim, 2000) for a in cases]
            t2 = time.perf_counter()
            needed = []
            for a in cases:
                k, s = 0, a.copy()
                while k < 2000 and np.abs(np.diff(s)).max() > lim:
                    s[1:-1] = 0.5 * s[1:-1] + 0.25 * (s[:-2] + s[2:])
                    k += 1
                needed.append(k)
            diff = max(float(np.abs(r - c).max()) for r, c in zip(ref, new))
            print(f"| {n} | {spread} | {int(np.median(needed))} | {(t1 - t0) / len(cases) * 1e3:.2f} | "
                  f"{(t2 - t1) / len(cases) * 1e3:.3f} | {diff:.1e} |")


if __name__ == "__main__":
    main()
