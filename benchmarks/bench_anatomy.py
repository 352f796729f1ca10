"""Phantom benchmark: generation time per head (seeds 0–4), and save / load time of a head directory.

Run: ``.venv/bin/python benchmarks/bench_anatomy.py`` (pins itself to one CPU).
Targets: generation ≤ 10 s per head, loading a saved head ≤ 2 s. Prints a
markdown table; the results are recorded in docs/benchmarks.md.
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from pathlib import Path


def _timed(fn):
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t, time.process_time() - c


def main(seeds=(0, 1, 2, 3, 4)) -> None:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    from endonav.anatomy.phantom import generate_phantom
    from endonav.anatomy.render import render_anatomy

    try:
        from endonav.anatomy.headdir import load_head, save_head
    except ImportError:  # the I/O module is optional for this benchmark
        load_head = save_head = None

    load_avg = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"machine: {platform.machine()}, {platform.processor() or 'cpu'}; load average {load_avg:.1f}; 1 core")
    print()
    print("| seed | voxels | meshes / faces | generate wall s | generate CPU s | save s | load s | render s |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            head, gw, gc = _timed(lambda: generate_phantom(seed))
            faces = sum(len(m.faces) for m in head.meshes.values())
            save_s = load_s = float("nan")
            if save_head is not None:
                d = Path(tmp) / f"head{seed}"
                _, save_s, _ = _timed(lambda: save_head(head, d))
                _, load_s, _ = _timed(lambda: load_head(d))
            _, render_s, _ = _timed(lambda: render_anatomy(head, Path(tmp) / f"head{seed}.png"))
            print(f"| {seed} | {head.labels.size / 1e6:.2f} M | {len(head.meshes)} / {faces / 1e6:.2f} M "
                  f"| {gw:.2f} | {gc:.2f} | {save_s:.2f} | {load_s:.2f} | {render_s:.2f} |")


if __name__ == "__main__":
    main()
