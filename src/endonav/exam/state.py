"""The examination directory: the schema of ``exam.json`` and which files in the folder are endonav's.

``exam.json`` is read back to resume a run, to redraw its report and to
compare two examinations; a damaged or hand-edited file must give a one-line
error naming the file and the field, not a traceback halfway through (or,
worse, a resumed run that skips passes it never did). :func:`validate_exam`
checks it against :class:`ExamFile` and returns the document unchanged.

Every pass of a side is recorded as it ends, in protocol order, with its
``status``: ``"done"`` (planned, executed, observed), ``"refused"`` (the
planning stage found no feasible viewpoint or path, the scope does not fit,
the independent safety check refused the plan, or the head lacks a
structure the pass names) or ``"failed"`` (planned, but the robot could not
carry it out: IK could not reach a pose, or the safety monitor stopped the
run). A pass left undone carries the ``stage`` it was stopped at and the
one-line ``reason``. Records without a status (older files) are done passes.

Resuming keeps every recorded pass, the refused and failed ones included:
planning and execution are deterministic, so with the same head, protocol
and settings the pass would be refused again. ``--fresh`` tries them anew;
a pass interrupted before its record was written is run again.

An examination folder may hold the user's own files too; endonav only ever
removes the files it writes (:func:`exam_files`), and only when asked to
start over (``--fresh``).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Literal, Optional

from pydantic import BaseModel, ConfigDict, StrictBool, ValidationError

from endonav.anatomy.ontology import SIDES, Side
from endonav.errors import EndoNavError

EXAM_FILE = "exam.json"

# Files endonav writes at the top of an examination folder (run, report, tracked import).
TOP_FILES = (EXAM_FILE, EXAM_FILE + ".tmp", "report.md", "report.html", "coverage_heatmap.png",
             "trajectories_left.png", "trajectories_right.png", "registration.json", "contact_map_left.png",
             "contact_map_right.png")
SIDE_DIRS = SIDES
# ... in each side folder
SIDE_FILES = ("coverage.npz", "upper_bound.npz", "camera_poses.npy")
# ... and in each of its pass_<k> folders
PASS_FILES = ("plan.json", "execution.npz", "execution.json", "joint_trajectory.json", "camera_poses.npy",
              "frames_strip.png", "contact_map.npz")
_PASS_DIR = re.compile(r"pass_\d+")
_FRAME = re.compile(r"frame_\d+\.png")


class _Record(BaseModel):
    """Open record: the named fields are checked, any others kept as they are."""

    model_config = ConfigDict(extra="allow")


PASS_STATUSES = ("done", "refused", "failed")
"""A pass's ``status``: carried out, refused by planning, or not carried out by the robot."""


class PassRecord(_Record):
    """One recorded pass of a side: done, or left undone (with the stage and reason)."""

    name: str
    status: Literal[PASS_STATUSES] = "done"
    stage: Optional[str] = None
    reason: Optional[str] = None
    planning_s: Optional[float] = None
    execution_s: Optional[float] = None
    path_length_mm: Optional[float] = None
    n_poses: Optional[int] = None
    safety: Optional[dict] = None
    contact: Optional[dict] = None
    objectives: Optional[list] = None
    viewpoints: Optional[list] = None


class SideEntry(_Record):
    """One examined side: its recorded passes and the coverage so far."""

    passes: list[PassRecord]
    preparation_s: Optional[float] = None
    coverage: Optional[dict[str, float]] = None
    soft_coverage: Optional[dict[str, float]] = None
    upper_bound: Optional[dict[str, float]] = None
    upper_bound_s: Optional[float] = None  # seconds the bound's computation took (beside the passes or not)
    upper_bound_wait_s: Optional[float] = None  # seconds the examination waited for it after the side's passes


class ProtocolPass(_Record):
    name: str
    commands: Optional[list[str]] = None


class ProtocolRecord(_Record):
    passes: list[ProtocolPass]


class ExamFile(_Record):
    """``exam.json``: a robot examination (with its protocol) or a tracked import (``kind: "tracked"``)."""

    head: str
    anatomy: Optional[str] = None
    kind: Optional[str] = None
    protocol: Optional[ProtocolRecord] = None
    scope: Optional[dict] = None
    config: Optional[dict] = None
    safety: Optional[dict] = None
    sides: dict[Side, SideEntry]
    complete: StrictBool = False
    robot_base: Optional[dict] = None
    registration: Optional[dict] = None


def _where(loc) -> str:
    """``("sides", "left", "passes", 0)`` → ``sides.left.passes[0]``; a bad key → ``sides: key 'middle'``."""
    out = ""
    for i, part in enumerate(loc):
        if part == "[key]":  # pydantic marks a dict key it rejected after the key itself
            head, _, key = out.rpartition(".")
            out = f"{head or 'the top level'}: key {key!r}"
        elif isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out or "the top level"


def _what(err: dict) -> str:
    kind = err.get("type", "")
    if kind in ("model_type", "dict_type", "model_attributes_type"):
        return "expected a JSON object"
    if kind == "missing":
        return "missing"
    if kind == "literal_error":  # "'done', 'refused' or 'failed'" → "expected done, refused or failed"
        return "expected " + str(err.get("ctx", {}).get("expected", "")).replace("'", "")
    return err.get("msg", "invalid").replace("Input should be", "expected").replace("Input", "value")


def validate_exam(doc, path, *, hint: str = "") -> dict:
    """Check a parsed ``exam.json`` against :class:`ExamFile`; returns ``doc`` itself, unchanged.

    Parameters
    ----------
    doc : object
        The parsed JSON.
    path : str or Path
        The file, for the message.
    hint : str
        What the user can do, appended to the message (``"use --fresh to start over"``).

    Raises
    ------
    EndoNavError
        One line naming the file, the first wrong field and what was expected.
    """
    try:
        ExamFile.model_validate(doc)
    except ValidationError as exc:
        errors = exc.errors()
        first = errors[0]
        more = f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})" if len(errors) > 1 else ""
        msg = f"{path} is not a valid examination file: {_where(first['loc'])}: {_what(first)}{more}"
        raise EndoNavError(msg + (f"; {hint}" if hint else "")) from None
    return doc


def check_resumable(doc: dict, path, protocol_passes: list[str], *, hint: str = "") -> None:
    """Check that a valid ``exam.json`` can be continued with a protocol of these pass names.

    Every side's recorded passes (done or left undone) must be the protocol's first passes, in
    order: a resumed run skips them, so a record of anything else would be skipped by mistake.

    Raises
    ------
    EndoNavError
    """
    suffix = f"; {hint}" if hint else ""
    if doc.get("kind") == "tracked":
        raise EndoNavError(f"{path} is an imported tracked examination, not a robot examination to resume{suffix}")
    if doc.get("protocol") is None:
        raise EndoNavError(f"{path} is not a valid examination file: protocol: missing{suffix}")
    for side, entry in doc["sides"].items():
        names = [p["name"] for p in entry["passes"]]
        if len(names) > len(protocol_passes):
            raise EndoNavError(f"{path}: sides.{side}.passes has {len(names)} passes but the protocol has "
                               f"{len(protocol_passes)}{suffix}")
        for k, (got, want) in enumerate(zip(names, protocol_passes)):
            if got != want:
                raise EndoNavError(f"{path}: sides.{side}.passes[{k}] is {got!r} but pass {k + 1} of the "
                                   f"protocol is {want!r}{suffix}")


def exam_files(out_dir) -> list[Path]:
    """The files endonav wrote in an examination folder (what ``--fresh`` removes); nothing else in it."""
    out = Path(out_dir)
    found = [out / n for n in TOP_FILES if (out / n).is_file()]
    for side in SIDE_DIRS:
        d = out / side
        if not d.is_dir() or d.is_symlink():
            continue
        found += [d / n for n in SIDE_FILES if (d / n).is_file()]
        for p in sorted(d.iterdir()):
            if p.is_dir() and not p.is_symlink() and _PASS_DIR.fullmatch(p.name):
                found += [f for f in sorted(p.iterdir())
                          if f.is_file() and (f.name in PASS_FILES or _FRAME.fullmatch(f.name))]
    return found


def remove_exam_files(out_dir) -> int:
    """Remove what :func:`exam_files` lists, and the side and pass folders left empty; returns the count."""
    out = Path(out_dir)
    files = exam_files(out)
    for f in files:
        f.unlink()
    for side in SIDE_DIRS:
        d = out / side
        if not d.is_dir() or d.is_symlink():
            continue
        for p in d.iterdir():
            if p.is_dir() and _PASS_DIR.fullmatch(p.name) and not any(p.iterdir()):
                p.rmdir()
        if not any(d.iterdir()):
            d.rmdir()
    return len(files)


def foreign_entries(out_dir) -> list[str]:
    """Names at the top of ``out_dir`` that an examination does not write (the user's)."""
    out = Path(out_dir)
    if not out.is_dir():
        return []
    return sorted(p.name for p in out.iterdir() if p.name not in TOP_FILES + SIDE_DIRS)


def refuse_foreign(out_dir, option: str = "--out") -> None:
    """Refuse a folder without ``exam.json`` that holds anything an examination does not write.

    Raises
    ------
    EndoNavError
        Naming the first few of the user's entries, and the option to change.
    """
    foreign = foreign_entries(out_dir)
    if foreign:
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        raise EndoNavError(f"{option} {out_dir} is not empty ({shown}) and holds no examination ({EXAM_FILE}); "
                           f"choose a new or empty {option}")


def pass_status(record: dict) -> str:
    """A pass record's status (``"done"`` for records written before statuses were)."""
    return record.get("status", "done")


def left_undone(state: dict) -> list[tuple[str, int, dict]]:
    """``(side, pass number, record)`` of every recorded pass that was refused or failed, in order."""
    return [(side, k, p) for side, entry in state.get("sides", {}).items()
            for k, p in enumerate(entry.get("passes", []), start=1) if pass_status(p) != "done"]


def commands_left_out(state: dict) -> list[tuple[str, int, dict, dict]]:
    """``(side, pass number, record, left-out command)`` of every command a done pass went without
    because this head, scope or arm could not serve it (not those naming a structure the head lacks)."""
    return [(side, k, p, d) for side, entry in state.get("sides", {}).items()
            for k, p in enumerate(entry.get("passes", []), start=1) if pass_status(p) == "done"
            for d in p.get("skipped_commands", []) if d.get("stage", "interpret") != "interpret"]


__all__ = ["EXAM_FILE", "ExamFile", "PASS_STATUSES", "pass_status", "left_undone", "commands_left_out", "validate_exam", "check_resumable",
           "exam_files", "remove_exam_files",
           "foreign_entries", "refuse_foreign"]
