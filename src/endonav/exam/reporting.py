"""Assemble an examination directory's report: pictures plus ``report.md`` / ``report.html``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from endonav.errors import EndoNavError
from endonav.evaluation.coverage import CoverageMap
from endonav.evaluation.pictures import coverage_heatmap, frame_strip, trajectory_figure
from endonav.evaluation.report import write_report


def read_exam(exam_dir: Path) -> dict:
    """The ``exam.json`` of an examination directory, validated, with a clear error when it is not one.

    Raises
    ------
    EndoNavError
        No ``exam.json``, not JSON, or not an examination (see :func:`endonav.exam.state.validate_exam`).
    """
    from endonav.exam.state import EXAM_FILE, validate_exam
    from endonav.jsonfile import read_json

    path = Path(exam_dir) / EXAM_FILE
    if not path.is_file():
        raise EndoNavError(f"{exam_dir} is not an examination directory: it has no exam.json")
    return validate_exam(read_json(path, "examination file"), path)


def coverage_maps(exam_dir: Path, exam: dict) -> dict[str, CoverageMap]:
    """Per-side coverage maps saved in an examination directory."""
    out = {}
    for side in exam.get("sides", {}):
        p = Path(exam_dir) / side / "coverage.npz"
        if p.is_file():
            out[side] = CoverageMap.load(p)
    return out


def make_report(exam_dir: Path, anatomy, agreements: dict | None = None) -> tuple[Path, Path]:
    """Draw the pictures and write ``report.md`` and ``report.html`` into ``exam_dir``."""
    exam_dir = Path(exam_dir)
    exam = read_exam(exam_dir)
    pics: dict[str, Path] = {}
    maps = coverage_maps(exam_dir, exam)
    if maps:
        pics["Coverage heatmaps"] = coverage_heatmap(maps, exam_dir / "coverage_heatmap.png",
                                                     "Accumulated visualization on the anatomy surface")
    for side, d in exam.get("sides", {}).items():
        planned, executed, names = [], [], []
        for k, p in enumerate(d.get("passes", []), start=1):
            pdir = exam_dir / side / f"pass_{k}"
            try:
                plan = json.loads((pdir / "plan.json").read_text())["plan"]
                planned.append(np.array([q["position_mm"] for q in plan["trajectory"]["poses"]]))
                executed.append(np.load(pdir / "execution.npz")["world_T_tip_mm"][:, :3, 3])
                names.append(p["name"])
            except (OSError, KeyError, ValueError):
                continue
            frames = sorted(pdir.glob("frame_*.png"))
            if frames:
                pics[f"{side} pass {k}: {p['name']} (endoscope frames)"] = frame_strip(
                    frames, pdir / "frames_strip.png", f"{side} pass {k}: {p['name']}")
        if planned and anatomy is not None:
            pics[f"{side} side trajectories"] = trajectory_figure(anatomy, side, planned, executed, names,
                                                                   exam_dir / f"trajectories_{side}.png")
    # Trajectories first, then heatmaps, then frames: the order a reader wants.
    order = sorted(pics, key=lambda c: (0 if "trajector" in c else 1 if "heatmap" in c.lower() else 2, c))
    return write_report(exam_dir, exam, {c: pics[c] for c in order}, agreements)
