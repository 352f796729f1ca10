"""Benchmark: building the scene graph of a head (bound: 1 s after the anatomy is loaded).

Run: ``.venv/bin/python benchmarks/bench_scene.py [--seeds 0 1 2] [--repeats 5]``

Rows
----
* ``build_scene_graph`` — from a loaded head (label volume, meshes and nostrils,
  as ``resolve_head`` returns it). The scene graph uses no other cached derived
  data (not ``anatomy.sdf`` nor ``anatomy.wall``): its only derived data are
  its own (voxel moments, a cropped ``edt`` of each nasal fossa), built inside
  the timed call, so cold and warm are the same work.
* ``first call in a fresh process`` — includes importing the scene modules and edt.
* ``without meshes`` — the structures are meshed on the fly (half resolution).
* ``NasalSeg-style`` — cavities and nasopharynx only.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path


def _median_best(fn, repeats: int) -> tuple[float, float, float]:
    """Median and best wall time, and median CPU time of this process (s)."""
    times, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(times), min(times), statistics.median(cpu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2, 3, 4])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    cold = subprocess.run(
        [sys.executable, "-c",
         "import time; from endonav.anatomy.head import resolve_head; a = resolve_head('demo'); "
         "t = time.perf_counter(); from endonav.scene.graph import build_scene_graph; build_scene_graph(a); "
         "print(time.perf_counter() - t)"],
        capture_output=True, text=True, check=True)
    cold_s = float(cold.stdout.strip().splitlines()[-1])

    from endonav.anatomy.head import resolve_head
    from endonav.anatomy.model import Anatomy
    from endonav.scene.graph import build_scene_graph

    rows = [("first call in a fresh process (demo, imports included)", cold_s, None, None)]
    worst = 0.0
    for seed in args.seeds:
        head = resolve_head(f"phantom:{seed}")
        med, best, cpu = _median_best(lambda: build_scene_graph(head), args.repeats)
        worst = max(worst, med)
        rows.append((f"build_scene_graph phantom:{seed} ({head.labels.size / 1e6:.2f} M voxels)", med, best, cpu))
    head = resolve_head("phantom:0")
    bare = Anatomy(head.labels, head.affine, head.label_table, head.nostrils, {}, {})
    rows.append(("build_scene_graph phantom:0 without meshes (meshed on the fly)",
                 *_median_best(lambda: build_scene_graph(bare), max(1, args.repeats // 2))))

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from scene.synthetic import synthetic_head

    ns = synthetic_head(nasalseg=True)
    rows.append(("build_scene_graph NasalSeg-style synthetic (cavities + nasopharynx)",
                 *_median_best(lambda: build_scene_graph(ns), args.repeats)))

    try:
        cpu = next(l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor()
    print(f"Machine: {platform.machine()}, {cpu}; python {platform.python_version()}; {time.strftime('%Y-%m-%d')}")
    load = open("/proc/loadavg").read().split()[0] if Path("/proc/loadavg").exists() else "?"
    print(f"load average at the end: {load} (on {len(__import__('os').sched_getaffinity(0))} cores)")
    print("| step | median wall s | best wall s | median CPU s |")
    print("|---|---:|---:|---:|")
    fmt = lambda v: "" if v is None else f"{v:.3f}"  # noqa: E731
    for name, med, best, cpu in rows:
        print(f"| {name} | {med:.3f} | {fmt(best)} | {fmt(cpu)} |")
    print(f"\nworst median over phantom seeds: {worst:.3f} s (bound 1 s): {'OK' if worst <= 1.0 else 'OVER'}")


if __name__ == "__main__":
    main()
