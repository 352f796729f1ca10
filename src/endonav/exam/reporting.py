"""Assemble an examination directory's report: pictures plus ``report.md`` / ``report.html``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from endonav.errors import EndoNavError
from endonav.evaluation.coverage import CoverageMap
from endonav.evaluation.pictures import (
    contact_map,
    coverage_heatmap,
    frame_strip,
    side_wall_points,
    trajectory_figure,
)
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


def side_contact(exam_dir: Path, exam: dict, side: str) -> tuple[object, int, int]:
    """Where the scope pressed on one side, over its passes' saved contact maps.

    Returns
    -------
    contact : ContactPoints or None
        The passes' contact points together (None: no pass saved any).
    recorded, executed : int
        Passes with a saved contact map / with a saved execution (a contact map counts only beside
        its execution).
    """
    from endonav.sim.execute import CONTACT_MAP_FILE
    from endonav.sim.monitor import ContactPoints

    found, executed = [], 0
    for k, _ in enumerate(exam.get("sides", {}).get(side, {}).get("passes", []), start=1):
        pdir = Path(exam_dir) / side / f"pass_{k}"
        if not (pdir / "execution.npz").is_file():  # not executed (a contact map there would be stale)
            continue
        executed += 1
        try:
            found.append(ContactPoints.load(pdir / CONTACT_MAP_FILE))
        except (OSError, KeyError, ValueError):
            continue
    return (ContactPoints.concatenate(found) if found else None), len(found), executed


def contact_pictures(exam_dir: Path, exam: dict, anatomy, maps: dict) -> dict[str, Path]:
    """One contact map per side with passes (``contact_map_<side>.png``): the wall coloured by indentation.

    The wall is the anatomy's (the side's structures and the shared ones), else
    the side's coverage samples, else the contact points alone. A side whose
    passes touched nothing says "no contact".
    """
    from endonav.anatomy.contact import DEFAULT_SAFETY

    limit = float((exam.get("safety") or {}).get("max_indentation_mm", DEFAULT_SAFETY.max_indentation_mm))
    pics = {}
    for side, d in exam.get("sides", {}).items():
        if side not in ("left", "right") or not d.get("passes"):
            continue
        contact, recorded, executed = side_contact(exam_dir, exam, side)
        if anatomy is not None:
            wall = side_wall_points(anatomy, side)
        elif side in maps:
            wall = maps[side].samples.points_mm
        else:
            wall = np.zeros((0, 3))
        n = len(d["passes"])
        if contact is not None and len(contact):
            names = ", ".join(contact.to_json()["structures"])
            summary = (f"deepest indentation {contact.max_indentation_mm:.2f} mm (limit {limit:.2f} mm); "
                       f"{len(contact)} wall points pressed over {recorded} executed pass(es) of {n}; "
                       f"tissue pressed: {names}")
            note = "no contact"  # not shown: the wall is coloured
        elif contact is not None:
            summary, note = f"no contact over {recorded} executed pass(es) of {n}", "no contact"
        elif executed:
            summary, note = "no contact map saved with these passes", "no contact recorded"
        else:
            summary, note = "no pass of this side was executed", "no contact (nothing executed)"
        points = contact.points_mm if contact is not None else np.zeros((0, 3))
        depth = contact.indentation_mm if contact is not None else np.zeros(0)
        pics[f"{side} side contact map"] = contact_map(
            wall, points, depth, side, Path(exam_dir) / f"contact_map_{side}.png", max_indentation_mm=limit,
            summary=summary, no_contact=note)
    return pics


def draw_pictures(exam_dir: Path, anatomy) -> dict[str, Path]:
    """The report's pictures of an examination directory, drawn there, in the order a reader wants them.

    Each side's trajectories, the coverage heatmaps, beside them each side's contact map
    (:func:`contact_pictures`), then the passes' endoscope frames. None of them needs the
    visibility upper bound, so the examination can have them drawn while the last side's bound
    is computed (``Examination.run(meanwhile=...)``).

    Returns
    -------
    dict of str to Path
        Caption → picture file.
    """
    exam_dir = Path(exam_dir)
    exam = read_exam(exam_dir)
    pics: dict[str, Path] = {}
    maps = coverage_maps(exam_dir, exam)
    if maps:
        pics["Coverage heatmaps"] = coverage_heatmap(maps, exam_dir / "coverage_heatmap.png",
                                                     "Accumulated visualization on the anatomy surface")
    pics.update(contact_pictures(exam_dir, exam, anatomy, maps))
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

    def rank(c: str) -> int:
        return 0 if "trajector" in c else 1 if "heatmap" in c.lower() else 2 if "contact map" in c else 3

    return {c: pics[c] for c in sorted(pics, key=lambda c: (rank(c), c))}


def make_report(exam_dir: Path, anatomy, agreements: dict | None = None,
                pictures: dict[str, Path] | None = None) -> tuple[Path, Path]:
    """Draw the pictures (:func:`draw_pictures`) and write ``report.md`` and ``report.html`` into ``exam_dir``.

    ``pictures``: those :func:`draw_pictures` already drew for this examination (they are not drawn again).
    """
    exam_dir = Path(exam_dir)
    exam = read_exam(exam_dir)
    if pictures is None:
        pictures = draw_pictures(exam_dir, anatomy)
    return write_report(exam_dir, exam, pictures, agreements)
