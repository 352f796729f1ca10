"""The structured examination, end to end: words → objectives → viewpoints → plan → robot → coverage.

For each side and each pass of the protocol:

1. every command goes through the command interpreter (validated against
   this head's scene graph);
2. each objective gets its target viewpoint, the previous viewpoint being
   the current pose (so "look up" is relative to where the scope is);
3. the pass is planned entry → viewpoints → exit and safety-checked;
4. the robot solves IK along it, times it, and executes it under the
   independent safety monitor;
5. the executed tip poses, sampled at the camera frame rate, are observed
   against the anatomy's surface samples and accumulated into the side's
   coverage map.

Results are written as each pass ends: ``exam.json`` is rewritten
atomically, the pass's plan, execution log and coverage map are saved
beside it, so an interrupted run keeps what it finished and ``resume``
continues from there.

A pass this head, scope and robot cannot serve (no feasible viewpoint or
path, the scope does not fit, the safety check refuses the plan, IK cannot
reach a pose, the safety monitor stops the run) does not stop the
examination: it is recorded as ``refused`` or ``failed`` with its stage and
reason (see :mod:`endonav.exam.state`) and the remaining passes and sides
are run. Coverage counts what the camera saw: the done passes, and the part
of a stopped pass the robot executed. Only mistakes in what the user gave
(options, the head, a protocol command that is not understood) still raise
:class:`~endonav.errors.EndoNavError` and stop the run.

An output folder that already holds an examination is never overwritten
silently: :meth:`Examination.run` needs ``resume`` (continue it) or ``fresh``
(remove the files the earlier run wrote, and only those, then start over). A
non-empty folder that holds no examination is refused. A symlinked folder is
followed (the examination is written in its target).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import sys
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from endonav.anatomy.contact import DEFAULT_SAFETY, SafetyModel
from endonav.anatomy.ontology import (
    STRUCTURES,
    Side,
    parse_structure_key,
    structure_key,
)
from endonav.camera.rays import caster_for
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.scope import Endoscope
from endonav.errors import EndoNavError, NotVisibleError, PassInfeasible
from endonav.evaluation.coverage import CoverageMap
from endonav.evaluation.report import EVALUATED, PARTIAL_VIEW
from endonav.evaluation.samples import wall_samples
from endonav.exam.protocol import Protocol, load_protocol
from endonav.exam.state import (
    EXAM_FILE,
    PASS_FILES,
    check_resumable,
    pass_status,
    refuse_foreign,
    remove_exam_files,
    validate_exam,
)

REPORTED = EVALUATED + ("septum", "inferior_meatus", "choana")
"""Structures whose coverage is recorded (the paper's six first)."""


@dataclass(frozen=True)
class ExamConfig:
    """Settings of an examination run.

    Attributes
    ----------
    sample_spacing_mm : float
        Spacing of the surface samples coverage is counted on.
    frame_fps : float
        Camera frames per second of executed time used for coverage.
    upper_bound : bool
        Record the visibility upper bound per side (dense feasible poses). Its search runs
        without it too when the dense views come from it (``view_search="bound"``).
    upper_bound_step_mm : float
        Spacing of the upper bound's lattice of tip positions (its search then
        adds wall-hugging tips and refines; see
        :mod:`endonav.evaluation.upper_bound`).
    upper_bound_proposals : int
        Nostril opening points tested per upper-bound tip position.
    save_frames : int
        Endoscope frames per pass saved as PNG for the report strip.
    preferred_visible_fraction : float
        A viewpoint should see at least this fraction of its target (the
        viewpoint stage's own threshold).
    min_visible_fraction : float
        Where no pose sees the preferred fraction, the viewpoint must see at
        least this much: an examination goes on with the best view there is
        rather than stopping.
    extra_views : int
        Most next-best views added after each structure viewpoint (0: the
        paper's single viewpoint per objective).
    extra_view_enough : float
        Views are added until the viewpoint and they show this fraction of the
        structure (of the part some feasible pose sees, with ``view_search="bound"``),
        at most ``extra_views`` of them, each adding ``extra_view_min_gain``. The
        examination covers a few points less than its views show (the views of a
        turbinate showing 91 % of what can be seen covered 89 % of its bound; phantom
        3 left, 30° scope): 96 % puts the covered share over 90 % of the bound where the
        candidates allow. Before, at most 8 views, each adding 1 %.
    extra_view_min_gain : float
        An extra view is added only while it shows at least this fraction
        of the structure that the views before it did not: of the part some
        feasible pose sees, when the views come from the bound's search
        (``view_search="bound"``), else of the whole structure.
    dense_views : bool
        Where no viewpoint of the viewpoint stage sees ``preferred_visible_fraction`` of a
        structure, also search the feasible poses densely (the upper bound's search on the
        structure's samples, :func:`endonav.exam.inspection.dense_candidates`) and take the
        view that shows more. Its poses are candidates of every structure's extra views: deep
        views the lattice near the viewpoint does not have (those no graph leg reaches are left out).
    view_search : {"bound", "light"}
        Which search the dense views come from. ``"bound"`` (default): the witness poses of the
        side's visibility-upper-bound search itself (:func:`~endonav.evaluation.upper_bound.upper_bound_search`
        on the coverage samples at ``upper_bound_step_mm`` and ``upper_bound_proposals``, run once for
        both), so every sample the bound counts has a pose the examination may take; next-best views are
        then scored on those samples, and the side's preparation waits for the search. ``"light"``: a
        search of their own on the target structures' samples (:data:`endonav.exam.inspection.DENSE_SEARCH`,
        a quarter of the time), which steps over part of what the bound's finds: on the demo head with the
        2.7 mm scope every candidate together saw 27.1 % of the left middle turbinate against a bound of
        30.8 %, and the examination covered 26.1 % (2026-12-18).
    arm_in_planning : bool
        Plan with the arm: viewpoints and extra views the arm can hold, legs it
        can follow, the joint trajectory solved in planning and executed as
        planned (False: the arm meets the plan only at execution, as before).
    planning_margin_mm : float
        Extra margin (mm) the planner keeps beyond the safety model's limits: its navigable
        field is lowered by this much, i.e. hard clearance + margin and indentation limit − margin
        (``--robust`` of a cohort study, from the registration and calibration errors it is to
        withstand). Execution and the independent checks still judge by the model itself. 0: as before.
    partial_visible_fraction : float
        A structure no feasible pose sees ``min_visible_fraction`` of (a middle meatus under its
        turbinate: every pose through the nostril together sees 2–9 % of it) is still inspected,
        from the dense view search's pose that sees most of it, when that pose sees at least this
        fraction: a *partial view*, said so in the viewpoint's notes and a warning, and its next-best
        views show what else can be seen. 0: such a command is left out (before: with the three
        phantom middle-meatus cells at 67–78 % of their bound).
    """

    sample_spacing_mm: float = 1.0
    frame_fps: float = 2.0
    upper_bound: bool = True
    upper_bound_step_mm: float = 1.0
    upper_bound_proposals: int = 64
    save_frames: int = 6
    preferred_visible_fraction: float = 0.3
    min_visible_fraction: float = 0.05
    extra_views: int = 14
    extra_view_enough: float = 0.96
    extra_view_min_gain: float = 0.005
    dense_views: bool = True
    view_search: str = "bound"
    arm_in_planning: bool = True
    planning_margin_mm: float = 0.0
    partial_visible_fraction: float = 0.01


def side_keys(side: Side, structures=REPORTED) -> list[str]:
    """Structure keys evaluated for one side (shared structures by their name)."""
    return [structure_key(s, side) for s in structures]


def side_samples(anatomy, side: Side, spacing_mm: float = 1.0):
    """The surface samples coverage is counted on for one side (seeded, so every run gets the same).

    A shared structure counts with its part that faces this side's airway
    (the septum through the left nostril is its left face; the nasopharynx is
    all of it), as the viewpoint stage targets it.
    """
    keys = [k for k in side_keys(side) if k in anatomy.wall.keys]
    samples = wall_samples(anatomy.wall, keys, spacing_mm, seed=0)
    shared = np.array([parse_structure_key(k)[1] is None for k in samples.keys])
    if not len(samples) or not shared.any():
        return samples
    keep = ~shared[samples.structure] | anatomy.faces_airway(samples.points_mm, samples.normals, side)
    return samples.subset(keep)


def check_exam_out(out_dir, resume: bool = False, fresh: bool = False, option: str = "--out", *,
                   head: str | None = None, protocol: Protocol | None = None) -> Path:
    """Check, before any work, that an examination may be written in ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
    resume : bool
        Continue the examination there.
    fresh : bool
        Replace the examination there.
    option : str
        The option that named ``out_dir``, for the messages.
    head, protocol : optional
        When resuming, the examination there must be of this head and protocol.

    Returns
    -------
    Path

    Raises
    ------
    EndoNavError
        Not a writable folder; both ``resume`` and ``fresh``; an examination there
        and neither; a non-empty folder without an examination.
    """
    from endonav.outputs import check_output_dir

    out = check_output_dir(Path(out_dir).expanduser(), option)
    if resume and fresh:
        raise EndoNavError("--resume and --fresh exclude each other: continue the examination or replace it")
    path = out / EXAM_FILE
    if path.exists() or path.is_symlink():
        if not path.is_file():
            raise EndoNavError(f"{option} {out}: {path} is not a file; choose a new or empty {option}")
        if resume:  # a damaged or mismatched file is reported now, not after the head is loaded
            _check_continuable(_read_state(path), path, head, protocol)
        elif not fresh:
            try:
                done = "finished" if json.loads(path.read_text()).get("complete") else "unfinished"
            except (OSError, ValueError, AttributeError):
                done = "unreadable"
            raise EndoNavError(f"{option} {out} already holds an examination ({done}, {path.name}); use --resume "
                               f"to continue it or --fresh to replace it, or choose another {option}")
    else:
        refuse_foreign(out, option)
    return out


_START_OVER = "use --fresh to start over"


#: The parts of ``exam.json`` that say how its passes were planned and run: resumed only with the same.
SETTINGS = ("scope", "config", "safety", "arm")


def exam_settings(scope: Endoscope, config: ExamConfig, safety: SafetyModel, arm: str) -> dict:
    """The :data:`SETTINGS` part of an ``exam.json``: how its passes are planned and run."""
    return {"scope": {"diameter_mm": scope.diameter_mm, "optics_deg": scope.optics_deg},
            "config": dict(config.__dict__), "safety": safety.to_json(), "arm": arm}


def changed_settings(state: dict, settings: dict) -> list[str]:
    """How a saved examination's settings differ from ``settings`` (those of :data:`SETTINGS` it gives).

    One short phrase per difference (``"config.extra_views 8, now 14"``); empty when they agree. A
    setting the saved file lacks (written before it existed) is not counted, nor a nested value
    (the safety model's sources: documentation).
    """
    out = []
    for part in SETTINGS:
        if part not in settings or part not in state:
            continue
        was, now = json.loads(json.dumps(state[part])), json.loads(json.dumps(settings[part]))
        if isinstance(was, dict) and isinstance(now, dict):
            # (nested values are documentation, as the safety model's sources: not how anything ran)
            out += [f"{part}.{k} {was[k]!r}, now {now[k]!r}" for k in now
                    if k in was and not isinstance(now[k], dict) and was[k] != now[k]]
        elif was != now:
            out.append(f"{part} {was!r}, now {now!r}")
    return out


def _check_continuable(state: dict, path: Path, head: str | None, protocol: Protocol | None,
                       fingerprint: str | None = None, settings: dict | None = None) -> None:
    """Refuse to resume an examination of another head, anatomy, protocol or settings, or whose passes do not fit it.

    ``fingerprint`` is the anatomy's (:attr:`Anatomy.fingerprint`) once it is loaded; None before.
    ``settings``: the examination's scope, configuration, safety model and arm (:data:`SETTINGS`), once
    known: passes planned with others are not this examination's.
    """
    changed = changed_settings(state, settings or {})
    if changed:
        more = f" and {len(changed) - 3} more" if len(changed) > 3 else ""
        raise EndoNavError(f"{path} was run with other settings ({'; '.join(changed[:3])}{more}); expected the "
                           f"same to resume, or {_START_OVER}")
    if head is not None and state["head"] != head:
        raise EndoNavError(f"{path} is an examination of head {state['head']!r}, not {head!r}; "
                           "expected the same --head to resume")
    if fingerprint is not None and state.get("anatomy", fingerprint) != fingerprint:
        raise EndoNavError(f"{path} was run on a different anatomy than head {head!r} is now (its "
                           f"segmentation or the phantom changed); {_START_OVER}")
    if protocol is None:
        return
    names = [p.name for p in protocol.passes]
    if state.get("protocol") is not None and [p["name"] for p in state["protocol"]["passes"]] != names:
        raise EndoNavError(f"{path} was run with another protocol; expected the same --protocol to resume")
    check_resumable(state, path, names, hint=_START_OVER)


def _read_state(path: Path) -> dict:
    """A saved ``exam.json``, parsed and validated (one-line errors naming the file)."""
    try:
        state = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError):
        raise EndoNavError(f"{path} is not valid JSON; cannot resume ({_START_OVER})") from None
    except OSError as exc:
        raise EndoNavError(f"cannot read {path}: {exc.strerror or exc}") from None
    return validate_exam(state, path, hint=_START_OVER)


def _atomic_write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def _by_structure(values: dict[str, float]) -> dict[str, float]:
    """``{"middle_turbinate_left": v}`` → ``{"middle_turbinate": v}`` (rounded)."""
    return {parse_structure_key(k)[0]: round(float(v), 2) for k, v in values.items()}


def _record_coverage(entry: dict, coverage: CoverageMap) -> None:
    """Put a side's coverage and soft coverage (per structure name) into its exam.json entry."""
    entry["coverage"] = _by_structure(coverage.coverage())
    entry["soft_coverage"] = _by_structure(coverage.soft_coverage())


def _pass_line(side: Side, k: int, record: dict, entry: dict) -> str:
    """The progress line that closes pass ``k``: done with the side's coverage so far, or why not."""
    if pass_status(record) == "done":
        so_far = ", ".join(f"{n} {v:.0f}%" for n, v in entry["coverage"].items() if n in EVALUATED)
        return f"{side} pass {k}: done in {record['execution_s']:.0f} s simulated; coverage so far {so_far}"
    return f"{side} pass {k}: {record['status']} ({record['stage']}): {record['reason']}"


def examination_viewpoint(anatomy, scene, objective, scope, current, config: ExamConfig, intrinsics=None,
                          reachable=None):
    """The viewpoint an examination (or the web viewer) takes for an objective.

    One that sees ``config.preferred_visible_fraction`` of the target (the
    viewpoint stage's own threshold) where the viewpoint stage finds one; else
    the dense view search's best where that sees as much (without the stage's
    second search, at the lower threshold); else the better of the two,
    down to ``config.min_visible_fraction``; else, for a structure, a partial view: the dense
    view search's best pose where it sees ``config.partial_visible_fraction`` (its first note
    begins with :data:`PARTIAL_VIEW`). With ``reachable`` (``ScopePose -> bool``), only poses
    the arm holds.

    With the dense views from the upper bound's search, a threshold a sided structure's bound
    does not reach (less :data:`BOUND_SLACK`) is not searched for: a search
    that cannot succeed went through every stage of the viewpoint stage's cascade, twice
    where neither threshold is reached (the middle meatus on phantom 1 with the 2.7 mm scope:
    1.3 s of the examination's 7.4 s of viewpoint search, 2026-12-18).

    Returns
    -------
    Viewpoint

    Raises
    ------
    NotVisibleError
        No feasible pose sees ``config.min_visible_fraction`` (nor, for a structure, the partial
        fraction): the message gives the sided structure's bound where that is under it, else the
        stage's best view, the dense view search's best pose and the bound.
    """
    try:
        return _examination_viewpoint(anatomy, scene, objective, scope, current, config, intrinsics, reachable)
    except NotVisibleError as exc:
        partial = _partial_viewpoint(anatomy, scene, objective, scope, config, intrinsics, reachable)
        if partial is None:
            raise exc from None
        return partial


def _partial_viewpoint(anatomy, scene, objective, scope, config: ExamConfig, intrinsics, reachable):
    """The dense view search's best pose of a structure no feasible pose sees enough of, or None.

    A partial view (``ExamConfig.partial_visible_fraction``): the pose that sees most of the
    structure, when that is at least the partial fraction; its first note says it is partial,
    what it sees and what every pose of the bound's search sees together.
    """
    floor = config.partial_visible_fraction
    if objective.kind != "structure" or not config.dense_views or not 0 < floor < config.min_visible_fraction:
        return None
    seen = _bound_share(anatomy, objective, scope, config)
    if seen is not None and seen < floor:
        return None
    try:
        vp = _dense_viewpoint(anatomy, scene, objective, scope, config, intrinsics, reachable, floor)
    except NotVisibleError:
        return None
    # (the two shares are of different samples: the view's of the structure's surface, the bound's of its
    # coverage samples, so a single view may read a little more than the bound)
    bound = "" if seen is None else (f"; every pose of the bound's search together sees {100 * seen:.1f}% of "
                                     "its coverage samples")
    note = (f"{PARTIAL_VIEW}: no feasible pose sees {100 * config.min_visible_fraction:.0f}% of the "
            f"{objective.structure.replace('_', ' ')} ({objective.side}); this one sees "
            f"{100 * vp.visible_fraction:.1f}% of its surface{bound}")
    return dataclasses.replace(vp, notes=(note, *vp.notes))


def _examination_viewpoint(anatomy, scene, objective, scope, current, config: ExamConfig, intrinsics, reachable):
    """:func:`examination_viewpoint` without the partial view."""
    from endonav.viewpoint.select import ViewpointConfig, target_viewpoint

    seen = _bound_share(anatomy, objective, scope, config)
    if seen is None or seen >= config.preferred_visible_fraction - BOUND_SLACK:
        try:
            return target_viewpoint(anatomy, scene, objective, scope, current,
                                    ViewpointConfig(min_visible_fraction=config.preferred_visible_fraction),
                                    intrinsics, reachable)
        except NotVisibleError:
            pass
    if seen is not None and seen < config.min_visible_fraction - BOUND_SLACK:
        side = objective.side
        raise NotVisibleError(
            f"the {objective.structure.replace('_', ' ')} ({side}) cannot be seen well from any feasible pose: "
            f"its visibility upper bound through the {side} nostril is {100 * seen:.1f}% (every pose of the "
            f"bound's search together; {100 * config.min_visible_fraction:.0f}% needed)")
    dense, dense_why = None, None
    if objective.kind == "structure" and config.dense_views:
        try:
            dense = _dense_viewpoint(anatomy, scene, objective, scope, config, intrinsics, reachable)
        except NotVisibleError as exc:
            dense_why = exc
        if dense is not None and dense.visible_fraction >= config.preferred_visible_fraction:
            return dense  # as much as the stage was asked for: no second search, at the lower threshold
    found, why = [], None
    try:
        found.append(target_viewpoint(anatomy, scene, objective, scope, current,
                                      ViewpointConfig(min_visible_fraction=config.min_visible_fraction), intrinsics,
                                      reachable))
    except NotVisibleError as exc:
        why = exc
    if dense is not None:
        found.append(dense)
    if not found:
        if dense_why is None:
            raise why
        # the stage's lattice may find nothing where the dense search's best pose sees a little: say both
        bound = "" if seen is None else f"; every pose of the bound's search together sees {100 * seen:.1f}%"
        raise NotVisibleError(f"{why}; {dense_why}{bound}") from None
    return max(found, key=lambda vp: vp.visible_fraction)  # the lattice's view unless the dense one shows more


BOUND_SLACK = 0.02
"""How far under a threshold a structure's visibility upper bound must be for the viewpoint stage's search for
that threshold to be skipped (:func:`examination_viewpoint`): twice the bound's convergence tolerance (its search
is denser than the viewpoint stage's lattice, so a pose the lattice finds sees no more, to within it; the bound
is on the coverage samples, the stage's share on its own target samples of the same surface)."""


def _bound_share(anatomy, objective, scope, config: ExamConfig) -> float | None:
    """The visibility upper bound of a sided structure objective's structure, from the side's registered search.

    None unless the dense views are the bound's (``view_search="bound"``) and its search is
    registered for the side (:func:`~endonav.exam.inspection.side_search_share`), and for
    objectives that are no sided structure: a shared one (the septum, the nasopharynx) is
    seen through one nostril only in part, and the viewpoint stage's target is that part.
    """
    if (objective.kind != "structure" or not config.dense_views or config.view_search != "bound"
            or not STRUCTURES[objective.structure].sided):
        return None
    from endonav.exam.inspection import side_search_share

    side = objective.side
    return side_search_share(anatomy, side, structure_key(objective.structure, side), scope, view_source(config))


VIEW_SEARCHES = ("bound", "light")
"""The values of ``ExamConfig.view_search``."""


def check_view_search(value: str, option: str = "view search") -> None:
    """Raise :class:`~endonav.errors.EndoNavError` unless ``value`` is one of :data:`VIEW_SEARCHES`."""
    if value not in VIEW_SEARCHES:
        raise EndoNavError(f"{option} {value!r}: expected {' or '.join(VIEW_SEARCHES)}")


def view_source(config: ExamConfig):
    """The ``source`` of :func:`~endonav.exam.inspection.dense_candidates` that ``config.view_search`` names."""
    from endonav.exam.inspection import LIGHT

    if config.view_search == "light":
        return LIGHT
    return ("upper bound search", ("step_mm", float(config.upper_bound_step_mm)),
            ("n_proposals", int(config.upper_bound_proposals)))


def _dense_viewpoint(anatomy, scene, objective, scope, config: ExamConfig, intrinsics, reachable,
                    min_fraction: float | None = None):
    """:func:`~endonav.exam.inspection.dense_viewpoint` of a structure objective (seeing at least
    ``min_fraction``, default ``config.min_visible_fraction``).

    On the structure's whole surface, as its next-best views and its coverage count it: a
    shared structure's part facing the side (the viewpoint stage's target) can be the part no
    pose sees (the left face of the nasopharynx, behind the left choana), while poses through
    that nostril see half of the rest.
    """
    from endonav.anatomy.ontology import structure_key
    from endonav.exam.inspection import dense_viewpoint
    from endonav.viewpoint.scoring import target_surface

    side = objective.side
    node = scene.structure(objective.structure, side)
    target = target_surface(anatomy, structure_key(objective.structure, side), node.facing_vector)
    return dense_viewpoint(anatomy, side, objective, target, scope, caster_for(anatomy),
                           intrinsics or CameraIntrinsics.default(),
                           config.min_visible_fraction if min_fraction is None else min_fraction, reachable,
                           view_source(config))


def _objective_key(objective) -> str:
    """An objective as a cache key (its JSON, keys sorted)."""
    return json.dumps(objective.to_json(), sort_keys=True)


def _pose_key(pose) -> bytes:
    """A scope pose as a cache key: tip, shaft axis and roll, to 1e-9 mm (a pose recomputed the same way)."""
    return np.round(np.concatenate([pose.position_mm, pose.shaft_axis, pose.roll_up]), 9).tobytes()


def camera_frames(log, fps: float, stops=()) -> np.ndarray:
    """``world_T_camera`` of the executed run at ``fps``, and at each stop, shape (F, 4, 4).

    Parameters
    ----------
    log : ExecutionLog
    fps : float
        Frames per second of executed time.
    stops : sequence of ScopePose
        Planned viewpoints: the executed step nearest each (tip position, and
        shaft angle at 0.2 mm per degree) is a frame too, as a surgeon pauses
        at each objective; the regular frames may straddle it.
    """
    from endonav.endoscope.scope import ScopePose
    from endonav.sim.render import frame_steps

    steps = frame_steps(log, fps)
    T = np.asarray(log.world_T_tip_mm)
    if len(stops):
        p_mm, z = T[:, :3, 3], T[:, :3, 2]
        near = []
        for vp in stops:
            angle_deg = np.degrees(np.arccos(np.clip(z @ vp.shaft_axis, -1.0, 1.0)))
            near.append(int(np.argmin(np.linalg.norm(p_mm - vp.position_mm, axis=1) + 0.2 * angle_deg)))
        steps = np.unique(np.concatenate([steps, near]))
    return np.stack([ScopePose.from_matrix(T[k], log.optics_deg).world_T_camera for k in steps])


#: What a pass record keeps of the independent check's report (contact figures under the tissue model).
_PLAN_SAFETY_KEYS = ("ok", "min_tip_clearance_mm", "min_shaft_clearance_mm", "min_face_clearance_mm",
                     "max_nostril_excess_mm", "max_orientation_step_deg", "required_clearance_mm",
                     "max_indentation_mm", "min_hard_clearance_mm", "peak_force_n", "contact_length_mm",
                     "structures_touched")


def _left_undone(record: dict, status: str, exc: PassInfeasible) -> dict:
    """``record`` marked refused or failed, with the stage and the first line of the reason."""
    record.update({"status": status, "stage": exc.stage, "reason": str(exc.reason).splitlines()[0]})
    return record


def _clear_pass_dir(d: Path) -> None:
    """Remove the files endonav writes in a pass folder (only those) before the pass is run again."""
    if d.is_dir() and not d.is_symlink():
        for f in d.iterdir():
            if f.is_file() and (f.name in PASS_FILES or re.fullmatch(r"frame_\d+\.png", f.name)):
                f.unlink()


class Examination:
    """A resumable examination of one head, writing into ``out_dir`` as it goes.

    Parameters
    ----------
    anatomy : Anatomy
    head : str
        How the head was named (recorded in ``exam.json``).
    out_dir : Path
    sides : sequence of {"left", "right"}
    protocol : Protocol, optional
        Default the built-in three-pass examination.
    scope : Endoscope, optional
    config : ExamConfig, optional
    progress : callable(str), optional
        Receives one line per step.
    scene : SceneGraph, optional
        The head's scene graph when the caller already has it (built otherwise).
    warn : callable(str), optional
        Receives warnings (a side re-run because its saved coverage is missing);
        default: ``warning: ...`` lines on stderr.
    safety : SafetyModel, optional
        Default :data:`~endonav.anatomy.contact.DEFAULT_SAFETY`.
    arm : {"auto", "panda", "panda+roll"}
        The robot (:func:`~endonav.robot.model.arm_for`): ``auto`` mounts an angled
        scope on the roll adapter and a 0° scope on the bare arm.
    bound_in_background : bool
        Compute each side's visibility upper bound in a background process while the
        passes run (:mod:`endonav.exam.bounds`; the same bound, sooner), and the later
        sides' passes in a second process beside the first side's (the same records,
        reported in order; :meth:`_start_sides_ahead`). False: each bound after its side's
        passes and the sides one after the other, so that nothing shares the CPU with
        planning (timing studies).
    legs_ahead : bool
        While no bound or side is computed beside the passes, plan each pass's later legs
        on the other core as the arm follows the earlier ones
        (:mod:`endonav.planning.legs_ahead`; the same plan, sooner). False: in line.
    """

    def __init__(self, anatomy, head: str, out_dir: Path, sides=("left", "right"), protocol: Protocol | None = None,
                 scope: Endoscope | None = None, config: ExamConfig | None = None,
                 progress: Callable[[str], None] | None = None, scene=None,
                 warn: Callable[[str], None] | None = None, safety: SafetyModel | None = None,
                 arm: str = "auto", robot=None, bound_in_background: bool = True, legs_ahead: bool = True):
        from endonav.access.tissue import DEFAULT_SLACK_MM, tissue_view
        from endonav.exam.bounds import BoundsInBackground
        from endonav.scene.graph import build_scene_graph

        self.anatomy = anatomy
        self.safety = safety or DEFAULT_SAFETY
        margin = float((config or ExamConfig()).planning_margin_mm)
        if not (margin >= 0 and np.isfinite(margin)):
            raise EndoNavError(f"planning margin must be a finite number of mm >= 0, got {margin!r}")
        # Planning sees the free space the safety model allows (less a robust margin: a larger slack of the
        # view); execution and the checks see the real head.
        self.plan_anatomy = tissue_view(anatomy, self.safety, slack_mm=DEFAULT_SLACK_MM + margin)
        self.head = head
        self.out = Path(out_dir)
        self.sides = tuple(sides)
        for s in self.sides:
            if s not in ("left", "right"):
                raise EndoNavError(f"unknown side {s!r}; expected left and/or right")
            if s not in anatomy.nostrils:
                raise EndoNavError(f"this head has no {s} nostril to examine through")
        self.protocol = protocol or load_protocol()
        self.scope = scope or Endoscope()
        from endonav.robot.model import arm_for

        self.arm_name = robot.arm if robot is not None else arm_for(arm, self.scope.optics_deg)
        self.config = config or ExamConfig()
        check_view_search(self.config.view_search)
        self.say = progress or (lambda msg: None)
        self.warn = warn or (lambda msg: print(f"warning: {msg}", file=sys.stderr))
        self.intrinsics = CameraIntrinsics.default()
        self.scene = scene if scene is not None else build_scene_graph(anatomy)
        self.caster = caster_for(anatomy)
        self._setup, self._given_robot = None, robot
        self._arms = {}  # side -> ArmReach: the arm's answers, cached per side
        self._prepared = {}  # side -> seconds the preparation took, or the PassInfeasible it raised
        self._space = {}  # side -> seconds of its free-space part (all the bound needs), or the PassInfeasible
        # The survey's viewpoints and extra views, reused by planning where the arm holds them:
        # key -> (result or NotVisibleError, seconds it took); _ahead_s sums the seconds reused by a pass,
        # each key's once (_ahead_keys: those counted in this pass).
        self._chosen, self._ahead_s, self._ahead_keys = {}, 0.0, set()
        self._samples = {}  # side -> its coverage samples
        self.placement_s = None
        # The upper bound's search: the dense views' source and the bound, in this process or beside it
        # (endonav.exam.bounds), same result.
        self._bounds = BoundsInBackground(bound_in_background)
        # The later sides' passes, run in a forked child while this process runs the first side's
        # (:meth:`_start_sides_ahead`); process mode only: a thread would share the GIL with the passes.
        self._sides_ahead = BoundsInBackground(bound_in_background, name="endonav-side-passes", what="passes")
        self.legs_ahead = bool(legs_ahead)
        self._ahead_sides: set = set()  # sides started in the child; those recorded from it:
        self._ahead_recorded: set = set()
        from endonav.outputs import check_output_dir

        check_output_dir(self.out, "--out")
        try:  # realpath: a symlink to a folder not made yet is followed, not an error
            Path(os.path.realpath(self.out)).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise EndoNavError(f"--out {self.out}: cannot make the folder ({exc.strerror or exc})") from None

    # ----------------------------------------------------------- state
    def _fresh_state(self) -> dict:
        return {"head": self.head, "anatomy": self.anatomy.fingerprint, "protocol": self.protocol.to_json(),
                **exam_settings(self.scope, self.config, self.safety, self.arm_name), "sides": {}, "complete": False}

    def load_state(self, resume: bool) -> dict:
        """The ``exam.json`` to continue (validated) when resuming and there is one, else a fresh state."""
        path = self.out / EXAM_FILE
        if resume and path.is_file():
            state = _read_state(path)
            _check_continuable(state, path, self.head, self.protocol, self.anatomy.fingerprint,
                               exam_settings(self.scope, self.config, self.safety, self.arm_name))
            return state
        return self._fresh_state()

    def _saved_coverage(self, side: Side, samples) -> tuple[CoverageMap | None, str | None]:
        """The side's saved coverage map to resume from, or (None, why it cannot be used)."""
        cov_path = self.out / side / "coverage.npz"
        if not cov_path.is_file():
            return None, f"{cov_path.name} is missing"
        try:
            coverage = CoverageMap.load(cov_path)
        except (EndoNavError, zipfile.BadZipFile, EOFError) as exc:
            return None, f"{cov_path.name} cannot be read ({str(exc).splitlines()[0] if str(exc) else exc!r})"
        if tuple(coverage.samples.keys) != tuple(samples.keys) or len(coverage.samples) != len(samples):
            return None, f"{cov_path.name} was counted on other surface samples"
        return coverage, None

    def samples(self, side: Side):
        """The side's coverage samples (:func:`side_samples`), computed once."""
        if side not in self._samples:
            self._samples[side] = side_samples(self.anatomy, side, self.config.sample_spacing_mm)
        return self._samples[side]

    def robot(self):
        """The robot holding the scope, its base placed once for the whole examination.

        Unless given, the base is placed on representative poses and on the stops of
        every pass of every side (:meth:`survey`), so that it serves the plans the
        examination will make (:func:`endonav.robot.placement.place_base`).
        """
        if self._setup is None:
            from endonav.robot.placement import place_base, placed_arm

            t0 = time.perf_counter()
            if self._given_robot is not None:  # kept where it is: evaluated for the report, not moved
                given = self._given_robot
                self._setup, self.placement = place_base(given, self.anatomy, sides=self.sides,
                                                         world_T_base_mm=given.world_T_base_mm)
            else:
                stops = [seq for side in self.sides for seq in self.survey(side)]
                self.say(f"placing the robot base ({self.arm_name}) on {sum(map(len, stops))} stops of the plans")
                self._setup, self.placement = placed_arm(self.arm_name, self.scope, self.anatomy, sides=self.sides,
                                                         plan_poses=stops)
            self.placement_s = time.perf_counter() - t0
            self.say(f"robot base: {self.placement.description}")
        return self._setup

    def _placement_json(self) -> dict:
        """The base placement for ``exam.json``, with the seconds it took (survey of the plans included)."""
        return {**self.placement.to_json(), "placement_s": round(self.placement_s, 3)}

    def survey(self, side: Side) -> list[list]:
        """Per pass of the protocol, the poses its plan will visit: entry, viewpoints and extra views, exit.

        Chosen as :meth:`plan_pass` chooses them (commands no pose serves are left
        out), without the arm and without planning any leg; planning reuses each
        viewpoint and extra view the arm then holds, and counts the seconds it took
        in the pass's planning time. An unprepared side (the scope cannot serve it)
        has no stops.

        Returns
        -------
        list of list of ScopePose
        """
        from endonav.planning.command_pass import CommandFailed, choose_stops
        from endonav.viewpoint.select import ViewpointConfig, home_pose

        try:
            self.prepare(side)
        except PassInfeasible:
            return []
        home = home_pose(self.plan_anatomy, side, self.scope, ViewpointConfig())
        out = []
        for exam_pass in self.protocol.passes:
            commands, stops = list(exam_pass.commands), []
            while commands:
                try:
                    stops = choose_stops(self.plan_anatomy, self.scene, commands, self.scope, side,
                                         choose_viewpoint=lambda obj, cur: self._viewpoint(side, obj, cur),
                                         extra_views=lambda obj, pose: self._extra_views(side, obj, pose))
                    break
                except CommandFailed as exc:
                    if exc.stage == "interpret" and getattr(exc.reason, "category", None) != "not_in_head":
                        break  # a protocol mistake: planning the pass reports it
                    commands.remove(exc.command)
                except EndoNavError:
                    break
            if stops:
                out.append([home, *stops, home])
        return out

    def _ahead(self, key, reachable, compute, fits):
        """``compute(reachable)``, or what the survey computed for ``key`` where ``fits`` says it holds.

        A survey answer (chosen without the arm) is what planning with the arm would
        choose when the arm holds it: the best pose first, the arm's limits only
        passing over poses. A failure holds for any arm (fewer poses see less).
        """
        hit = self._chosen.get(key)
        if hit is not None and (reachable is None or isinstance(hit[0], NotVisibleError) or fits(hit[0])):
            # Planning work done ahead of the pass is the pass's planning time, once: a pass planned again
            # without a command it had to leave out reuses the others' answers in memory, at no cost.
            if key not in self._ahead_keys:
                self._ahead_keys.add(key)
                self._ahead_s += hit[1]
            if isinstance(hit[0], NotVisibleError):
                raise hit[0]
            return hit[0]
        t0 = time.perf_counter()
        try:
            value = compute(reachable)
        except NotVisibleError as exc:
            if reachable is None:
                self._chosen[key] = (exc, time.perf_counter() - t0)
            raise
        if reachable is None:
            self._chosen[key] = (value, time.perf_counter() - t0)
        return value

    def _viewpoint(self, side: Side, objective, current, reachable=None):
        key = ("viewpoint", side, _objective_key(objective), _pose_key(current))
        return self._ahead(key, reachable, lambda r: examination_viewpoint(
            self.plan_anatomy, self.scene, objective, self.scope, current, self.config, self.intrinsics, r),
            lambda vp: reachable(vp.pose))

    def _extra_views(self, side: Side, objective, first, reachable=None):
        key = ("extra views", side, _objective_key(objective), _pose_key(first))
        return self._ahead(key, reachable, lambda r: self.extra_views(side, objective, first, r),
                           lambda views: all(reachable(p) for p in views))

    def arm(self, side: Side):
        """The placed arm as planning asks it (one :class:`~endonav.robot.reach.ArmReach` per side), or None
        when ``config.arm_in_planning`` is off."""
        if not self.config.arm_in_planning:
            return None
        if side not in self._arms:
            from endonav.robot.reach import arm_reach

            self._arms[side] = arm_reach(self.robot())
        return self._arms[side]

    def prepare(self, side: Side) -> float:
        """Once-per-head work for one side, before its passes; returns the seconds it took.

        The SDF, the free-space graph, the shafts of the whole-airway lattice
        (and of the finer lattice next-best views are chosen from), the dense
        view candidates of every target structure (the witness poses of the
        side's upper-bound search, waited for here, or with ``view_search="light"``
        a search of their own, :func:`~endonav.exam.inspection.prepare_dense_candidates`)
        and the ray caster are built once per head and side (and cached on the
        anatomy), like the scene graph: they are reported as ``preparation_s``
        of the side, not as planning time of whichever pass happens to come first.

        Raises
        ------
        PassInfeasible
            Stage ``"preparation"``: the scope cannot serve this side at all (it does
            not pass the nostril, no free space is wide enough for it).
        """
        return _once(self._prepared, side, self._prepare)  # whichever asks first: the survey or the side's passes

    def prepare_space(self, side: Side) -> float:
        """The first part of :meth:`prepare`, all the upper bound needs: SDF, tissue fields, free space, nostril shafts.

        Once per side; returns its seconds (counted in the side's ``preparation_s``).

        Raises
        ------
        PassInfeasible
            As :meth:`prepare`.
        """
        return _once(self._space, side, self._prepare_space)

    def _prepare_space(self, side: Side) -> float:
        t0 = time.perf_counter()
        from endonav.command.lexicon import load_tables
        from endonav.viewpoint.select import ViewpointConfig, home_pose, prepare_viewpoints

        self.say(f"{side}: preparing free space and nostril shafts")
        load_tables()
        from endonav.anatomy.contact import hard_distance, nearest_tissue_label

        hard_distance(self.anatomy)  # the independent check's tissue fields, once per head like the SDF
        nearest_tissue_label(self.anatomy)
        try:  # the side and the scope were checked already: what fails here is the anatomy's narrowness
            prepare_viewpoints(self.plan_anatomy, side, self.scope, ViewpointConfig())
            home_pose(self.plan_anatomy, side, self.scope, ViewpointConfig())
        except EndoNavError as exc:
            raise PassInfeasible(f"{side}: {exc}", "preparation", str(exc)) from None
        return time.perf_counter() - t0

    def _prepare(self, side: Side) -> float:
        space_s = self.prepare_space(side)
        t0 = time.perf_counter()
        import scipy.interpolate  # noqa: F401  (module loading is not planning either: the arm's joint spline, 0.09 s)

        import endonav.command.interpret  # noqa: F401
        import endonav.planning.pass_plan  # noqa: F401
        from endonav.exam.inspection import candidate_poses

        # The rest is only cached ahead: what fails there fails again in (and refuses) the pass that needs it.
        whole = self._targets(side)
        if self.config.dense_views:  # the dense view candidates of every target: one search for the side
            from endonav.exam.inspection import prepare_dense_candidates, use_side_search

            try:
                if self._views_from_bound:
                    self._start_bounds([side], here=side)  # the bound's own search: here unless started beside
                    found, _ = self._bounds.result(side)
                    use_side_search(self.plan_anatomy, side, whole, self.scope, found, self.view_source)
                else:
                    prepare_dense_candidates(self.plan_anatomy, side, whole, self.scope, self.intrinsics)
            except EndoNavError:
                pass  # no feasible pose at all: the viewpoint stage says so where it matters
        if self.config.extra_views > 0:  # the lattice next-best views are chosen from
            try:
                candidate_poses(self.plan_anatomy, side, self.scope, up=-self.scene.cavity(side).axis("RF"))
            except EndoNavError:
                pass
        return space_s + time.perf_counter() - t0

    def _targets(self, side: Side) -> list:
        """Each target structure's whole surface (extra views, the dense view search); samples cached on the anatomy.

        The side's facing parts are sampled and cached too (viewpoints ask for them).
        """
        from endonav.viewpoint.scoring import target_surface

        whole = []
        for name, info in STRUCTURES.items():
            key = structure_key(name, side if info.sided else None)
            if info.target and key in self.anatomy.wall.keys:
                facing = self.scene.structure(name, side).facing_vector
                for kw in ({"side": side}, {}):
                    try:
                        target = target_surface(self.anatomy, key, facing, **kw)
                    except EndoNavError:
                        continue
                    if not kw:
                        whole.append(target)
        return whole

    # ----------------------------------------------------------- one pass
    def _core_free(self) -> bool:
        """Whether a pass may plan its later legs on another core: none of this examination's children
        (a bound, a side's passes) is computing, so the second core would otherwise be idle; never in the
        child running a side's passes beside the first side's."""
        return self.legs_ahead and not (self._bounds.busy() or self._sides_ahead.busy())

    def plan_pass(self, side: Side, exam_pass, q_start=None, skipped: list | None = None):
        """Interpret, choose viewpoints and plan one pass; returns (objectives, viewpoints, plan, seconds).

        With the arm in planning (``config.arm_in_planning``), viewpoints and extra
        views are ones the arm holds, each leg one it can follow from ``q_start``
        (where the arm is), and the plan carries the joint trajectory.

        A command that cannot be served is left out and the pass is planned again
        with the others: one naming a structure this head lacks (stage
        ``"interpret"``: a head derived from an airway label has no Eustachian tube),
        one whose objective no feasible pose shows (``"viewpoint"``), one whose
        viewpoint no leg reaches (``"planning"``) or no leg the arm can follow
        (``"reach"``). A surgeon whose scope cannot get to the choana still looks at
        what it can reach. ``skipped``, when given, receives ``{"command", "stage",
        "reason"}`` for each.

        Raises
        ------
        EndoNavError
            A command of the protocol is not understood (the user's to correct).
        PassInfeasible
            The pass cannot be served: none of its commands is left (the stage of their
            failures), the entry or withdrawal cannot be planned or followed, or the
            joined pass fails the independent safety check (``"safety"``).
        """
        from endonav.planning.command_pass import CommandFailed, plan_commands
        from endonav.planning.pass_plan import ArmCannotFollow, StopUnreachable
        from endonav.planning.safety import UnsafePlanError

        where = f"pass {exam_pass.name!r} ({side})"
        arm = self.arm(side)
        reachable = arm.reachable if arm is not None else None
        commands, left_out = list(exam_pass.commands), []
        command_of: dict[str, str] = {}  # stop name -> the command it serves

        def stop_name(cmd, obj, objs):
            # a command with several objectives names each stop by the command and the objective
            name = cmd if len(objs) == 1 else f"{cmd} [{obj.describe()}]"
            command_of[name] = cmd
            return name

        def leave_out(command: str, stage: str, reason: str) -> None:
            """Drop one command; the pass is refused only when none is left."""
            left_out.append({"command": command, "stage": stage, "reason": reason})
            commands.remove(command)
            if not commands:
                stages = {d["stage"] for d in left_out}
                why = "; ".join(f"command {d['command']!r}: {d['reason']}" for d in left_out)
                raise PassInfeasible(f"{where}: {why}", stages.pop() if len(stages) == 1 else stage, why)

        t0, self._ahead_s, self._ahead_keys = time.perf_counter(), 0.0, set()
        while True:
            try:
                done = plan_commands(
                    self.plan_anatomy, self.scene, commands, self.scope, side,
                    choose_viewpoint=lambda obj, current: self._viewpoint(side, obj, current, reachable),
                    extra_views=lambda obj, pose: self._extra_views(side, obj, pose, reachable),
                    stop_name=stop_name, arm=arm, q_start=q_start, ahead=self._core_free())
                break
            except CommandFailed as exc:
                if exc.stage == "interpret" and getattr(exc.reason, "category", None) != "not_in_head":
                    raise EndoNavError(f"{where}: {exc}") from None  # the protocol's words: the user's to correct
                # A structure this head lacks, or an objective no feasible pose shows: the pass goes on
                # without that command (its reason without the list of other structures).
                leave_out(exc.command, exc.stage,
                          exc.reason.reason if exc.stage == "interpret" else str(exc.reason))
            except (StopUnreachable, ArmCannotFollow) as exc:
                # No leg (or none the arm follows) reaches one command's viewpoint: the others may be served.
                cmd = command_of.get(exc.stop_name or "")
                stage = "reach" if isinstance(exc, ArmCannotFollow) else "planning"
                reason = exc.reason if isinstance(exc, PassInfeasible) else str(exc)
                if cmd is None:  # the entry or the withdrawal: nothing to leave out
                    raise PassInfeasible(f"{where}: {reason}", stage, reason) from None
                leave_out(cmd, stage, reason)
            except PassInfeasible as exc:
                raise PassInfeasible(f"{where}: {exc.reason}", exc.stage, exc.reason) from None
            except UnsafePlanError as exc:
                raise PassInfeasible(f"{where}: {exc}", "safety", str(exc)) from None
            except EndoNavError as exc:  # the side is given and the options were checked: the anatomy's limits
                raise PassInfeasible(f"{where}: {exc}", "planning", str(exc)) from None
        if skipped is not None:
            skipped.extend(left_out)
        return list(done.objectives), list(done.viewpoints), done.plan, time.perf_counter() - t0 + self._ahead_s

    def extra_views(self, side: Side, objective, first, reachable=None):
        """Next-best views that complete the inspection of a structure (see :mod:`endonav.exam.inspection`)."""
        if objective.kind != "structure" or self.config.extra_views <= 0:
            return []
        from endonav.anatomy.ontology import structure_key
        from endonav.exam.inspection import extra_views
        from endonav.viewpoint.scoring import target_surface

        node = self.scene.structure(objective.structure, side)
        target = target_surface(self.anatomy, structure_key(objective.structure, side), node.facing_vector)
        up = -self.scene.cavity(side).axis("RF")
        more = []
        if self.config.dense_views:  # the deep views of the dense search: what no lattice view near ``first`` shows
            from endonav.exam.inspection import dense_candidates

            more = dense_candidates(self.plan_anatomy, side, target, self.scope, self.intrinsics, self.view_source)
            if self._views_from_bound:  # scored on the samples coverage counts that the bound's poses see
                target = self._coverage_target(side, target)
        return extra_views(self.plan_anatomy, side, target, first, self.scope, self.caster, self.intrinsics,
                           n_extra=self.config.extra_views, min_gain=self.config.extra_view_min_gain, up=up,
                           enough=self.config.extra_view_enough,
                           reachable=reachable, more=more)

    def _coverage_target(self, side: Side, target):
        """``target`` on the side's coverage samples of its structure that some pose of the bound's search sees.

        Those are what a view can gain (every other sample no feasible pose sees), and each has
        a witness among the candidates. So the next-best views are chosen on them, and their
        ``extra_view_min_gain`` is a fraction of what can be seen: with 1 %, of a turbinate
        whose bound is 25 %, a view that adds a quarter of a percent of the whole. Chosen on all
        of the structure's samples, the views stopped where each adds less than 1 % of the
        whole, though together they add several points (phantom 2, 30° scope, the nasal
        cavity: 88 and 85 % of its bound, 94 and 89 % chosen on what can be seen). Where no
        search is registered, or it sees none of the structure, all its coverage samples
        (``target`` itself when it has none).
        """
        from endonav.exam.inspection import side_search_seen
        from endonav.viewpoint.scoring import TargetSurface

        samples = self.samples(side)
        idx = side_search_seen(self.plan_anatomy, side, target.key, self.scope, self.view_source)
        if idx is None or not len(idx):
            idx = samples.of(target.key)
        if not len(idx):
            return target
        return TargetSurface(target.key, samples.points_mm[idx], samples.normals[idx], target.facing)

    def run_pass(self, side: Side, k: int, exam_pass, coverage: CoverageMap, q_start):
        """Plan, execute and observe pass ``k`` (1-based); returns (pass record, last joint state).

        A pass that cannot be served is not raised but returned: its record has
        ``status`` ``"refused"`` (planning said no) or ``"failed"`` (the robot could
        not carry the plan out), the ``stage`` and the one-line ``reason``, and the
        joint state is None (the next pass starts with the scope withdrawn).

        Raises
        ------
        EndoNavError
            A protocol command that is not understood (see :meth:`plan_pass`).
        """
        from endonav.sim.run import run_pass

        self.say(f"{side} pass {k} ({exam_pass.name}): interpreting and planning")
        d = self.out / side / f"pass_{k}"
        _clear_pass_dir(d)  # an interrupted attempt's files must not pass for this attempt's
        record = {"name": exam_pass.name, "commands": list(exam_pass.commands), "status": "done"}
        t0 = time.perf_counter()
        try:
            skipped: list[dict] = []
            objectives, viewpoints, plan, planning_s = self.plan_pass(side, exam_pass, q_start, skipped)
        except PassInfeasible as exc:
            # the time it took to find out (with the survey's viewpoints it reused)
            record["planning_s"] = round(time.perf_counter() - t0 + self._ahead_s, 3)
            return _left_undone(record, "refused", exc), None
        d.mkdir(parents=True, exist_ok=True)
        (d / "plan.json").write_text(json.dumps({
            "objectives": [o.to_json() for o in objectives], "viewpoints": [v.to_json() for v in viewpoints],
            "plan": plan.to_json()}))
        s = plan.safety
        record.update({
            "objectives": [o.describe() for o in objectives],
            "planning_s": round(planning_s, 3), "execution_s": None,
            "path_length_mm": round(float(plan.path_length_mm), 2), "n_poses": len(plan.trajectory),
            "ik_time_s": None, "n_frames": 0,
            "safety": {k: v for k, v in s.to_json().items() if k in _PLAN_SAFETY_KEYS},
            "viewpoints": [{"objective": o.describe(), "visible_fraction": v.visible_fraction,
                            "score": v.score if np.isfinite(v.score) else None,  # None: chosen by what it shows
                            **({"notes": list(v.notes)} if v.notes else {})}
                           for o, v in zip(objectives, viewpoints)],
            "skipped_views": [name for name, _ in plan.skipped],
        })
        if skipped:  # commands this head, scope or arm cannot serve, left out of the pass
            record["skipped_commands"] = skipped
            for left_out in skipped:
                self.warn(f"{side} pass {k}: left out {left_out['command']!r}: {left_out['reason']}")
        for o, v in zip(objectives, viewpoints):  # served, but only as much as any feasible pose shows
            if v.notes and v.notes[0].startswith(PARTIAL_VIEW):
                self.warn(f"{side} pass {k}: {o.describe()}: {v.notes[0]}")
        if plan.joints is not None:  # how close the planned joint path comes to the limits, and how dexterous
            record["joints"] = plan.joints.to_json()
        self.say(f"{side} pass {k}: executing ({len(plan.trajectory)} poses)")
        try:
            result = run_pass(self.robot(), self.anatomy, list(plan.trajectory.poses), side, name=exam_pass.name,
                              endoscope=self.scope, q_start=q_start, safety_model=self.safety,
                              joint_path=plan.joints)
        except PassInfeasible as exc:
            return _left_undone(record, "failed", exc), None
        except EndoNavError as exc:  # e.g. no timing within the joint limits: the robot's limit, not the user's
            return _left_undone(record, "failed", PassInfeasible(str(exc), "execution")), None
        result.log.save(d)
        (d / "joint_trajectory.json").write_text(json.dumps(result.trajectory.to_json()))
        # A stopped run saw what it saw before the stop: that counts; its viewpoints were not all reached.
        stops = [plan.trajectory[i] for i in plan.viewpoint_indices()] if result.completed else []
        frames = camera_frames(result.log, self.config.frame_fps, stops)
        coverage.add_views(self.caster, frames, self.intrinsics)
        np.save(d / "camera_poses.npy", frames)
        self._save_frame_strip(d, frames)
        executed_s = result.trajectory.duration if result.completed else result.log.times[-1]
        record.update({"execution_s": round(float(executed_s), 2), "ik_time_s": round(result.ik_time_s, 3),
                       "n_frames": int(len(frames)), "contact": result.to_json().get("contact"),
                       # the timed joint spline judged before it ran: its tip's distance from the plan, margins
                       "execution_check": result.to_json().get("execution_check")})
        if not result.completed:
            why = f"stopped by the safety monitor: {result.log.stop.message()}"
            return _left_undone(record, "failed", PassInfeasible(why, "monitor")), None
        return record, result.log.q[-1]

    def _save_frame_strip(self, d: Path, frames: np.ndarray) -> None:
        """A few rendered endoscope frames of the pass (for the report)."""
        from endonav.camera.render import render_view

        n = self.config.save_frames
        if n <= 0 or not len(frames):
            return
        for j, i in enumerate(np.linspace(0, len(frames) - 1, n).round().astype(int)):
            render_view(self.anatomy, frames[i], self.intrinsics).save_png(d / f"frame_{j}.png", legend=False)

    # ----------------------------------------------------------- all
    @property
    def _views_from_bound(self) -> bool:
        """Whether the dense views come from the side's upper-bound search (its preparation waits for it)."""
        return self.config.dense_views and self.config.view_search == "bound"

    @property
    def _searches_sides(self) -> bool:
        """Whether each side gets the upper bound's search (for the bound, or as the source of its dense views)."""
        return self.config.upper_bound or self._views_from_bound

    @property
    def view_source(self):
        """The :func:`~endonav.exam.inspection.dense_candidates` source of this examination's dense views."""
        return view_source(self.config)

    def _start_bounds(self, sides, here=None) -> None:
        """Start the sides' upper-bound searches beside the passes (see :mod:`endonav.exam.bounds`).

        Each gives a :class:`~endonav.evaluation.upper_bound.BoundSearch` on the side's coverage
        samples: the side's bound, and with ``view_search="bound"`` its dense view candidates.
        ``here``: a side whose preparation is about to wait for its search; it is computed in this
        process when asked for (the others in children, on the other core).
        """
        from endonav.evaluation.upper_bound import upper_bound_search

        for side in sides:  # the free space the bound searches, built once here (a child inherits it)
            try:
                self.prepare_space(side)
            except PassInfeasible:
                pass  # the bound says the same, as the side's failure

        def search(side, samples):
            return lambda: upper_bound_search(self.plan_anatomy, side, samples, self.scope, self.intrinsics,
                                              step_mm=self.config.upper_bound_step_mm,
                                              n_proposals=self.config.upper_bound_proposals)
        for side in sides:  # one child each, but the side this process would wait for
            self._bounds.start({side: search(side, self.samples(side))}, in_line=side == here)

    def _start_sides_ahead(self, state: dict) -> None:
        """Start the passes of every later side in a forked child, beside the first side's passes.

        A side's passes depend on nothing another side's do (each starts with the scope
        withdrawn, on the one base placement, with coverage of its own), so on two cores the
        second side is planned and executed while this process does the first: the same
        computations, in another process (the demo head: the examination's passes take the
        time of one side's instead of both). Each later side is prepared here first (its
        bound's search waited for: a forked child must not read the bound's pipe). Not done
        in line mode (timing studies, ``bound_in_background=False``), where no child can be
        forked (a Dask worker), on one core, or for a side that has recorded passes (resumed:
        it goes on where it stopped, in order).
        """
        if self._sides_ahead.mode != "process" or (os.cpu_count() or 1) < 2:
            return
        jobs = {}
        for side in self.sides[1:]:
            if state["sides"].get(side, {}).get("passes"):
                continue
            try:
                self.prepare(side)
            except PassInfeasible:
                continue  # refused at once when its turn comes
            jobs[side] = lambda s=side: self._side_passes(s)
        if jobs:
            self.say(f"{', '.join(jobs)}: passes planned and executed in a second process, beside the "
                     f"{self.sides[0]} side's (reported in order)")
            self._sides_ahead.start(jobs)
            self._ahead_sides.update(jobs)

    def _side_passes(self, side: Side):
        """Every pass of ``side`` from the start, as :meth:`_run` runs them, its messages kept instead of said.

        Returns
        -------
        records : list of dict
            The passes' records, in order.
        coverage : CoverageMap
        messages : list of (str, str)
            ``("say" | "warn", message)`` in the order they were made, each pass's closing line too.
        error : EndoNavError or None
            What stopped the side (a protocol command not understood), its message only; the
            passes before it are in ``records``.
        """
        messages, say, warn = [], self.say, self.warn
        self.say = lambda msg: messages.append(("say", msg))
        self.warn = lambda msg: messages.append(("warn", msg))
        entry, coverage, q, error = {"passes": []}, CoverageMap(self.samples(side)), None, None
        try:
            for k, exam_pass in enumerate(self.protocol.passes, start=1):
                record, q = self.run_pass(side, k, exam_pass, coverage, q)
                entry["passes"].append(record)
                _record_coverage(entry, coverage)
                self.say(_pass_line(side, k, record, entry))
        except EndoNavError as exc:
            error = EndoNavError(str(exc))  # a plain error: it must unpickle in the parent
        finally:
            self.say, self.warn = say, warn
        return entry["passes"], coverage, messages, error

    def _record_side_ahead(self, side: Side, entry: dict, cov_path: Path, state: dict, path: Path):
        """The side's passes run ahead by the child, recorded as if run now; their coverage, or None.

        The child's messages are said in order, its records and coverage written as the
        passes' own would be. A child that died is replaced by running the side here; what
        stopped the side in the child is raised (after its passes are written).
        """
        if side not in self._ahead_sides:
            return None
        (records, coverage, messages, error), _ = self._sides_ahead.result(side)
        self._ahead_recorded.add(side)
        entry["preparation_s"] = round(self.prepare(side), 3)
        for kind, msg in messages:
            (self.say if kind == "say" else self.warn)(msg)
        entry["passes"] = list(records)
        (self.out / side).mkdir(parents=True, exist_ok=True)
        coverage.save(cov_path)
        _record_coverage(entry, coverage)
        _atomic_write_json(path, state)
        if error is not None:
            raise error
        return coverage

    def run(self, resume: bool = False, fresh: bool = False, meanwhile: Callable[[], object] | None = None) -> dict:
        """Run (or resume) the whole examination; returns the content of ``exam.json``.

        Parameters
        ----------
        resume : bool
            Continue the examination in the output folder: recorded passes are kept,
            the refused and failed ones too (with the same settings they would be
            refused again; ``fresh`` tries them anew).
        fresh : bool
            Replace the examination in the output folder: the files the earlier
            run wrote (and only those) are removed first.
        meanwhile : callable, optional
            Work that needs the passes but not the bound (the CLI draws the report's pictures),
            called once after the last side's passes are written, before this process waits for
            that side's visibility upper bound: it runs while the bound's child finishes. Whatever
            it raises is raised after the examination is written.

        Returns
        -------
        dict
            ``complete`` is True once every pass was tried; the passes left undone are
            those whose ``status`` is not ``"done"`` (:func:`endonav.exam.state.left_undone`).

        Raises
        ------
        EndoNavError
            The folder holds an examination and neither ``resume`` nor ``fresh``
            was given (see :func:`check_exam_out`), its ``exam.json`` cannot be
            resumed, or a protocol command is not understood. A pass that cannot
            be served is recorded, not raised.
        """
        from endonav.blas import one_blas_thread
        from endonav.hugepages import no_hugepage_advice

        # the bound's child shares the cores: a second BLAS thread would only spin; and the kernel would zero
        # fresh huge pages for every large temporary array (endonav.hugepages)
        with one_blas_thread(), no_hugepage_advice():
            try:
                return self._run(resume, fresh, meanwhile)
            finally:
                self._drop_sides_ahead()

    def _drop_sides_ahead(self) -> None:
        """The examination stopped before a side run ahead was recorded: end its child, remove its pass folders.

        (What the child wrote is in no ``exam.json``: a resumed examination runs that side anew.)
        """
        unrecorded = self._ahead_sides - self._ahead_recorded
        if not unrecorded:
            return
        self._sides_ahead.stop()
        for side in unrecorded:
            for k in range(1, len(self.protocol.passes) + 1):
                d = self.out / side / f"pass_{k}"
                _clear_pass_dir(d)
                if d.is_dir() and not any(d.iterdir()):
                    d.rmdir()

    def _run(self, resume: bool, fresh: bool, meanwhile) -> dict:
        check_exam_out(self.out, resume, fresh)
        state = self.load_state(resume)
        path = self.out / EXAM_FILE
        if fresh:
            n = remove_exam_files(self.out)
            if n:
                self.say(f"replacing the earlier examination in {self.out} ({n} files removed)")
        _atomic_write_json(path, state)
        meanwhile_error = None
        for side in self.sides:
            entry = state["sides"].setdefault(side, {"passes": []})
            samples = self.samples(side)
            cov_path = self.out / side / "coverage.npz"
            coverage = self._record_side_ahead(side, entry, cov_path, state, path)
            done = len(entry["passes"])
            if coverage is None and done:
                coverage, problem = self._saved_coverage(side, samples)
                if problem:
                    self.warn(f"{side}: {problem}; re-running the {side} side ({done} finished "
                              f"pass{'es' if done > 1 else ''} done again)")
            if coverage is None:
                entry["passes"], done, coverage = [], 0, CoverageMap(samples)
            q = None
            unprepared = None  # why this side cannot be examined with this scope at all
            if done < len(self.protocol.passes):
                if self._searches_sides:  # every side's search started first (it needs their free space only)
                    self._start_bounds([s for s in self.sides if "upper_bound" not in state["sides"].get(s, {})],
                                       here=side if self._views_from_bound else None)
                try:
                    entry["preparation_s"] = round(self.prepare(side), 3)
                except PassInfeasible as exc:
                    unprepared = exc
                self.robot()  # placed once for the whole examination, before its first pass
                state["robot_base"] = self._placement_json()
                if side == self.sides[0] and unprepared is None:
                    self._start_sides_ahead(state)
            for k, exam_pass in enumerate(self.protocol.passes, start=1):
                if k <= done and side in self._ahead_sides:
                    continue  # recorded just now, from the child (its messages said so)
                if k <= done:
                    earlier = entry["passes"][k - 1]
                    status = pass_status(earlier)
                    self.say(f"{side} pass {k} ({exam_pass.name}): already done, skipped" if status == "done" else
                             f"{side} pass {k} ({exam_pass.name}): already {status} ({earlier.get('stage')}), "
                             "not retried (--fresh tries again)")
                    continue
                if unprepared is not None:
                    record, q = _left_undone({"name": exam_pass.name, "commands": list(exam_pass.commands),
                                              "status": "refused"}, "refused", unprepared), None
                else:
                    record, q = self.run_pass(side, k, exam_pass, coverage, q)
                entry["passes"].append(record)
                (self.out / side).mkdir(parents=True, exist_ok=True)
                coverage.save(cov_path)
                _record_coverage(entry, coverage)
                _atomic_write_json(path, state)
                self.say(_pass_line(side, k, record, entry))
            _record_coverage(entry, coverage)
            if meanwhile is not None and side == self.sides[-1]:
                try:  # every pass is on disk; the bound of this side may still be running
                    meanwhile()
                except Exception as exc:  # the examination is written first, then the caller hears of it
                    meanwhile_error = exc
            if self.config.upper_bound and "upper_bound" not in entry:
                self._start_bounds([side])
                self.say(f"{side}: visibility upper bound (dense feasible poses)")
                t_wait = time.perf_counter()
                try:
                    found, _ = self._bounds.result(side)
                    waited_s = time.perf_counter() - t_wait
                except EndoNavError as exc:  # no feasible pose at all: the report shows no bound for the side
                    self.warn(f"{side}: no visibility upper bound: {str(exc).splitlines()[0]}")
                else:
                    bound = found.coverage.merged(coverage)  # the examination's own poses are feasible poses too
                    bound.save(self.out / side / "upper_bound.npz")
                    entry["upper_bound"] = _by_structure(bound.coverage())
                    # where the time goes: the bound's own seconds, and what of them the passes did not hide
                    entry["upper_bound_s"] = round(found.seconds, 3)
                    entry["upper_bound_wait_s"] = round(waited_s, 3)
            _atomic_write_json(path, state)
        state["complete"] = True
        if getattr(self, "placement", None) is not None:
            state["robot_base"] = self._placement_json()
            state["arm"] = self.arm_name
        _atomic_write_json(path, state)
        if meanwhile_error is not None:
            raise meanwhile_error
        return state


def _once(done: dict, side: Side, compute) -> float:
    """``compute(side)``'s seconds, computed once per side; a PassInfeasible it raised is kept and raised again."""
    if side not in done:
        try:
            done[side] = compute(side)
        except PassInfeasible as exc:
            done[side] = exc
    if isinstance(done[side], PassInfeasible):
        raise done[side]
    return done[side]


def run_exam(anatomy, head: str, out_dir, sides=("left", "right"), protocol=None, scope=None, config=None,
             resume: bool = False, progress=None, fresh: bool = False, bound_in_background: bool = True) -> dict:
    """Run the structured examination; see :class:`Examination` and :meth:`Examination.run`."""
    return Examination(anatomy, head, Path(out_dir), sides, protocol, scope, config, progress,
                       bound_in_background=bound_in_background).run(resume, fresh)


__all__ = ["ExamConfig", "Examination", "run_exam", "check_exam_out", "changed_settings", "exam_settings", "REPORTED",
           "STRUCTURES"]
