"""Anatomy I/O timings: saved-head save/load, cached --head resolution, volume and mesh-dir loading.

Run: ``.venv/bin/python benchmarks/bench_anatomy_io.py [--repeat N]``. Prints a markdown table.
The acceptance bound is loading a saved head (~5 M voxels, ~20 meshes) in at most 2 s.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path


def timed(fn, repeat):
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), min(times), out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_anatomy_io."))
    os.environ["ENDONAV_CACHE_DIR"] = str(tmp / "cache")

    import nibabel as nib

    from endonav.anatomy.head import resolve_head
    from endonav.anatomy.headdir import load_head, save_head
    from endonav.anatomy.loaders_mesh import load_mesh_dir
    from endonav.anatomy.loaders_volume import load_label_volume
    from endonav.anatomy.phantom import generate_phantom

    rows = []
    t0 = time.perf_counter()
    head = generate_phantom(0)
    rows.append(("generate_phantom(0)", time.perf_counter() - t0, None))
    n_vox = head.labels.size
    n_faces = sum(len(m.faces) for m in head.meshes.values())
    med, best, _ = timed(lambda: save_head(head, tmp / "demo"), args.repeat)
    rows.append(("save_head (demo)", med, best))
    med, best, _ = timed(lambda: load_head(tmp / "demo"), args.repeat)
    rows.append(("load_head (demo) [bound 2 s]", med, best))
    t0 = time.perf_counter()
    resolve_head("demo")  # cold: generates and fills the cache
    rows.append(("resolve_head('demo') cold cache", time.perf_counter() - t0, None))
    med, best, _ = timed(lambda: resolve_head("demo"), args.repeat)
    rows.append(("resolve_head('demo') warm cache", med, best))
    nib.save(nib.Nifti1Image(head.labels, head.affine), str(tmp / "demo.nii.gz"))
    (tmp / "map.json").write_text(json.dumps([e.to_json() for e in head.label_table]))
    med, best, _ = timed(lambda: load_label_volume(tmp / "demo.nii.gz", tmp / "map.json"), 1)
    rows.append(("load_label_volume (NIfTI, 0.5 mm, meshing)", med, best))
    (tmp / "meshes").mkdir()
    for k, m in head.meshes.items():
        m.export(str(tmp / "meshes" / f"{k}.stl"))
    med, best, _ = timed(lambda: load_mesh_dir(tmp / "meshes", voxel_mm=0.5), 1)
    rows.append(("load_mesh_dir (20 STL, 0.5 mm grid)", med, best))

    print(f"demo head: {n_vox / 1e6:.2f} M voxels, {len(head.meshes)} meshes, {n_faces / 1e6:.2f} M faces\n")
    print("| step | median s | best s |")
    print("|---|---:|---:|")
    for name, med, best in rows:
        print(f"| {name} | {med:.2f} | {'' if best is None else f'{best:.2f}'} |")


if __name__ == "__main__":
    main()
