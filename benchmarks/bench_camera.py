"""Camera benchmark: frames/s and rays/s of the virtual endoscope on the demo head, ONE core.

Run: ``.venv/bin/python benchmarks/bench_camera.py`` (pins itself to one CPU).
Prints a markdown table; the results are recorded in docs/benchmarks.md.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np


def _time_ms(fn, repeat: int) -> tuple[float, float]:
    """Median CPU time and median wall time of ``fn`` in ms over ``repeat`` calls (after one warm-up).

    The process is pinned to one core and single-threaded, so its CPU time is
    the work on one core; wall time also counts time-slicing on a shared machine.
    """
    fn()
    cpu, wall = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn()
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - t)
    return 1e3 * float(np.median(cpu)), 1e3 * float(np.median(wall))


def main() -> None:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    from endonav.anatomy.head import resolve_head
    from endonav.camera.backward import backward_view, fisheye_rays
    from endonav.camera.observe import observe
    from endonav.camera.rays import RayCaster
    from endonav.camera.render import render_view
    from endonav.endoscope.calibration import CameraIntrinsics
    from endonav.endoscope.scope import ScopePose

    head = resolve_head("demo")
    t = time.perf_counter()
    wall = head.wall
    t_wall = time.perf_counter() - t
    t = time.perf_counter()
    caster = RayCaster.from_anatomy(head)
    t_build = time.perf_counter() - t
    K = CameraIntrinsics.default()
    m = int(K.aperture_mask.sum())

    # Poses along the left cavity looking back at the middle turbinate and posteriorly.
    mt = wall.mesh.triangles_center[wall.faces_of("middle_turbinate_left")].mean(0)
    tips = [np.array([-8.0, y, 23.5]) for y in np.linspace(-14, -26, 8)]
    poses = [ScopePose.looking_at(p, mt + [0, 0, dz], roll_deg=r) for p in tips for dz, r in ((0, 0), (-8, 30))]
    render_view(caster, poses[0], K)  # shading attributes are built once per caster
    i = iter(range(10**9))

    def frame(shade=True):
        return render_view(caster, poses[next(i) % len(poses)], K, shade_image=shade)

    T = poses[0].world_T_camera
    d = K.pixel_rays() @ T[:3, :3].T
    o32 = np.repeat(T[:3, 3][None].astype(np.float32), m, 0)
    d32 = d.astype(np.float32)
    Kq = K.scaled(0.25)
    mq = int(Kq.aperture_mask.sum())
    nostril = head.nostrils["left"]
    fh = caster.first_hits(T[:3, 3], d)  # segments to the surface points the camera sees: a visibility test
    seg_o = np.repeat(T[:3, 3][None], len(fh.ray), 0)
    seg_t = seg_o + fh.distance_mm[:, None] * d[fh.ray]
    cases = [
        ("render_view 256×256, shaded (colour+depth+labels)", lambda: frame(True), 60, m),
        ("render_view 256×256, geometry only (depth+labels)", lambda: frame(False), 60, m),
        ("RayCaster.first_hits (Embree + exact float64 depth)", lambda: caster.first_hits(T[:3, 3], d), 60, m),
        ("raw embreex scene.run (float32, first hit id only)", lambda: caster._scene.run(o32, d32), 60, m),
        ("RayCaster.unoccluded (any-hit segments to seen points)", lambda: caster.unoccluded(seg_o, seg_t, 0.25), 60,
         len(seg_o)),
        (f"observe 16 poses at 64×64 ({mq} px/pose)", lambda: observe(caster, poses, Kq), 10, 16 * mq),
        ("backward_view 96×96 fisheye 150°", lambda: backward_view(caster, tips[3], nostril, resolution=96), 20,
         int((fisheye_rays(150.0, 96)[0]).sum())),
    ]
    rows = [(name, *_time_ms(fn, n), rays) for name, fn, n, rays in cases]

    cpu = "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    print(f"## Camera (bench_camera.py) — {time.strftime('%Y-%m-%d')}, {platform.machine()}, {cpu}, 1 core pinned\n")
    print(f"Demo head airway wall: {len(wall.mesh.faces)} faces (built in {t_wall:.2f} s); "
          f"Embree scene build {t_build:.2f} s. Image 256×256, aperture {m} px, FOV {K.fov_deg:.0f}°.\n")
    print(f"Load average at start: {os.getloadavg()[0]:.1f} (2 cores shared); CPU time = work on the one core.\n")
    print("| what | CPU ms/call | wall ms/call | calls/s (CPU) | rays/s (CPU) |")
    print("|---|---:|---:|---:|---:|")
    for name, cpu, wall_ms, rays in rows:
        print(f"| {name} | {cpu:.2f} | {wall_ms:.2f} | {1e3 / cpu:.1f} | {rays / cpu * 1e3 / 1e6:.2f} M |")


if __name__ == "__main__":
    main()
