"""Viewpoint benchmark: seconds per command over every target, both sides, on the demo head.

Run: ``.venv/bin/python benchmarks/bench_viewpoint.py [--head demo]`` (pins itself to one core).

The one-off per-head work (SDF, airway wall, scene graph, and per side the
free-space graph and the shafts of the whole-airway lattice,
:func:`endonav.viewpoint.select.prepare_viewpoints`) is timed separately.
Each command is then timed the first time it runs (its search region's
shafts not yet cached: the realistic case) and again (everything cached).
Wall and CPU time are both reported: on a shared machine wall time also
counts the other jobs' time slices, CPU time is this process's own work.
Prints a markdown table (append it to docs/benchmarks.md).

``--exhaustive inferior_turbinate`` instead prints the upper bound of the
visible fraction of a target over EVERY free-space node inside the nose
(1 mm lattice) × 64 shafts through the nostril (each candidate with ≥ 30 %
of the target in the aperture ray cast, its shaft certified), for both
sides: how the stage's "cannot be seen well" answers were checked.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

STRUCTURES = ["nasal cavity", "inferior turbinate", "middle turbinate", "inferior meatus", "middle meatus",
              "eustachian tube", "choana", "nasopharynx", "septum"]
DIRECTIONS = ["look up", "look down", "look lateral", "look toward the septum", "advance", "withdraw"]


def _timed(fn):
    t, c = time.perf_counter(), time.process_time()
    try:
        out = fn()
    except Exception as exc:  # noqa: BLE001 - a refused target is a result too
        out = exc
    return out, time.perf_counter() - t, time.process_time() - c


def exhaustive(head: str, structure: str, n_shafts: int = 64, optics_deg: float = 0.0) -> None:
    """Best visible fraction of ``structure`` from any feasible pose (both sides), printed."""
    from endonav.access.clearance import shaft_clearance
    from endonav.access.context import side_context
    from endonav.access.freespace import free_space
    from endonav.anatomy.head import resolve_head
    from endonav.anatomy.ontology import structure_key
    from endonav.camera.rays import caster_for
    from endonav.endoscope.calibration import CameraIntrinsics
    from endonav.endoscope.scope import Endoscope
    from endonav.scene.graph import build_scene_graph
    from endonav.viewpoint.scoring import (
        score_candidates,
        target_surface,
        visible_fractions,
    )
    from endonav.viewpoint.select import candidates_at

    anatomy = resolve_head(head)
    scene = build_scene_graph(anatomy)
    scope, K = Endoscope(optics_deg=optics_deg), CameraIntrinsics.default()
    d_min = scope.radius_mm + 0.5
    caster = caster_for(anatomy)
    for side in ("left", "right"):
        t0 = time.perf_counter()
        fs = free_space(anatomy, side, d_min)
        target = target_surface(anatomy, structure_key(structure, side), scene.structure(structure, side).facing_vector)
        best, at, n_cand, n_cast = 0.0, None, 0, 0
        for i0 in range(0, fs.n_nodes, 2000):
            c = candidates_at(side_context(anatomy, side, scope, d_min), np.arange(i0, min(i0 + 2000, fs.n_nodes)),
                              n_shafts, scene.cavity(side).direction("roof"))
            if not len(c):
                continue
            n_cand += len(c)
            R = c.world_R_cameras
            iv = np.concatenate([score_candidates(c.positions_mm[j:j + 2000], R[j:j + 2000], target, K).in_view
                                 for j in range(0, len(c), 2000)])
            idx = np.flatnonzero(iv >= 0.3)
            n_cast += len(idx)
            for j in range(0, len(idx), 400):
                sel = idx[j:j + 400]
                vis, _ = visible_fractions(caster, c.positions_mm[sel], R[sel], target, K)
                ctx = side_context(anatomy, side, scope, d_min)
                _, safe = shaft_clearance(ctx, c.positions_mm[sel], c.shaft_axes[sel])
                vis = np.where(safe, vis, 0.0)
                k = int(np.argmax(vis))
                if vis[k] > best:
                    best, at = float(vis[k]), c.positions_mm[sel[k]]
        print(f"| {head} | {side} | {structure} | {fs.n_nodes} | {n_cand} | {n_cast} | {100 * best:.1f} % | "
              f"{np.round(at, 1).tolist() if at is not None else '-'} | {time.perf_counter() - t0:.0f} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--head", default="demo")
    ap.add_argument("--exhaustive", metavar="STRUCTURE", help="upper bound of one target's visible fraction")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    if args.exhaustive:
        return exhaustive(args.head, args.exhaustive)
    from endonav.access.freespace import free_space
    from endonav.anatomy.head import resolve_head
    from endonav.command.interpret import interpret
    from endonav.endoscope.calibration import CameraIntrinsics
    from endonav.endoscope.scope import Endoscope
    from endonav.scene.graph import build_scene_graph
    from endonav.viewpoint.select import (
        ViewpointConfig,
        pose_at,
        prepare_viewpoints,
        target_viewpoint,
    )

    anatomy = resolve_head(args.head)
    (_, t_head, _) = _timed(lambda: (anatomy.sdf, anatomy.wall))
    scene, t_scene, _ = _timed(lambda: build_scene_graph(anatomy))
    scope, config, K = Endoscope(), ViewpointConfig(), CameraIntrinsics.default()
    rows, prep = [], {}
    for side in ("left", "right"):
        _, t_fs, c_fs = _timed(lambda: free_space(anatomy, side, config.clearance_mm(scope)))
        _, t_sh, c_sh = _timed(lambda: prepare_viewpoints(anatomy, side, scope, config))
        prep[side] = (t_fs, c_fs, t_sh, c_sh, free_space(anatomy, side, config.clearance_mm(scope)).n_nodes)
        fs = free_space(anatomy, side, config.clearance_mm(scope))
        centre = scene.cavity(side).center_mm
        start = None
        for n in np.argsort(np.linalg.norm(fs.nodes_mm - centre, axis=1))[:400]:
            try:
                start = pose_at(anatomy, scene, side, fs.nodes_mm[n], scope, config)
                break
            except Exception:  # noqa: BLE001
                continue
        for words in [f"inspect the {s}" for s in STRUCTURES] + DIRECTIONS:
            (obj,) = interpret(words, scene, side=side)
            cur = start if obj.kind == "direction" else None
            vp, t1, c1 = _timed(lambda: target_viewpoint(anatomy, scene, obj, scope, cur, config, K))
            _, t2, c2 = _timed(lambda: target_viewpoint(anatomy, scene, obj, scope, cur, config, K))
            if isinstance(vp, Exception):
                res = "refused: " + str(vp).split("(best found: ")[-1].rstrip(")") + " best"
            elif obj.kind == "structure":
                res = f"{100 * vp.visible_fraction:.0f} % visible, S {vp.score:.2f}"
            else:
                res = f"f̂·{obj.direction} {vp.s_align:.2f}"
            n = "" if isinstance(vp, Exception) else f"{vp.n_candidates}"
            rows.append((side, words, t1, c1, t2, c2, n, res))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    cpu = "?"
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"## Viewpoint generation ({time.strftime('%Y-%m-%d')}, {platform.machine()} {cpu}, "
          f"{os.cpu_count()} cores, load {load:.1f}, one core pinned)\n")
    print(f"Head `{args.head}`: SDF + airway wall {t_head:.2f} s, scene graph {t_scene:.2f} s (once per head).")
    for side, (t_fs, c_fs, t_sh, c_sh, nn) in prep.items():
        print(f"{side}: free-space graph {t_fs:.2f} s wall / {c_fs:.2f} s CPU ({nn} nodes); whole-airway "
              f"shafts (prepare_viewpoints) {t_sh:.2f} s wall / {c_sh:.2f} s CPU (once per head and side).")
    print()
    print("| side | command | first s (wall / CPU) | again s (wall / CPU) | candidates | result |")
    print("|---|---|---:|---:|---:|---|")
    for side, words, t1, c1, t2, c2, n, res in rows:
        print(f"| {side} | {words} | {t1:.3f} / {c1:.3f} | {t2:.3f} / {c2:.3f} | {n} | {res} |")
    first = np.array([r[2] for r in rows])
    first_cpu = np.array([r[3] for r in rows])
    print(f"\n**{len(rows)} commands: first run median {np.median(first):.3f} s wall / "
          f"{np.median(first_cpu):.3f} s CPU, max {first.max():.3f} s wall / {first_cpu.max():.3f} s CPU; "
          f"{int((first_cpu > 0.5).sum())} above 0.5 s CPU.**")


if __name__ == "__main__":
    main()
