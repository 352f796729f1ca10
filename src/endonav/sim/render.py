"""The virtual endoscope along an executed run: observations (and frames on request).

This is the one place the simulation calls the camera (:mod:`endonav.camera`):
executed tip poses are sampled at a frame rate, observed (surface points per
pixel, what coverage evaluation accumulates) and optionally rendered to PNG.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from endonav.errors import EndoNavError
from endonav.sim.execute import ExecutionLog

DEFAULT_FPS = 2.0


def frame_steps(log: ExecutionLog, fps: float) -> np.ndarray:
    """Control-step indices of the frames at ``fps`` (always including the last step), shape (F,)."""
    if not (fps > 0):
        raise EndoNavError(f"frame rate {fps} must be positive")
    every = max(1, int(round(log.rate_hz / fps)))
    steps = np.arange(0, len(log.times), every)
    if len(log.times) and steps[-1] != len(log.times) - 1:
        steps = np.append(steps, len(log.times) - 1)
    return steps


def observe_execution(anatomy, log: ExecutionLog, fps: float = DEFAULT_FPS, *, intrinsics=None,
                      frames_dir: Path | str | None = None, max_depth_mm: float | None = None):
    """Observations of the executed run, and PNG frames when ``frames_dir`` is given.

    Parameters
    ----------
    anatomy : Anatomy
    log : ExecutionLog
    fps : float
        Frames per second of simulated time.
    intrinsics : CameraIntrinsics, optional
        Camera model (default the camera module's default).
    frames_dir : path, optional
        Write ``frame_<step>.png`` there.

    Returns
    -------
    endonav.camera.observe.Observations
        One pose per frame.
    """
    from endonav.camera.observe import observe

    steps = frame_steps(log, fps)
    from endonav.endoscope.scope import ScopePose

    poses = [ScopePose.from_matrix(log.world_T_tip_mm[k], log.optics_deg) for k in steps]
    obs = observe(anatomy, poses, intrinsics, max_depth_mm=max_depth_mm)
    if frames_dir is not None:
        from endonav.camera.render import render_view

        out = Path(frames_dir)
        out.mkdir(parents=True, exist_ok=True)
        for k, pose in zip(steps, poses):
            render_view(anatomy, pose, intrinsics).save_png(out / f"frame_{int(k):06d}.png")
    return obs
