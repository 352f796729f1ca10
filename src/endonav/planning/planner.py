"""The planner's front door: one collision-free pose trajectory from a start pose to a goal pose.

Stages (each timed; see :class:`Plan`):

1. free space — the navigation graph of the side (cached per anatomy);
2. A* — tip path between the projected start and goal. A rigid scope can
   only put its tip where a straight shaft through the nostril reaches, so
   the nodes on the path are tested with the orientation proposals (lazily,
   results cached on the graph); a path through an unreachable node blocks
   it and its neighbourhood is tested, and A* runs again;
3. smoothing — shortcuts under the same clearance, never longer;
4. resampling and proposals — waypoints every ``waypoint_spacing_mm`` and
   the nostril-pivot shaft orientations at each
   (:mod:`endonav.access.shafts`, one batch); a shortcut that
   crosses a region no straight shaft reaches is split at an A* vertex;
5. DP — global orientation selection against a slerped baseline of view
   directions, first pose = start, last pose = goal. Transitions whose
   interpolated shaft would lose clearance are forbidden and the programme
   re-solved; where none survives, a waypoint is inserted there and its
   neighbours get denser proposals;
6. safety — the independent check (:mod:`endonav.planning.safety`); a plan
   that fails it is never returned.
"""

from __future__ import annotations

import math
import dataclasses
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import numpy as np
from scipy import fft

from endonav.access.clearance import certified_min_sdf, face_clear
from endonav.access.context import SideContext, side_context
from endonav.access.freespace import segment_clearance
from endonav.anatomy.ontology import Side
from endonav.access.shafts import probe_nodes, shaft_proposals_batch
from endonav.access.tissue import contact_estimate_mm, planning_limits
from endonav.endoscope.frames import (
    ROOF_UP,
    optics_forward,
    roll_candidates,
    rotate_about,
)
from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import EndoNavError
from endonav.planning.astar import GraphPath, plan_tip_path
from endonav.planning.orientation_dp import (
    NoOrientationSequence,
    OrientationChoice,
    baseline_directions,
    select_orientations,
    slerp,
)
from endonav.planning.safety import PLANNER_TOLERANCE_MM, SafetyReport, UnsafePlanError, check_trajectory
from endonav.planning.smoothing import polyline_length, resample, shortcut_indices
from endonav.planning.trajectory import PoseTrajectory
from endonav.stopwatch import Stopwatch


@dataclass(frozen=True)
class PlannerConfig:
    """Planner settings.

    Attributes
    ----------
    margin_mm : float
        Clearance beyond the scope radius: ``d_min = radius + margin``.
    grid_step_mm : float
        Lattice spacing of the navigation graph.
    waypoint_spacing_mm : float
        Largest tip step between waypoints.
    n_proposals : int
        Nostril opening points tested per waypoint.
    w_loc, w_goal : float
        DP weights: smoothness between waypoints, consistency with the baseline.
    w_contact : float
        DP cost per mm a candidate may press the mucosa (on a tissue view): 0.1 is what a
        deviation of about 25° from the baseline costs, so a contact-free shaft is taken where
        one points nearly as well.
    max_orientation_step_deg : float
        Largest rotation between consecutive poses the safety check accepts.
    n_rolls : int
        Rolls enumerated per shaft for angled optics (0° optics use one).
    max_detours : int
        Times A* plans again around nodes no straight shaft through the nostril reaches
        before the tip path is given up.
    explain_refusals : bool
        A goal off the free space names the narrowest point on the way and the catalogue
        scope that would fit (off: a plain refusal, for callers that try another way first).
    """

    margin_mm: float = 0.5
    grid_step_mm: float = 1.0
    waypoint_spacing_mm: float = 1.0
    n_proposals: int = 32
    w_loc: float = 1.0
    w_goal: float = 0.5
    w_contact: float = 0.1
    max_orientation_step_deg: float = 15.0
    n_rolls: int = 6
    max_detours: int = 60
    explain_refusals: bool = True

    def __post_init__(self) -> None:
        if not (0 <= self.margin_mm < 10):
            raise EndoNavError(f"margin {self.margin_mm} mm is out of range; expected 0-10 mm")
        if not (0.1 <= self.grid_step_mm <= 5):
            raise EndoNavError(f"grid step {self.grid_step_mm} mm is out of range; expected 0.1-5 mm")
        if not (0.1 <= self.waypoint_spacing_mm <= 20):
            raise EndoNavError(f"waypoint spacing {self.waypoint_spacing_mm} mm is out of range; expected 0.1-20 mm")
        if self.n_proposals < 4:
            raise EndoNavError(f"n_proposals must be at least 4, got {self.n_proposals}")
        if int(self.max_detours) != self.max_detours or self.max_detours < 1:
            raise EndoNavError(f"max_detours must be a whole number >= 1, got {self.max_detours}")

    def clearance_mm(self, scope: Endoscope) -> float:
        return scope.radius_mm + self.margin_mm

    def to_json(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Plan:
    """A checked plan from a start pose to a goal pose.

    Attributes
    ----------
    side : str
    waypoints_mm : ndarray, shape (N + 1, 3)
        Tip waypoints (start to goal).
    trajectory : PoseTrajectory
        One pose per waypoint; the last equals the goal pose.
    raw_length_mm, smoothed_length_mm : float
        Tip path length before and after smoothing (smoothed ≤ raw).
    safety : SafetyReport or None
        ``None`` only for legs of a pass (the pass is checked as a whole).
    timings_s : dict of str -> float
        Per stage, plus ``total``.
    choice : OrientationChoice
    n_candidates : ndarray of int, shape (N + 1,)
        Orientation candidates per waypoint.
    """

    side: Side
    waypoints_mm: np.ndarray
    trajectory: PoseTrajectory
    raw_length_mm: float
    smoothed_length_mm: float
    safety: SafetyReport | None
    timings_s: dict
    choice: OrientationChoice
    n_candidates: np.ndarray
    extra: dict = field(default_factory=dict)
    # What the poses were finished from (waypoints, candidates, start, goal, scope, config, label):
    # :func:`rerolled` rebuilds them rolling the other way round without planning again.
    roll_basis: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def path_length_mm(self) -> float:
        return self.smoothed_length_mm

    @property
    def poses(self) -> tuple[ScopePose, ...]:
        return self.trajectory.poses

    def to_json(self) -> dict:
        return {
            "side": self.side,
            "path_length_mm": self.path_length_mm,
            "raw_length_mm": self.raw_length_mm,
            "n_waypoints": int(len(self.waypoints_mm)),
            "waypoints_mm": np.round(self.waypoints_mm, 3).tolist(),
            "n_candidates": [int(k) for k in self.n_candidates],
            "orientation_choice": self.choice.to_json(),
            "safety": None if self.safety is None else self.safety.to_json(),
            "timings_s": {k: round(float(v), 5) for k, v in self.timings_s.items()},
            "trajectory": self.trajectory.to_json(),
            **self.extra,
        }


def _transport_rolls(axes: np.ndarray, roll0: np.ndarray, roll_goal: np.ndarray, twist: bool = True,
                     turns: int = 0) -> np.ndarray:
    """Roll references along a sequence of shaft axes: carried over with the least twist, then
    the residual twist at the end (plus ``turns`` full turns) spread evenly so the last roll
    equals ``roll_goal``."""
    n = len(axes)
    rolls = np.zeros_like(axes)
    r = roll0 - (roll0 @ axes[0]) * axes[0]
    rolls[0] = r / np.linalg.norm(r)
    for i in range(1, n):
        r = rolls[i - 1] - (rolls[i - 1] @ axes[i]) * axes[i]
        nr = np.linalg.norm(r)
        if nr < 1e-6:  # shaft turned onto the old roll: fall back to the image-up convention
            r = ROOF_UP - (ROOF_UP @ axes[i]) * axes[i]
            nr = np.linalg.norm(r)
        rolls[i] = r / nr
    if not twist:
        return rolls
    # Signed residual twist about the final shaft.
    z = axes[-1]
    g = roll_goal - (roll_goal @ z) * z
    g /= np.linalg.norm(g)
    twist = float(_signed_angle(rolls[-1], g, z)) + 2 * math.pi * turns
    if n > 1:
        for i in range(1, n):
            rolls[i] = rotate_about(rolls[i], axes[i], twist * i / (n - 1))
    return rolls


def _signed_angle(a: np.ndarray, b: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Signed angle from ``a`` to ``b`` about ``axis`` (right hand), rad, row by row.

    Parameters
    ----------
    a, b, axis : ndarray, shape (3,) or (N, 3)
        Vectors perpendicular to ``axis`` (their components along it are ignored); ``axis`` unit.

    Returns
    -------
    ndarray, shape () or (N,)
    """
    return np.arctan2(np.sum(np.cross(a, b) * axis, axis=-1), np.sum(a * b, axis=-1))


def _frame(pose: ScopePose) -> np.ndarray:
    return pose.world_T_tip[:3, :3]


def _smooth_rolls(poses: list[ScopePose], max_step_deg: float, turns: int = 0) -> list[ScopePose]:
    """Smooth the roll of an angled scope's poses (shafts and ends kept).

    Roll does not move the shaft, so it can be changed freely for comfort: the
    roll angle relative to a twist-free reference carried along the shafts is
    unwrapped and Laplacian-smoothed with pinned ends until no step exceeds
    half ``max_step_deg`` (the limit of repeated smoothing is the even spread).
    ``turns`` full turns are added to the end's angle: the same end pose reached
    rolling the other way round (what unwinds an arm whose roll joint is near a limit).
    """
    n = len(poses)
    if n < 3:
        return poses
    axes = np.array([q.shaft_axis for q in poses])
    ref = _transport_rolls(axes, poses[0].roll_up, poses[0].roll_up - (poses[0].roll_up @ axes[-1]) * axes[-1]
                           if abs(poses[0].roll_up @ axes[-1]) < 0.999 else ROOF_UP, twist=False)
    rolls = np.array([q.roll_up for q in poses])
    ang = np.unwrap(_signed_angle(ref, rolls, axes))
    if turns:
        ang[-1] += 2 * math.pi * turns
        ang[1:-1] = np.interp(np.arange(1, n - 1), [0, n - 1], [ang[0], ang[-1]])
    ang = _laplacian_smoothed(ang, math.radians(0.5 * max_step_deg), 2000)
    out = [poses[0]]
    for i in range(1, n - 1):
        ru = rotate_about(ref[i], axes[i], float(ang[i]))
        out.append(ScopePose(poses[i].position_mm, axes[i], ru / np.linalg.norm(ru), poses[i].optics_deg))
    out.append(poses[-1])
    return out


_FEW_SWEEPS = 16  # run as sweeps: cheaper than the transforms for legs that need only a few


def _laplacian_smoothed(ang: np.ndarray, lim: float, max_sweeps: int) -> np.ndarray:
    """``k`` Jacobi sweeps ``a[1:-1] ← ½ a[1:-1] + ¼ (a[:-2] + a[2:])`` (ends pinned), ``k`` the fewest after
    which no step exceeds ``lim`` (at most ``max_sweeps``).

    The sweeps as they would be run, checking before each one::

        for _ in range(max_sweeps):
            if np.abs(np.diff(ang)).max() <= lim:
                break
            ang[1:-1] = 0.5 * ang[1:-1] + 0.25 * (ang[:-2] + ang[2:])

    The first :data:`_FEW_SWEEPS` are run so; beyond them (an angled scope's rolls need hundreds)
    the state is computed in closed form, to rounding: a sweep leaves the line between the ends
    alone and scales the sine modes of the rest (DST-I, orthonormal) by ``½ + ½ cos(π j / (m + 1))``.
    Each new step is a convex combination of the old ones (``¼, ½, ¼``, or ``¾, ¼`` at an end),
    so the largest step never grows with ``k``, and the fewest sweeps is found by doubling and
    bisection (``benchmarks/bench_roll_smoothing.py``).

    Parameters
    ----------
    ang : ndarray, shape (n,)
    lim : float
    max_sweeps : int

    Returns
    -------
    ndarray, shape (n,)
    """
    ang = np.array(ang, dtype=float)
    n = len(ang)
    if n < 3:
        return ang
    for _ in range(min(_FEW_SWEEPS, max_sweeps)):
        if np.abs(np.diff(ang)).max() <= lim:
            return ang
        ang[1:-1] = 0.5 * ang[1:-1] + 0.25 * (ang[:-2] + ang[2:])
    left = int(max_sweeps) - _FEW_SWEEPS
    if left <= 0 or np.abs(np.diff(ang)).max() <= lim:
        return ang
    m = n - 2
    line = np.linspace(ang[0], ang[-1], n)
    modes = fft.dst(ang[1:-1] - line[1:-1], type=1, norm="ortho")
    gain = 0.5 + 0.5 * np.cos(np.pi * np.arange(1, m + 1) / (m + 1))

    def after(k: int) -> np.ndarray:
        out = line.copy()
        out[1:-1] += fft.dst(modes * gain ** k, type=1, norm="ortho")
        return out

    fails, passes = 0, 1  # invariant: ``fails`` more sweeps leave a step over ``lim``; is ``passes`` enough?
    while True:
        state = after(passes)
        if np.abs(np.diff(state)).max() <= lim:
            break
        if passes >= left:
            return state
        fails, passes = passes, min(2 * passes, left)
    while passes - fails > 1:  # now ``passes`` sweeps are enough and ``fails`` are not
        mid = (fails + passes) // 2
        s = after(mid)
        if np.abs(np.diff(s)).max() <= lim:
            passes, state = mid, s
        else:
            fails = mid
    return state


def _densify(poses: list[ScopePose], max_step_deg: float) -> list[ScopePose]:
    """Insert poses where consecutive ones rotate by more than ``max_step_deg``.

    Position is interpolated linearly, the shaft axis along the great circle
    (slerp of the axis) and the roll about it evenly (in-place roll at the goal
    for a short leg that must turn the image a lot). The shaft moves exactly as
    the transition check (:func:`_bad_transitions`) and the independent check
    interpolate it: a slerp of the whole tip frame would swing the axis off that
    circle while the roll turns (0.56° at a 90° roll with a 2° tilt, 0.5 mm at the
    nostril 48 mm behind the tip: measured, a pose 8 µm inside the hard limit).
    """
    if len(poses) < 2:
        return list(poses)
    R = np.array([_frame(q) for q in poses])
    A = np.array([q.shaft_axis for q in poses])
    geodesic = np.degrees(np.arccos(np.clip((np.einsum("nij,nij->n", R[:-1], R[1:]) - 1) / 2, -1, 1)))
    tilt = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", A[:-1], A[1:]), -1, 1)))
    out = [poses[0]]
    for k, (a, b) in enumerate(zip(poses[:-1], poses[1:])):
        # tilt + roll <= geodesic + 2 tilt (the roll is the rotation less the tilt): most steps need no roll
        if geodesic[k] + 2 * tilt[k] > max_step_deg:
            m = int(math.ceil(max(geodesic[k], tilt[k] + _roll_deg(a, b, float(tilt[k]))) / max_step_deg))
            if m > 1:
                t = np.arange(m + 1) / m
                axes = slerp(a.shaft_axis, b.shaft_axis, t)
                rolls = _transport_rolls(axes, a.roll_up, b.roll_up)
                out.extend(ScopePose(a.position_mm + t[i] * (b.position_mm - a.position_mm), axes[i], rolls[i],
                                     a.optics_deg) for i in range(1, m))
        out.append(b)
    return out


def _roll_deg(a: ScopePose, b: ScopePose, tilt_deg: float) -> float:
    """|Roll| between two poses about the shaft once ``a``'s roll is carried over to ``b``'s shaft, degrees."""
    if tilt_deg < 1e-9:
        carried = a.roll_up
    else:
        carried = _transport_rolls(np.stack([a.shaft_axis, b.shaft_axis]), a.roll_up, b.roll_up, twist=False)[1]
    z = b.shaft_axis
    g = b.roll_up - (b.roll_up @ z) * z
    return abs(math.degrees(float(_signed_angle(carried, g, z))))


def _clear_subsequence(anatomy, raw: np.ndarray, keep: np.ndarray, d_min: float) -> np.ndarray:
    """Insert A* vertices into ``keep`` until every segment of ``raw[keep]`` keeps clearance.

    Splitting a cleared shortcut can create segments that cut a corner; the
    raw edges themselves are clear, so this terminates.
    """
    for _ in range(len(raw)):
        a, b = raw[keep[:-1]], raw[keep[1:]]
        bad = np.flatnonzero((segment_clearance(anatomy, a, b) < d_min) & (np.diff(keep) > 1))
        if len(bad) == 0:
            return keep
        keep = np.unique(np.concatenate([keep, (keep[bad] + keep[bad + 1]) // 2]))
    return keep


def _bad_transitions(ctx: SideContext, wps: np.ndarray, cand_axes: list, indices: np.ndarray,
                     n_sub: int = 5) -> list[int]:
    """Waypoints ``i`` whose motion from ``i − 1`` (tip lerp, shaft slerp) lets the shaft lose clearance."""
    anatomy, d_min = ctx.anatomy, ctx.clearance_mm
    nos = anatomy.nostrils[ctx.side]
    A = np.array([cand_axes[i][k] for i, k in enumerate(indices)])
    t = np.arange(1, n_sub) / n_sub
    P0, P1, A0, A1 = wps[:-1], wps[1:], A[:-1], A[1:]
    om = np.arccos(np.clip(np.einsum("ij,ij->i", A0, A1), -1, 1))
    so = np.where(om > 1e-9, np.sin(om), 1.0)
    w0 = np.where(om[:, None] > 1e-9, np.sin((1 - t)[None] * om[:, None]) / so[:, None], 1 - t[None])
    w1 = np.where(om[:, None] > 1e-9, np.sin(t[None] * om[:, None]) / so[:, None], t[None])
    X = w0[..., None] * A0[:, None] + w1[..., None] * A1[:, None]
    X /= np.linalg.norm(X, axis=2, keepdims=True)
    T = P0[:, None] + t[None, :, None] * (P1 - P0)[:, None]
    T, X = T.reshape(-1, 3), X.reshape(-1, 3)
    owner = np.repeat(np.arange(1, len(wps)), len(t))
    h = (T - nos.center_mm) @ nos.normal
    an = X @ nos.normal
    inside = (h < 0) & (an < -1e-9)
    # Where the shaft leaves the nose (the tip itself when it is outside); the outer shaft must miss the face.
    Q = T - np.where(inside, h / np.where(inside, an, -1.0), 0.0)[:, None] * X
    ok = face_clear(ctx, Q, X)
    if inside.any():
        ok[inside] &= certified_min_sdf(anatomy, T[inside], Q[inside], d_min)[1]
    return sorted(set(owner[~ok].tolist()))


def _shaft_reachable_path(ctx: SideContext, n_proposals: int, p0: np.ndarray, p1: np.ndarray,
                          probe_radius_mm: float = 2.0, max_replans: int = 60, explain: bool = True):
    """A* path whose nodes a straight shaft through the nostril can reach (lazy, cached per node).

    Nodes on the path are tested with the orientation proposals (results kept
    in ``ctx.shaft_status(n_proposals)``); a path through an unreachable node blocks it and
    the untested nodes within ``probe_radius_mm`` of it are tested too, then
    A* runs again.
    """
    anatomy, side, fs = ctx.anatomy, ctx.side, ctx.free_space
    status = ctx.shaft_status(n_proposals)

    def probe(nodes: np.ndarray) -> None:
        probe_nodes(ctx, nodes, n_proposals)

    for _ in range(max_replans):
        path = plan_tip_path(anatomy, fs, p0, p1, blocked=status < 0, explain=explain)
        probe(path.nodes)
        bad = path.nodes[status[path.nodes] < 0]
        if len(bad) == 0:
            return path
        near = np.unique(np.concatenate([np.asarray(v, dtype=np.int64) for v in
                                         fs.kdtree.query_ball_point(fs.nodes_mm[bad], probe_radius_mm)]))
        probe(near)
    raise EndoNavError(f"no tip path on the {side} side along which a straight shaft stays in the nostril "
                       f"(gave up after {max_replans} detours); expected a goal the rigid scope can reach")


class _PoseCandidates(NamedTuple):
    """Orientation candidates per waypoint, as arrays; the start and goal waypoints hold their one pose.

    Attributes
    ----------
    shaft_axes, roll_up : list of ndarray, shape (K_i, 3)
        Shaft axis and roll reference of each candidate at waypoint ``i`` (``N + 1`` waypoints).
    forward : list of ndarray, shape (K_i, 3)
        The optical forward directions they give (what the DP compares with the baseline).
    pressing : list of ndarray, shape (K_i,)
        How far each may press the mucosa (mm; :func:`endonav.access.tissue.contact_estimate_mm`),
        0 off a tissue view and at the fixed start and goal.
    """

    shaft_axes: list
    roll_up: list
    forward: list
    pressing: list


def _candidate_sets(anatomy, props: list, start: ScopePose, goal: ScopePose, scope: Endoscope,
                    cfg: PlannerConfig, arm=None, wps: np.ndarray | None = None) -> _PoseCandidates:
    """Candidate (shaft, roll, view) arrays per waypoint from the interior proposals; start and goal are fixed.

    Parameters
    ----------
    anatomy : Anatomy
        The planner's anatomy (on a tissue view, each candidate's pressing is estimated).
    props : list of ShaftProposals, length N − 1
        At the interior waypoints.
    start, goal : ScopePose
    scope : Endoscope
    cfg : PlannerConfig
        Its ``n_rolls`` for angled optics (a 0° view does not depend on roll: one each).
    arm : ArmReach, optional
        Candidates whose flange the arm cannot reach are left out (kept where that would
        leave a waypoint with none: the arm's IK along the path then says no).
    wps : ndarray, shape (N + 1, 3), optional
        The waypoints (needed with ``arm``).
    """
    n_rolls = 1 if scope.optics_deg == 0 else cfg.n_rolls
    axes, rolls, pressing = [start.shaft_axis[None]], [start.roll_up[None]], [np.zeros(1)]
    for i, p in enumerate(props, start=1):
        z, r = roll_candidates(p.shaft_axes, n_rolls, None, ROOF_UP)
        press = np.repeat(contact_estimate_mm(anatomy, scope.radius_mm, p.clearance_mm), n_rolls)
        if arm is not None and len(z):
            held = arm.flange_within_reach(np.broadcast_to(wps[i], z.shape), z, r)
            if held.any():
                z, r, press = z[held], r[held], press[held]
        axes.append(z)
        rolls.append(r)
        pressing.append(press)
    axes.append(goal.shaft_axis[None])
    rolls.append(goal.roll_up[None])
    pressing.append(np.zeros(1))
    views = [optics_forward(z, r, scope.optics_deg) for z, r in zip(axes, rolls)]
    views[0], views[-1] = start.forward[None], goal.forward[None]
    return _PoseCandidates(axes, rolls, views, pressing)


def _tip_path(ctx: SideContext, n_proposals: int, start: ScopePose, goal: ScopePose,
              watch: Stopwatch, max_detours: int = 60, explain: bool = True) -> tuple[GraphPath, np.ndarray]:
    """Stages 2–3: the A* tip path a straight shaft can follow, and the vertices its shortcuts keep.

    Returns
    -------
    path : GraphPath
        A* path; ``path.points_mm`` has shape (M, 3).
    keep : ndarray of int, shape (K,)
        Indices into ``path.points_mm`` of the smoothed path's vertices (timed as ``smoothing``).
    """
    with watch.lap("astar"):
        path = _shaft_reachable_path(ctx, n_proposals, start.position_mm, goal.position_mm,
                                     max_replans=max_detours, explain=explain)
    with watch.lap("smoothing"):
        keep = shortcut_indices(ctx.anatomy, path.points_mm, ctx.clearance_mm)
    return path, keep


def _propose_into(ctx: SideContext, cache: dict, keys: list, points: np.ndarray, which: list,
                  n_proposals: int) -> None:
    """Shaft proposals at ``points[which]`` (one batch) stored as ``cache[keys[i]]``.

    Parameters
    ----------
    points : ndarray, shape (P, 3)
    keys : list of tuple, length P
        Rounded positions of ``points``, the cache keys.
    which : list of int
        Indices into ``points``; nothing is computed when it is empty.
    """
    if which:
        for i, pr in zip(which, shaft_proposals_batch(ctx, points[which], n_proposals)):
            cache[keys[i]] = pr


def _waypoint_proposals(ctx: SideContext, raw: np.ndarray, keep: np.ndarray, cfg: PlannerConfig,
                        watch: Stopwatch) -> tuple[np.ndarray, np.ndarray, list]:
    """Stage 4: waypoints along the smoothed tip path and the shaft proposals at each interior one.

    A waypoint without a proposal is first looked at harder (4× denser
    opening samples). Where one still has none, the shortcut it lies on
    crosses a region no straight shaft reaches: it is split at its middle A*
    vertex (A* vertices are known to be reachable) and the path resampled.

    Parameters
    ----------
    ctx : SideContext
    raw : ndarray, shape (M, 3)
        The A* tip path.
    keep : ndarray of int, shape (K,)
        Indices into ``raw`` of the smoothed path's vertices.
    cfg : PlannerConfig
    watch : Stopwatch
        Resampling is timed into it as ``resample``.

    Returns
    -------
    smooth : ndarray, shape (K', 3)
        The smoothed path last resampled.
    wps : ndarray, shape (N + 1, 3)
        Waypoints, start to goal.
    props : list of ShaftProposals, length N − 1
        At the interior waypoints.

    Raises
    ------
    EndoNavError
        A waypoint between two adjacent A* vertices that no straight shaft reaches.
    """
    cache: dict[tuple, object] = {}
    looked_harder: set[tuple] = set()
    for _ in range(4 * len(raw)):
        with watch.lap("resample"):
            smooth = raw[keep]
            wps, segs = resample(smooth, cfg.waypoint_spacing_mm, return_segments=True)
        inner, keys = wps[1:-1], [tuple(np.round(w, 6)) for w in wps[1:-1]]
        _propose_into(ctx, cache, keys, inner, [i for i, k in enumerate(keys) if k not in cache], cfg.n_proposals)
        props = [cache[k] for k in keys]
        missing = [i + 1 for i, p in enumerate(props) if len(p) == 0]
        if missing:  # first look harder there: 4× denser opening samples
            retry = [i - 1 for i in missing if keys[i - 1] not in looked_harder]
            if retry:
                _propose_into(ctx, cache, keys, inner, retry, 4 * cfg.n_proposals)
                looked_harder.update(keys[i] for i in retry)
                props = [cache[k] for k in keys]
                missing = [i + 1 for i, p in enumerate(props) if len(p) == 0]
        if not missing:
            break
        split = sorted({(int(keep[s]) + int(keep[s + 1])) // 2 for s in set(segs[missing].tolist())
                        if keep[s + 1] - keep[s] > 1})
        if not split:
            p = wps[missing[0]]
            raise EndoNavError(
                f"no straight shaft through the {ctx.side} nostril reaches ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm "
                f"on the way to the goal with clearance {ctx.clearance_mm:.2f} mm; expected a goal the rigid scope "
                "can reach")
        keep = _clear_subsequence(ctx.anatomy, raw, np.unique(np.concatenate([keep, split])), ctx.clearance_mm)
    return smooth, wps, props


def _baseline(wps: np.ndarray, start: ScopePose, goal: ScopePose) -> np.ndarray:
    """Baseline view directions at the waypoints, shape (N + 1, 3): slerped by tip path fraction."""
    seg = np.linalg.norm(np.diff(wps, axis=0), axis=1)
    frac = np.concatenate([[0.0], np.cumsum(seg)]) / max(float(seg.sum()), 1e-12)
    return baseline_directions(start.forward, goal.forward, frac)


#: Rounds of the lazy DP (solve, forbid the bad transitions, solve again) before the waypoints are refined.
#: A leg that gets a sequence gets it in one or two rounds (all 163 solves that did on phantom 17 left with the
#: 4 mm scope, phantom 1 left with the 2.7 mm and the demo's left side with the 30°, 2026-12-18); one that does
#: not ran all 200 the bound used to allow in each of its six refinements, about 2 s per leg (phantom 17 left:
#: 28 s of failing DP in one nasal-cavity pass, for next-best views no leg reaches either way). A leg planned
#: again with every pose one the arm holds (``strict_arm``) keeps the former bound: each of its rounds may also
#: exclude the poses the arm does not hold, and how many it needs was not measured.
LAZY_DP_ROUNDS = 20
STRICT_ARM_DP_ROUNDS = 200


def _lazy_dp(ctx: SideContext, wps: np.ndarray, cands: _PoseCandidates, start: ScopePose, goal: ScopePose,
             cfg: PlannerConfig, max_rounds: int = LAZY_DP_ROUNDS, holds=None
             ) -> tuple[OrientationChoice | None, int]:
    """The DP with lazily forbidden transitions.

    A chosen transition whose interpolated shaft dips below ``d_min`` is
    forbidden, with every roll of the same two shafts, and the programme
    re-solved (checked with the proposals' own certified sampler; the
    independent safety check comes after), at most ``max_rounds`` times
    (:data:`LAZY_DP_ROUNDS`).

    Parameters
    ----------
    wps : ndarray, shape (N + 1, 3)
    cands : _PoseCandidates
        At the ``N + 1`` waypoints.
    holds : callable, optional
        ``ScopePose -> bool``: whether the arm holds a pose; a chosen interior pose it
        does not hold is excluded and the programme re-solved, like a forbidden transition.

    Returns
    -------
    choice : OrientationChoice or None
        ``None`` when the forbidden transitions leave no sequence.
    stuck : int
        Then the waypoint where the last sequence died (``-1`` with a choice).
    """
    baseline = _baseline(wps, start, goal)
    forbidden: dict[int, set] = {}
    excluded: dict[int, set] = {}
    for _ in range(max_rounds):
        try:
            choice = select_orientations(cands.forward, baseline, cfg.w_loc, cfg.w_goal, forbidden, excluded,
                                         [cfg.w_contact * p for p in cands.pressing])
        except NoOrientationSequence as exc:
            return None, exc.waypoint
        bad = _bad_transitions(ctx, wps, cands.shaft_axes, choice.indices)
        if not bad and holds is not None:
            held = [holds(ScopePose(wps[i], cands.shaft_axes[i][k], cands.roll_up[i][k], ctx.scope.optics_deg))
                    for i, k in enumerate(choice.indices[1:-1], start=1)]
            for i, ok in enumerate(held, start=1):
                if not ok:
                    excluded.setdefault(i, set()).add(int(choice.indices[i]))
            if not all(held):
                continue
        if not bad:
            return choice, -1
        for i in bad:
            # The transition test reads the shafts only: every roll of the same two shafts fails it too
            # (with angled optics, one at a time took up to 36 rounds per shaft pair).
            a = _same_shaft(cands.shaft_axes[i - 1], int(choice.indices[i - 1]))
            b = _same_shaft(cands.shaft_axes[i], int(choice.indices[i]))
            forbidden.setdefault(i, set()).update((int(x), int(y)) for x in a for y in b)
    return None, int(bad[0]) if bad else 1


def _same_shaft(shaft_axes: np.ndarray, k: int) -> np.ndarray:
    """Indices of the candidates whose shaft axis is candidate ``k``'s (its rolls: the same rows), shape (R,)."""
    return np.flatnonzero((shaft_axes == shaft_axes[k]).all(axis=1))


def _dense_proposals(ctx: SideContext, dense: dict, p_tip: np.ndarray, n_proposals: int):
    """Shaft proposals at one tip position ``p_tip`` (3,) with 4× the opening samples, cached in ``dense``."""
    key = tuple(np.round(p_tip, 6))
    if key not in dense:
        dense[key] = shaft_proposals_batch(ctx, p_tip[None], 4 * n_proposals)[0]
    return dense[key]


def _refine_motion(ctx: SideContext, wps: np.ndarray, props: list, i: int, dense: dict,
                   n_proposals: int) -> tuple[np.ndarray, list]:
    """Refine the motion into waypoint ``i``: a waypoint inserted before it, denser proposals around.

    The waypoint goes between ``i − 1`` and ``i`` at the first of the
    fractions 0.5, 0.3, 0.7 where a shaft reaches it (the middle of two
    reachable waypoints need not be reachable itself); the interior
    neighbours then get the denser proposals where those exist.

    Parameters
    ----------
    wps : ndarray, shape (N + 1, 3)
    props : list of ShaftProposals, length N − 1
    i : int
        In ``1 .. N``.

    Returns
    -------
    wps : ndarray, shape (N + 1, 3) or (N + 2, 3)
    props : list of ShaftProposals
        One per interior waypoint of the new ``wps``.
    """
    inserted = False
    for f in (0.5, 0.3, 0.7):
        mid = wps[i - 1] + f * (wps[i] - wps[i - 1])
        pr = _dense_proposals(ctx, dense, mid, n_proposals)
        if len(pr):
            wps = np.concatenate([wps[:i], mid[None], wps[i:]])
            props = list(props[:i - 1]) + [pr] + list(props[i - 1:])
            inserted = True
            break
    inner = list(props)
    lo, hi = (i - 1, i + 2) if inserted else (i - 1, i + 1)
    for j in range(max(1, lo), min(len(wps) - 1, hi)):  # interior neighbours, denser
        pr = _dense_proposals(ctx, dense, wps[j], n_proposals)
        if len(pr):
            inner[j - 1] = pr
    return wps, inner


def _choose_orientations(ctx: SideContext, wps: np.ndarray, props: list, cands: _PoseCandidates,
                         start: ScopePose, goal: ScopePose, cfg: PlannerConfig, arm=None,
                         strict_arm: bool = False) -> tuple[np.ndarray, _PoseCandidates, OrientationChoice]:
    """Stage 5: one orientation per waypoint (lazy DP), refining the motion where no sequence survives.

    Parameters
    ----------
    wps : ndarray, shape (N + 1, 3)
    props : list of ShaftProposals, length N − 1
    cands : _PoseCandidates
        From ``props`` (:func:`_candidate_sets`).

    Returns
    -------
    wps : ndarray, shape (N' + 1, 3)
        With the waypoints refinement inserted.
    cands : _PoseCandidates
        At those waypoints.
    choice : OrientationChoice

    Raises
    ------
    EndoNavError
        No sequence after six refinements.
    """
    dense: dict[tuple, object] = {}  # denser proposals by rounded tip position, across refinements
    holds = arm.reachable if (arm is not None and strict_arm) else None
    for _refine in range(6):
        choice, stuck = _lazy_dp(ctx, wps, cands, start, goal, cfg, holds=holds,
                                 max_rounds=LAZY_DP_ROUNDS if holds is None else STRICT_ARM_DP_ROUNDS)
        if choice is not None:
            return wps, cands, choice
        i = max(1, min(stuck, len(wps) - 1))
        wps, props = _refine_motion(ctx, wps, props, i, dense, cfg.n_proposals)
        cands = _candidate_sets(ctx.anatomy, props, start, goal, ctx.scope, cfg, arm, wps)
    p = wps[i]
    if holds is not None:
        raise EndoNavError(f"no smooth orientation sequence through the {ctx.side} nostril that the arm can hold "
                           f"keeps the shaft clear near ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm; expected a "
                           "base placement from which the arm reaches the way there")
    raise EndoNavError(f"no smooth orientation sequence through the {ctx.side} nostril keeps the shaft clear "
                       f"near ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm; expected a wider passage")


def _finish_poses(wps: np.ndarray, cands: _PoseCandidates, choice: OrientationChoice, start: ScopePose,
                  goal: ScopePose, scope: Endoscope, cfg: PlannerConfig, roll_turns: int = 0) -> list[ScopePose]:
    """The chosen poses, rolls settled, densified where consecutive ones turn more than the step limit allows.

    Parameters
    ----------
    wps : ndarray, shape (N + 1, 3)
    cands : _PoseCandidates
    choice : OrientationChoice
        ``choice.indices`` (N + 1,) into ``cands``.
    roll_turns : int
        Full turns of roll added on the way (the arm's choice: which way round to roll).

    Returns
    -------
    list of ScopePose
        From exactly ``start`` to exactly ``goal``; at least ``N + 1``.
    """
    poses = [ScopePose(wps[i].copy(), cands.shaft_axes[i][k], cands.roll_up[i][k], scope.optics_deg)
             for i, k in enumerate(choice.indices)]
    if scope.optics_deg == 0:
        # Roll does not change a 0° view: carry it over smoothly and end at the goal's roll.
        axes = np.array([q.shaft_axis for q in poses])
        rolls = _transport_rolls(axes, start.roll_up, goal.roll_up, turns=roll_turns)
        poses = [ScopePose(wps[i].copy(), axes[i], rolls[i], scope.optics_deg) for i in range(len(wps))]
    poses[0], poses[-1] = start, goal
    if scope.optics_deg != 0:
        poses = _smooth_rolls(poses, cfg.max_orientation_step_deg, roll_turns)
    return _densify(poses, 0.8 * cfg.max_orientation_step_deg)


def _safety_check(ctx: SideContext, traj: PoseTrajectory, cfg: PlannerConfig) -> SafetyReport:
    """Stage 6: the independent check; a trajectory that fails it raises :class:`UnsafePlanError`."""
    report = check_trajectory(ctx.anatomy, ctx.side, traj, ctx.scope, ctx.clearance_mm,
                              max_orientation_step_deg=cfg.max_orientation_step_deg,
                              tolerance_mm=PLANNER_TOLERANCE_MM)
    if not report.ok:
        raise UnsafePlanError(report)
    return report


def plan_to_pose(anatomy, side: Side, start: ScopePose, goal: ScopePose, scope: Endoscope | None = None,
                 config: PlannerConfig | None = None, label: str = "to:goal", check: bool = True,
                 roll_turns: int = 0, arm=None, strict_arm: bool = False) -> Plan:
    """Collision-free, nostril-constrained pose trajectory from ``start`` to ``goal``.

    Parameters
    ----------
    anatomy : Anatomy
    side : {"left", "right"}
        The nostril the scope is in.
    start, goal : ScopePose
        Current pose and target viewpoint; the trajectory begins and ends exactly there.
    scope : Endoscope
    config : PlannerConfig
    label : str
        Segment label for the poses.
    check : bool
        Run the safety check (``False`` only for callers that check the
        joined trajectory themselves, as :func:`plan_pass` does; ``safety`` is then ``None``).
    roll_turns : int
        Full turns of roll added on the way (default none: the shortest way round); the
        arm-aware pass planner asks for ±1 where the shortest way winds a joint into its limit.
    arm : ArmReach, optional
        Orientation candidates whose flange is beyond the arm's reach are left out
        (:meth:`~endonav.robot.reach.ArmReach.flange_within_reach`).
    strict_arm : bool
        With ``arm``: every chosen waypoint pose is one the arm holds (cold IK per
        chosen pose, cached; what the pass planner asks for when the arm could not
        follow the leg planned without it).

    Raises
    ------
    EndoNavError
        Unreachable goal, no free space, or no shaft orientation at some waypoint.
    UnsafePlanError
        The independent safety check failed (the plan is not returned).
    """
    scope = scope or Endoscope(optics_deg=start.optics_deg)
    cfg = config or PlannerConfig()
    watch = Stopwatch()
    with watch.lap("freespace"):
        ctx = side_context(anatomy, side, scope, cfg.clearance_mm(scope), cfg.grid_step_mm)
        fs = ctx.free_space  # built here on first use
    path, keep = _tip_path(ctx, cfg.n_proposals, start, goal, watch, cfg.max_detours, cfg.explain_refusals)
    with watch.lap("proposals"):
        smooth, wps, props = _waypoint_proposals(ctx, path.points_mm, keep, cfg, watch)
        if len(wps) < 2:  # goal at the start position: turn in place
            wps, props = np.stack([start.position_mm, goal.position_mm]), []
    watch.times["proposals"] -= watch.times["resample"]  # resampling, timed inside, is reported on its own
    with watch.lap("proposals"):
        cands = _candidate_sets(ctx.anatomy, props, start, goal, scope, cfg, arm, wps)
    with watch.lap("dp"):
        wps, cands, choice = _choose_orientations(ctx, wps, props, cands, start, goal, cfg, arm, strict_arm)
        poses = _finish_poses(wps, cands, choice, start, goal, scope, cfg, roll_turns)
        traj = PoseTrajectory(tuple(poses), side, scope.optics_deg, (label,) * len(poses), scope)
    report = None
    if check:
        with watch.lap("safety"):
            report = _safety_check(ctx, traj, cfg)
    watch.times["total"] = watch.elapsed()
    return Plan(side, wps, traj, path.length_mm, polyline_length(smooth), report, watch.times, choice,
                np.array([len(c) for c in cands.forward]),
                {"free_space": fs.to_json(), "astar": {"expanded": path.expanded, "cost_mm": path.cost_mm},
                 **({"roll_turns": roll_turns} if roll_turns else {})},
                (wps, cands, start, goal, scope, cfg, label))


def rerolled(plan: Plan, turns: int) -> Plan:
    """The same leg (tip path, shafts) rolling ``turns`` more full turns on the way; unchecked.

    A roll of a full turn ends in the same pose, so which way round the scope
    rolls is free: the arm takes the way that keeps its joints inside their
    limits (:func:`endonav.planning.pass_plan.plan_pass` with an arm).

    Raises
    ------
    EndoNavError
        ``plan`` was not made by :func:`plan_to_pose` (nothing to rebuild from).
    """
    if plan.roll_basis is None:
        raise EndoNavError("this plan cannot be rolled the other way: it was not made by plan_to_pose")
    wps, cands, start, goal, scope, cfg, label = plan.roll_basis
    poses = _finish_poses(wps, cands, plan.choice, start, goal, scope, cfg, turns)
    traj = PoseTrajectory(tuple(poses), plan.side, scope.optics_deg, (label,) * len(poses), scope)
    extra = {k: v for k, v in plan.extra.items() if k != "roll_turns"}
    return dataclasses.replace(plan, trajectory=traj, safety=None,
                               extra={**extra, **({"roll_turns": turns} if turns else {})})


# ------------------------------------------------------------ legs along shaft lines
#: How far inside the nostril plane a leg along shaft lines turns from one line to the other, mm
#: (the entry stretch's inside pose is at most this deep).
SHAFT_LINE_DEPTH_MM = 3.0


def straight_trajectory(a: ScopePose, b: ScopePose, spacing_mm: float, label: str, side: Side,
                        scope: Endoscope) -> PoseTrajectory:
    """Tip from ``a`` to ``b`` in a straight line, holding ``a``'s shaft axis and roll (an insertion or a retraction)."""
    pts = resample(np.stack([a.position_mm, b.position_mm]), spacing_mm)
    poses = tuple(ScopePose(p.copy(), a.shaft_axis.copy(), a.roll_up.copy(), a.optics_deg) for p in pts)
    return PoseTrajectory(poses, side, scope.optics_deg, (label,) * len(poses), scope)


#: Longest tip move of a direct leg between two views, mm (:func:`plan_direct`).
DIRECT_LEG_MAX_MM = 30.0


def plan_direct(anatomy, side: Side, start: ScopePose, goal: ScopePose, scope: Endoscope | None = None,
                config: PlannerConfig | None = None, label: str = "to:goal",
                max_mm: float = DIRECT_LEG_MAX_MM) -> Plan:
    """A short leg straight from ``start`` to ``goal``: the tip along the line, the shaft turning evenly.

    Between two nearby views the free-space graph may have no way: both deep in a slit its lattice
    does not resolve (the tips of the dense view search lie there), or across a neck it holds as
    another component. The scope can still move straight from one to the other, the tip on the
    segment and the shaft slerped between the two axes (the roll carried along and turned evenly),
    if every pose on the way keeps the safety model. That is the only test: the leg is accepted when
    the project's independent check (:func:`~endonav.planning.safety.check_trajectory`, with the
    planner's no tolerance) passes it alone under the model's limits less the slack the planner keeps
    everywhere else (:func:`~endonav.access.tissue.planning_limits`: the view's slack, 0.1 mm by default
    and more with a robust margin, added to the hard clearance and taken from the indentation; the timed joint spline strays from the planned poses by a tenth of a millimetre or two, and
    measured without the slack the monitor read 0.495 mm from bone on such a leg); the pass's check judges
    it again joined, with the model itself.

    Raises
    ------
    EndoNavError
        The views are more than ``max_mm`` apart, or the straight leg fails the check (its first
        failure named).
    """
    import time

    t0 = time.perf_counter()
    scope = scope or Endoscope(optics_deg=start.optics_deg)
    cfg = config or PlannerConfig()
    d = float(np.linalg.norm(goal.position_mm - start.position_mm))
    if d > max_mm:
        raise EndoNavError(f"no direct leg to {label[3:] or 'the goal'}: the views are {d:.1f} mm apart "
                           f"(at most {max_mm:g} mm)")
    n = max(1, int(math.ceil(d / cfg.waypoint_spacing_mm)))
    t = np.arange(n + 1) / n
    wps = start.position_mm + t[:, None] * (goal.position_mm - start.position_mm)
    axes = slerp(start.shaft_axis, goal.shaft_axis, t)
    rolls = _transport_rolls(axes, start.roll_up, goal.roll_up)
    poses = [start] + [ScopePose(wps[i], axes[i], rolls[i], start.optics_deg) for i in range(1, n)] + [goal]
    poses = _densify(poses, 0.8 * cfg.max_orientation_step_deg)
    traj = PoseTrajectory(tuple(poses), side, scope.optics_deg, (label,) * len(poses), scope)
    report = check_trajectory(anatomy, side, traj, scope, cfg.clearance_mm(scope),
                              max_orientation_step_deg=cfg.max_orientation_step_deg,
                              tolerance_mm=PLANNER_TOLERANCE_MM, safety=planning_limits(anatomy))
    if not report.ok:
        raise EndoNavError(f"no direct leg to {label[3:] or 'the goal'}: {report.failures[0]}")
    seconds = time.perf_counter() - t0
    choice = OrientationChoice(np.zeros(n + 1, dtype=int), 0.0, 0.0, 0.0)
    return Plan(side, wps, traj, d, d, None, {"direct": seconds, "total": seconds}, choice,
                np.ones(n + 1, dtype=int), {"direct": {"length_mm": round(d, 3)}})


def shaft_line_pose(anatomy, side: Side, pose: ScopePose, depth_mm: float = SHAFT_LINE_DEPTH_MM) -> ScopePose | None:
    """The pose on ``pose``'s own shaft line with its tip ``depth_mm`` inside the nostril plane.

    Same shaft axis and roll: the scope pulled straight back along itself. None
    when ``pose``'s tip is not deeper than that or its shaft does not point into the nose.
    """
    nostril = anatomy.nostrils[side]
    inward = float(pose.shaft_axis @ nostril.normal)  # the normal points out of the nose
    h_tip = float((pose.position_mm - nostril.center_mm) @ nostril.normal)
    if inward > -1e-6 or h_tip >= -depth_mm - 1e-6:
        return None
    back_mm = (h_tip + depth_mm) / inward
    return ScopePose(pose.position_mm - back_mm * pose.shaft_axis, pose.shaft_axis.copy(), pose.roll_up.copy(),
                     pose.optics_deg)


def plan_along_shaft_lines(anatomy, side: Side, start: ScopePose, goal: ScopePose, scope: Endoscope | None = None,
                           config: PlannerConfig | None = None, label: str = "to:goal", arm=None,
                           strict_arm: bool = False) -> Plan:
    """A leg through a passage too thin for the free-space graph: straight along the shafts' own lines.

    A tip whose shaft is clear all the way to the nostril is reached by sliding
    the scope in along that shaft, whatever the voxel graph says: every tip
    position on the way holds a part of the same clear shaft. Where
    :func:`plan_to_pose` finds no graph path (a deep view in a slit narrower
    than the lattice resolves), the leg goes out along the start's shaft line to
    just inside the nostril (:func:`shaft_line_pose`) and in along the goal's,
    with a :func:`plan_to_pose` leg between the two lines near the opening, where
    the passage is widest (or along only one line, where the other end is near the
    opening or that fails). The straight stretches hold
    one shaft, so the orientation does not change on them; the pass's
    independent check judges the whole leg like any other.

    Returns
    -------
    Plan
        ``extra["shaft_lines"]`` gives the lengths of the stretch out along the start's
        line and in along the goal's (mm); not checked (``safety`` None) and not re-rollable.

    Raises
    ------
    EndoNavError
        When no variant connects (the last variant's reason).
    """
    scope = scope or Endoscope(optics_deg=start.optics_deg)
    cfg = config or PlannerConfig()
    q_start, q_goal = shaft_line_pose(anatomy, side, start), shaft_line_pose(anatomy, side, goal)
    # Both lines first where there are two: the leg between them runs near the opening, where the
    # graph is widest, so it is found at once; a deep end off the graph makes A* search long to fail.
    # (where an end has no line, only the variant along the other one is left, tried once)
    if q_start is None or q_goal is None:
        variants = [] if q_start is None and q_goal is None else [(q_start, q_goal)]
    else:
        variants = [(q_start, q_goal), (None, q_goal), (q_start, None)]
    last = EndoNavError(f"no shaft line to follow: neither {label[3:] or 'end'} of the leg lies deeper than "
                        f"{SHAFT_LINE_DEPTH_MM:g} mm inside the {side} nostril")
    for out_to, in_from in variants:
        a, b = out_to or start, in_from or goal
        try:
            middle = plan_to_pose(anatomy, side, a, b, scope, cfg, label, check=False, arm=arm,
                                  strict_arm=strict_arm)
        except UnsafePlanError:
            raise
        except EndoNavError as exc:
            last = exc
            continue
        traj, wps = middle.trajectory, [middle.waypoints_mm]
        out_mm = in_mm = 0.0
        if out_to is not None:
            back = straight_trajectory(start, out_to, cfg.waypoint_spacing_mm, label, side, scope)
            traj, out_mm = back.concat(traj), back.length_mm
            wps.insert(0, np.stack([start.position_mm]))
        if in_from is not None:
            ahead = straight_trajectory(in_from, goal, cfg.waypoint_spacing_mm, label, side, scope)
            traj, in_mm = traj.concat(ahead), ahead.length_mm
            wps.append(np.stack([goal.position_mm]))
        wps = np.concatenate(wps)
        n_cand = np.concatenate([np.ones(int(out_to is not None), int), middle.n_candidates,
                                 np.ones(int(in_from is not None), int)])
        choice = dataclasses.replace(middle.choice, indices=np.concatenate(
            [np.zeros(int(out_to is not None), int), middle.choice.indices, np.zeros(int(in_from is not None), int)]))
        return Plan(side, wps, traj, middle.raw_length_mm + out_mm + in_mm,
                    middle.smoothed_length_mm + out_mm + in_mm, None, middle.timings_s, choice, n_cand,
                    {**middle.extra, "shaft_lines": {"out_mm": round(out_mm, 3), "in_mm": round(in_mm, 3)}})
    raise last
