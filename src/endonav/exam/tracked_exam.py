"""A tracked manual examination as an examination directory that ``compare`` accepts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from endonav.anatomy.ontology import Side
from endonav.camera.rays import caster_for
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.errors import EndoNavError
from endonav.evaluation.coverage import CoverageMap
from endonav.evaluation.tracked import import_tracked
from endonav.exam.run import ExamConfig, _atomic_write_json, _by_structure, side_samples
from endonav.exam.state import EXAM_FILE, refuse_foreign, remove_exam_files


def check_tracked_out(out_dir, option: str = "--out") -> Path:
    """Check, before any work, that a tracked examination may be written in ``out_dir``.

    It may be new, empty, or hold an earlier tracked import (which is replaced);
    a robot examination or a folder of other files is refused.

    Raises
    ------
    EndoNavError
    """
    from endonav.outputs import check_output_dir

    out = check_output_dir(Path(out_dir).expanduser(), option)
    path = out / EXAM_FILE
    if path.exists() or path.is_symlink():
        try:
            kind = json.loads(path.read_text()).get("kind")
        except (OSError, ValueError, AttributeError):
            kind = None
        if kind != "tracked":
            raise EndoNavError(f"{option} {out} already holds an examination that is not a tracked import "
                               f"({path.name}); an import replaces only an earlier import: choose a new or empty "
                               f"{option}")
    else:
        refuse_foreign(out, option)
    return out


def write_tracked_exam(anatomy, head: str, side: Side, out_dir, poses_csv, hand_eye_json, fiducials_json,
                       points=None, fps: float = 2.0, config: ExamConfig | None = None) -> dict:
    """Register the tracked examination, evaluate its coverage on the standard samples, write ``out_dir``.

    Poses are thinned to ``fps`` per second of tracked time (the same frame
    rate the robot examination is evaluated at). An earlier tracked import in
    ``out_dir`` is replaced once the new one is computed (see :func:`check_tracked_out`).
    """
    cfg = config or ExamConfig()
    out = check_tracked_out(out_dir)
    exam = import_tracked(anatomy.wall.mesh, poses_csv, hand_eye_json, fiducials_json, points)
    t = exam.times_s - exam.times_s[0]
    keep = np.unique(np.searchsorted(t, np.arange(0.0, t[-1] + 1e-9, 1.0 / fps)).clip(0, len(t) - 1))
    frames = exam.anatomy_T_camera[keep]
    cov = CoverageMap(side_samples(anatomy, side, cfg.sample_spacing_mm))
    cov.add_views(caster_for(anatomy), frames, CameraIntrinsics.default())
    remove_exam_files(out)  # the earlier import's files (its other side, its report): nothing else
    (out / side).mkdir(parents=True, exist_ok=True)
    cov.save(out / side / "coverage.npz")
    np.save(out / side / "camera_poses.npy", frames)
    state = {"head": head, "kind": "tracked", "registration": exam.to_json(),
             "sides": {side: {"passes": [], "coverage": _by_structure(cov.coverage()),
                              "soft_coverage": _by_structure(cov.soft_coverage())}}, "complete": True}
    _atomic_write_json(out / EXAM_FILE, state)
    (out / "registration.json").write_text(json.dumps(exam.to_json(), indent=1))
    return state
