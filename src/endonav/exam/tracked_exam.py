"""A tracked manual examination as an examination directory that ``compare`` accepts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from endonav.camera.rays import caster_for
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.evaluation.coverage import CoverageMap
from endonav.evaluation.tracked import import_tracked
from endonav.exam.run import ExamConfig, _atomic_write_json, _by_structure, side_samples


def write_tracked_exam(anatomy, head: str, side: str, out_dir, poses_csv, hand_eye_json, fiducials_json,
                       points=None, fps: float = 2.0, config: ExamConfig | None = None) -> dict:
    """Register the tracked examination, evaluate its coverage on the standard samples, write ``out_dir``.

    Poses are thinned to ``fps`` per second of tracked time (the same frame
    rate the robot examination is evaluated at).
    """
    cfg = config or ExamConfig()
    out = Path(out_dir)
    (out / side).mkdir(parents=True, exist_ok=True)
    exam = import_tracked(anatomy.wall.mesh, poses_csv, hand_eye_json, fiducials_json, points)
    t = exam.times_s - exam.times_s[0]
    keep = np.unique(np.searchsorted(t, np.arange(0.0, t[-1] + 1e-9, 1.0 / fps)).clip(0, len(t) - 1))
    frames = exam.anatomy_T_camera[keep]
    cov = CoverageMap(side_samples(anatomy, side, cfg.sample_spacing_mm))
    cov.add_views(caster_for(anatomy), frames, CameraIntrinsics.default())
    cov.save(out / side / "coverage.npz")
    np.save(out / side / "camera_poses.npy", frames)
    state = {"head": head, "kind": "tracked", "registration": exam.to_json(),
             "sides": {side: {"passes": [], "coverage": _by_structure(cov.coverage()),
                              "soft_coverage": _by_structure(cov.soft_coverage())}}, "complete": True}
    _atomic_write_json(out / "exam.json", state)
    (out / "registration.json").write_text(json.dumps(exam.to_json(), indent=1))
    return state
