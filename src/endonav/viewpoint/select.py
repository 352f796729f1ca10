"""Target viewpoint generation: one feasible pose that shows what the objective asks for.

Structure objectives (paper, "Target Viewpoint Optimization"):

1. the tip search region ``B`` from the objective's region buckets
   (:mod:`endonav.viewpoint.region`), grown in steps when it holds no
   feasible tip;
2. feasible tip positions: nodes of the approach side's free-space graph
   (inside the airway, reachable from that nostril, SDF ≥ scope radius +
   margin) that lie in ``B``;
3. nostril-pivot orientation proposals at each position
   (:mod:`endonav.viewpoint.orientations`: only shafts that pass the nostril
   opening and keep clearance along their whole length);
4. every candidate is scored ``S = ½ S_align + ½ S_framing``
   (:mod:`endonav.viewpoint.scoring`); the best by an occlusion-free score
   are ray cast, and only those that see at least ``min_visible_fraction``
   of the target's surface samples are feasible; the best feasible wins.

Direction objectives ("look up", "advance"): among the feasible poses near
the current tip (within a radius set by the magnitude), the one whose
forward direction best points the requested way; advance and withdraw move
the tip along the cavity's EN axis by a magnitude-dependent distance and keep
the view direction closest to the current one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from endonav.anatomy.ontology import structure_key
from endonav.camera.rays import caster_for
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import EndoNavError
from endonav.planning.freespace import free_space
from endonav.viewpoint.orientations import poses_from_shafts, shaft_proposals_batch
from endonav.viewpoint.region import SearchRegion, search_region
from endonav.viewpoint.scoring import score_candidates, target_surface, visible_terms

MOVE_MM = {"slightly": 5.0, "moderately": 10.0, "considerably": 18.0, "extremely": 28.0}
"""Tip travel along EN of advance/withdraw commands, by magnitude."""

LOOK_RADIUS_MM = {"slightly": 4.0, "moderately": 8.0, "considerably": 12.0, "extremely": 16.0}
"""How far the tip may move to turn the view for look-up/down/lateral/septal commands, by magnitude."""


@dataclass(frozen=True)
class ViewpointConfig:
    """Settings of viewpoint generation.

    Attributes
    ----------
    margin_mm : float
        Clearance beyond the scope radius (``d_min = radius + margin``).
    position_step_mm : float
        Spacing of candidate tip positions in ``B``.
    max_positions : int
        Most tip positions evaluated in the region (evenly thinned beyond).
    max_positions_fallback : int
        Most tip positions evaluated when the whole airway is searched.
    n_proposals : int
        Nostril opening points tested per position.
    n_visibility : int
        Best candidates (by occlusion-free score) that are ray cast.
    min_visible_fraction : float
        Fraction of the target's samples that must be visible for feasibility.
    grow_steps_mm : tuple of float
        How ``B`` is grown when it holds no feasible tip.
    """

    margin_mm: float = 0.5
    position_step_mm: float = 2.0
    max_positions: int = 120
    max_positions_fallback: int = 300
    n_proposals: int = 32
    n_visibility: int = 40
    min_visible_fraction: float = 0.3
    grow_steps_mm: tuple = (0.0, 3.0, 6.0, 10.0, 16.0)

    def clearance_mm(self, scope: Endoscope) -> float:
        return scope.radius_mm + self.margin_mm


@dataclass(frozen=True)
class Viewpoint:
    """The chosen target viewpoint and how it was chosen.

    Attributes
    ----------
    pose : ScopePose
    objective : dict
        The objective (JSON) it serves.
    score, s_align, s_framing, visible_fraction : float
        Score terms (NaN where not applicable, e.g. direction objectives).
    n_positions, n_candidates : int
        Feasible tip positions and orientation candidates considered.
    region : dict
        The search region actually used (JSON).
    clearance_mm : float
        SDF at the tip.
    time_s : float
    """

    pose: ScopePose
    objective: dict
    score: float
    s_align: float
    s_framing: float
    visible_fraction: float
    n_positions: int
    n_candidates: int
    region: dict
    clearance_mm: float
    time_s: float
    notes: tuple = field(default=())

    def to_json(self) -> dict:
        f = lambda v: None if not np.isfinite(v) else float(v)  # noqa: E731
        return {"pose": self.pose.to_json(), "objective": self.objective, "score": f(self.score),
                "s_align": f(self.s_align), "s_framing": f(self.s_framing),
                "visible_fraction": f(self.visible_fraction), "n_positions": self.n_positions,
                "n_candidates": self.n_candidates, "region": self.region, "clearance_mm": float(self.clearance_mm),
                "time_s": self.time_s, "notes": list(self.notes)}


def _thin(points: np.ndarray, n: int) -> np.ndarray:
    if len(points) <= n:
        return points
    return points[np.linspace(0, len(points) - 1, n).round().astype(int)]


def _lattice_positions(fs, region: SearchRegion, step_mm: float) -> np.ndarray:
    """Free-space nodes inside the region, thinned to about one per ``step_mm`` cube."""
    nodes = fs.nodes_mm[region.contains(fs.nodes_mm)]
    if not len(nodes):
        return nodes
    cell = np.floor(region.coordinates(nodes) / step_mm).astype(np.int64)
    _, first = np.unique(cell, axis=0, return_index=True)
    return nodes[np.sort(first)]


def _candidates(anatomy, side, positions, scope, d_min, n_proposals, up, prev_roll_up=None):
    """Poses (list) and their tip indices for all proposals at all positions."""
    props = shaft_proposals_batch(anatomy, side, positions, scope, d_min, n_proposals)
    poses, owner = [], []
    for i, pr in enumerate(props):
        if len(pr):
            ps = poses_from_shafts(pr, scope, prev_roll_up, up)
            poses += ps
            owner += [i] * len(ps)
    return poses, np.array(owner, dtype=int)


def _rotations(poses: list[ScopePose]) -> np.ndarray:
    return np.stack([p.world_T_camera[:3, :3] for p in poses]) if poses else np.zeros((0, 3, 3))


def structure_viewpoint(anatomy, scene, objective, scope: Endoscope, config: ViewpointConfig,
                        intrinsics: CameraIntrinsics) -> Viewpoint:
    """Best feasible pose for a structure objective (see module docstring)."""
    t0 = time.perf_counter()
    side = objective.side
    node = scene.structure(objective.structure, side)
    cavity = scene.cavity(side)
    key = structure_key(objective.structure, side)
    target = target_surface(anatomy, key, node.facing_vector)
    d_min = config.clearance_mm(scope)
    fs = free_space(anatomy, side, d_min)
    up = -cavity.axis("RF")  # image up toward the roof of this cavity
    caster = caster_for(anatomy)
    base = search_region(objective.region.to_json(), cavity)
    notes = []
    n_pos = n_cand = 0
    best = None

    def best_among(positions, by_view: bool):
        """Best feasible candidate at these tip positions (None if none sees enough)."""
        nonlocal n_pos, n_cand
        poses, owner = _candidates(anatomy, side, positions, scope, d_min, config.n_proposals, up)
        if not poses:
            return None
        n_pos, n_cand = len(np.unique(owner)), len(poses)
        pos = np.stack([p.position_mm for p in poses])
        sc = score_candidates(pos, _rotations(poses), target, intrinsics)
        enough = sc.in_view >= config.min_visible_fraction
        # Ray cast the most promising: enough of the target in view first, then by score
        # (or, searching the whole airway, by how much of the target is in view).
        order = np.lexsort((-(sc.in_view if by_view else sc.score), ~enough))
        order = order[sc.in_view[order] > 0][: config.n_visibility]
        found = None
        for i in order:
            vis, s_framing = visible_terms(caster, poses[i].world_T_camera, target, intrinsics)
            if vis < config.min_visible_fraction:
                continue
            s = 0.5 * sc.s_align[i] + 0.5 * s_framing
            if found is None or s > found[0]:
                found = (s, i, sc.s_align[i], s_framing, vis, poses[i])
        return found

    for grow in config.grow_steps_mm:
        region = base.grown(grow) if grow else base
        positions = _thin(_lattice_positions(fs, region, config.position_step_mm), config.max_positions)
        if len(positions):
            best = best_among(positions, by_view=False)
        if best is not None:
            if grow:
                notes.append(f"search region grown by {grow:g} mm to find a feasible view")
            break
    if best is None:
        # The predicted region holds no good view: search the whole reachable airway.
        region = SearchRegion(side, cavity.center_mm, cavity.axes, np.full(3, -np.inf), np.full(3, np.inf),
                              {"EN": "any", "LS": "any", "RF": "any"})
        positions = _thin(_lattice_positions(fs, base.grown(1e6), 2 * config.position_step_mm),
                          config.max_positions_fallback)
        best = best_among(positions, by_view=True)
        if best is not None:
            notes.append("no good view in the predicted region; searched the whole airway")
    if best is None:
        raise EndoNavError(
            f"the {node.structure.replace('_', ' ')} ({side}) cannot be seen well from any feasible pose: no "
            f"pose through the {side} nostril with {d_min:.2f} mm clearance sees "
            f"{100 * config.min_visible_fraction:.0f}% of it")
    s, i, s_align, s_framing, vis, pose = best
    phi = float(anatomy.sdf_at(pose.position_mm[None])[0])
    return Viewpoint(pose, objective.to_json(), float(s), float(s_align), float(s_framing), float(vis), n_pos,
                     n_cand, region.to_json(), phi, time.perf_counter() - t0, tuple(notes))


def home_pose(anatomy, side: str, scope: Endoscope, config: ViewpointConfig) -> ScopePose:
    """The pose just inside the nostril on its axis, where a pass starts."""
    from endonav.planning.pass_plan import entry_axis

    return entry_axis(anatomy, side, scope, config.clearance_mm(scope)).inside


def direction_viewpoint(anatomy, scene, objective, scope: Endoscope, config: ViewpointConfig,
                        current: ScopePose | None) -> Viewpoint:
    """Pose for a directional objective relative to the current pose (see module docstring)."""
    t0 = time.perf_counter()
    side = objective.side
    if side is None:
        raise EndoNavError("a direction command needs a side; pass --side left or right")
    cavity = scene.cavity(side)
    d_min = config.clearance_mm(scope)
    fs = free_space(anatomy, side, d_min)
    current = current or home_pose(anatomy, side, scope, config)
    up = -cavity.axis("RF")
    want = cavity.direction(objective.direction)
    p0 = current.position_mm
    mag = objective.magnitude
    if objective.direction in ("entry", "nasopharynx"):
        goal = p0 + MOVE_MM[mag] * want
        d = np.linalg.norm(fs.nodes_mm - goal, axis=1)
        near = fs.nodes_mm[np.argsort(d)[:60]]
        positions = _thin(near, 30)
    else:
        d = np.linalg.norm(fs.nodes_mm - p0, axis=1)
        positions = _thin(fs.nodes_mm[d <= LOOK_RADIUS_MM[mag]], config.max_positions)
    if not len(positions):
        raise EndoNavError(f"no feasible tip position near ({p0[0]:.1f}, {p0[1]:.1f}, {p0[2]:.1f}) mm "
                           f"to move {mag} toward the {objective.direction}")
    poses, owner = _candidates(anatomy, side, positions, scope, d_min, config.n_proposals, up, current.roll_up)
    if not poses:
        raise EndoNavError(f"no shaft through the {side} nostril reaches the tip positions near the current one "
                           f"with {d_min:.2f} mm clearance")
    fwd = np.stack([p.forward for p in poses])
    pos = np.stack([p.position_mm for p in poses])
    if objective.direction in ("entry", "nasopharynx"):
        # Reach the new depth first, then keep looking the same way.
        depth = (pos - p0) @ want
        cost = np.abs(depth - MOVE_MM[mag]) - 5.0 * (fwd @ current.forward)
    else:
        # Point the requested way; barely move the tip to do it.
        cost = -(fwd @ want) + 0.01 * np.linalg.norm(pos - p0, axis=1)
    i = int(np.argmin(cost))
    pose = poses[i]
    phi = float(anatomy.sdf_at(pose.position_mm[None])[0])
    nan = float("nan")
    region = {"from_mm": p0.tolist(), "direction": objective.direction, "magnitude": mag}
    return Viewpoint(pose, objective.to_json(), nan, float(fwd[i] @ want), nan, nan, len(positions), len(poses),
                     region, phi, time.perf_counter() - t0)


def target_viewpoint(anatomy, scene, objective, scope: Endoscope | None = None, current: ScopePose | None = None,
                     config: ViewpointConfig | None = None, intrinsics: CameraIntrinsics | None = None) -> Viewpoint:
    """The viewpoint for one validated objective.

    Parameters
    ----------
    anatomy : Anatomy
    scene : SceneGraph
        Of the same anatomy.
    objective : Objective
    scope : Endoscope, optional
        Default 4 mm 0°.
    current : ScopePose, optional
        Current pose (direction objectives move relative to it; default the
        pose just inside the nostril).
    config : ViewpointConfig, optional
    intrinsics : CameraIntrinsics, optional

    Raises
    ------
    EndoNavError
        When nothing feasible shows the target.
    """
    scope = scope or Endoscope()
    config = config or ViewpointConfig()
    intrinsics = intrinsics or CameraIntrinsics.default()
    if objective.kind == "structure":
        return structure_viewpoint(anatomy, scene, objective, scope, config, intrinsics)
    return direction_viewpoint(anatomy, scene, objective, scope, config, current)
