"""Target viewpoint generation: one feasible pose that shows what the objective asks for.

Structure objectives (paper, "Target Viewpoint Optimization"):

1. the tip search region ``B`` from the objective's region buckets
   (:mod:`endonav.viewpoint.region`), grown in steps when it holds no
   feasible view;
2. feasible tip positions: nodes of the approach side's free-space graph
   (inside the airway, reachable from that nostril, SDF ≥ scope radius +
   margin) that lie in ``B``, thinned to one per ``position_step_mm`` cube;
3. nostril-pivot orientation proposals at each position
   (:mod:`endonav.access.shafts`: only shafts that pass the nostril
   opening and keep clearance along their whole length), cached per
   free-space node so that later commands on the same head reuse them;
4. every candidate is scored ``S = ½ S_align + ½ S_framing`` without
   occlusion (:func:`~endonav.viewpoint.scoring.score_candidates`); the best
   that have enough of the target in the aperture are ray cast in one batch
   (:func:`~endonav.viewpoint.scoring.visible_fractions`) and only those that
   see at least ``min_visible_fraction`` of the target's surface samples are
   feasible;
5. when ``B`` (grown) holds no feasible view, a coarse lattice of the whole
   reachable airway is searched, ranked by how much of the target is in view,
   then densely around the best infeasible views; as the last resort, the
   tips of the grown ``B`` a straight shaft reaches (one per cube, the one of
   greatest clearance: in a narrow nose they are a thin tube the lattices
   above can miss);
6. a refinement round around the best candidate: every free-space node
   within ``refine_radius_mm`` with twice as many shaft proposals;
7. the winner is re-certified (clearance along the shaft, nostril passage)
   before it is returned.

Direction objectives ("look up", "advance"): among the feasible poses at the
current tip the one whose forward direction best points the requested way;
with a 0° scope the shaft through the nostril fixes the view, so when the
view cannot turn there the tip may move within a magnitude-dependent radius.
Advance and withdraw move the tip along the cavity's EN axis by a
magnitude-dependent distance and keep the view direction closest to the
current one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from endonav.access.clearance import certify_pose, shaft_clearance
from endonav.access.context import SideContext, side_context
from endonav.access.entry import entry_axis
from endonav.access.freespace import project_to_graph
from endonav.access.shafts import node_shafts
from endonav.access.tissue import contact_estimate_mm
from endonav.anatomy.ontology import Side, structure_key
from endonav.camera.rays import caster_for
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.frames import optics_forward, optics_up, roll_candidates
from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import EndoNavError, NotVisibleError
from endonav.stopwatch import Stopwatch
from endonav.viewpoint.region import SearchRegion, search_region
from endonav.viewpoint.scoring import (
    score_candidates,
    target_surface,
    visible_fractions,
)

MOVE_MM = {"slightly": 5.0, "moderately": 10.0, "considerably": 18.0, "extremely": 28.0}
"""Tip travel along EN of advance/withdraw commands, by magnitude."""

LOOK_RADIUS_MM = {"slightly": 4.0, "moderately": 8.0, "considerably": 12.0, "extremely": 16.0}
"""How far the tip may move to turn the view for look-up/down/lateral/septal commands, by magnitude."""

RANK_SAMPLES = 100
"""Target samples used for the occlusion-free ranking of all candidates (the ray cast uses all)."""

RANK_SLACK = 0.08
"""How far below ``min_visible_fraction`` the subsampled in-view fraction may be and still be ray cast."""

NEAR_MISSES = 3
"""How many of the best infeasible views a failed coarse search refines around."""
MAX_REACH_ASKED = 8
"""Per batch of candidates, how many of the best views the arm is asked about (cold IK each, cached)."""
CONTACT_PENALTY_PER_MM = 0.1
"""Score (0–1) a view loses per mm it may press the mucosa: a contact-free view wins unless the
pressing one scores 0.1 higher per mm (the score's spread between good views is about that)."""

NEAR_MISS_ROUNDS = 3
"""Rounds of that dense search (each around the best views of the previous one)."""

NEAR_MISS_SLACK = 0.06
"""How far below ``min_visible_fraction`` a near miss may be and still be refined."""

MIN_TURN = math.sin(math.radians(3.0))
"""A look command must turn the view at least this much toward the requested way (else the tip moves)."""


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
    fallback_step_mm : float
        Spacing of the tip positions when the whole airway is searched.
    n_proposals : int
        Nostril opening points tested per position.
    n_visibility : int
        Best candidates (by occlusion-free score) that are ray cast.
    n_visibility_fallback : int
        Candidates ray cast when the whole airway is searched.
    refine_radius_mm : float
        Radius of the refinement round around the best candidate (0: none).
    min_visible_fraction : float
        Fraction of the target's samples that must be visible for feasibility.
    grow_steps_mm : tuple of float
        How ``B`` is grown when it holds no feasible view.
    """

    margin_mm: float = 0.5
    position_step_mm: float = 2.0
    max_positions: int = 160
    fallback_step_mm: float = 3.0
    n_proposals: int = 32
    n_visibility: int = 96
    n_visibility_fallback: int = 320
    refine_radius_mm: float = 3.0
    min_visible_fraction: float = 0.3
    grow_steps_mm: tuple = (0.0, 4.0, 10.0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.margin_mm) and self.margin_mm >= 0):
            raise EndoNavError(f"viewpoint margin_mm {self.margin_mm} must be a non-negative number of mm")
        for name in ("position_step_mm", "fallback_step_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise EndoNavError(f"viewpoint {name} {v} must be a positive number of mm")
        if self.refine_radius_mm < 0:
            raise EndoNavError(f"viewpoint refine_radius_mm {self.refine_radius_mm} must be >= 0 (0: no refinement)")
        for name in ("max_positions", "n_proposals", "n_visibility", "n_visibility_fallback"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise EndoNavError(f"viewpoint {name} {v} must be a whole number >= 1")
        if not (0 < self.min_visible_fraction <= 1):
            raise EndoNavError(f"viewpoint min_visible_fraction {self.min_visible_fraction} must be in (0, 1]")
        if not self.grow_steps_mm or any(not (g >= 0) for g in self.grow_steps_mm):
            raise EndoNavError(f"viewpoint grow_steps_mm {self.grow_steps_mm} must be non-negative mm, at least one")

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
        Score terms (NaN where not applicable; for direction objectives
        ``s_align`` is ``f̂ᵀ`` times the requested direction).
    n_positions, n_candidates : int
        Feasible tip positions and orientation candidates considered.
    region : dict
        The search region actually used (JSON).
    clearance_mm : float
        Smallest SDF along the shaft from the tip to the nostril plane.
    time_s : float
    notes : tuple of str
    n_ray_cast : int
        Candidates whose visibility was ray cast.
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
    n_ray_cast: int = 0

    def to_json(self) -> dict:
        f = lambda v: None if not np.isfinite(v) else float(v)
        return {"pose": self.pose.to_json(), "objective": self.objective, "score": f(self.score),
                "s_align": f(self.s_align), "s_framing": f(self.s_framing),
                "visible_fraction": f(self.visible_fraction), "n_positions": self.n_positions,
                "n_candidates": self.n_candidates, "n_ray_cast": self.n_ray_cast, "region": self.region,
                "clearance_mm": float(self.clearance_mm), "time_s": self.time_s, "notes": list(self.notes)}


# ------------------------------------------------------------ candidate poses
@dataclass(frozen=True)
class Candidates:
    """Candidate scope poses as arrays (no per-candidate objects in the hot loops).

    Attributes
    ----------
    node : ndarray of int, shape (K,)
        Free-space node of each candidate's tip.
    positions_mm, shaft_axes, roll_up : ndarray, shape (K, 3)
    optics_deg : float
    """

    node: np.ndarray
    positions_mm: np.ndarray
    shaft_axes: np.ndarray
    roll_up: np.ndarray
    optics_deg: float

    def __len__(self) -> int:
        return len(self.node)

    @property
    def forward(self) -> np.ndarray:
        """Optical forward directions, shape (K, 3) (as :attr:`ScopePose.forward`)."""
        return optics_forward(self.shaft_axes, self.roll_up, self.optics_deg)

    @property
    def up(self) -> np.ndarray:
        """Image-up directions, shape (K, 3) (as :attr:`ScopePose.up`)."""
        return optics_up(self.shaft_axes, self.roll_up, self.optics_deg)

    @property
    def world_R_cameras(self) -> np.ndarray:
        """Camera rotations (columns x right, y down, z forward), shape (K, 3, 3)."""
        z, y = self.forward, -self.up
        return np.stack([np.cross(y, z), y, z], axis=2)

    def take(self, idx) -> Candidates:
        idx = np.asarray(idx, dtype=int)
        return Candidates(self.node[idx], self.positions_mm[idx], self.shaft_axes[idx], self.roll_up[idx],
                          self.optics_deg)

    def pose(self, i: int) -> ScopePose:
        return ScopePose(self.positions_mm[i].copy(), self.shaft_axes[i].copy(), self.roll_up[i].copy(),
                         self.optics_deg)


def candidates_at(ctx: SideContext, nodes: np.ndarray, n_proposals: int, up: np.ndarray,
                  prev_roll_up: np.ndarray | None = None) -> Candidates:
    """All orientation candidates at the given free-space nodes (rolls enumerated for angled optics).

    Tips on the outer side of the nostril plane are left out: a viewpoint is
    a pose inside the nose, with the shaft passing the nostril opening.

    Parameters
    ----------
    ctx : SideContext
        Side, scope and clearance; its free space numbers the nodes, and it keeps the shafts found.
    nodes : ndarray of int, shape (M,)
    n_proposals : int
        Nostril opening points tested per node.
    up : ndarray, shape (3,)
        The anatomy's up for the image-up roll convention.
    """
    fs, scope = ctx.free_space, ctx.scope
    nodes = np.asarray(nodes, dtype=int)
    nostril = ctx.anatomy.nostrils[ctx.side]
    nodes = nodes[(fs.nodes_mm[nodes] - nostril.center_mm) @ nostril.normal < 0]
    axes = node_shafts(ctx, nodes, n_proposals)
    counts = np.array([len(a) for a in axes], dtype=int)
    if not counts.sum():
        e = np.zeros((0, 3))
        return Candidates(np.zeros(0, dtype=int), e, e, e, scope.optics_deg)
    z = np.concatenate([a for a in axes if len(a)])
    n_rolls = 1 if scope.optics_deg == 0 else 6
    z, roll_up = roll_candidates(z, n_rolls, prev_roll_up, up)
    node = np.repeat(nodes, counts * n_rolls)
    return Candidates(node, fs.nodes_mm[node], z, roll_up, scope.optics_deg)


def _lattice_nodes(fs, region: SearchRegion, step_mm: float) -> np.ndarray:
    """Free-space nodes inside the region, thinned to one per ``step_mm`` cube (node indices)."""
    idx = np.flatnonzero(region.contains(fs.nodes_mm))
    if not len(idx):
        return idx
    cell = np.floor(region.coordinates(fs.nodes_mm[idx]) / step_mm).astype(np.int64)
    _, first = np.unique(cell, axis=0, return_index=True)
    return idx[np.sort(first)]


def _airway_lattice(fs, step_mm: float) -> np.ndarray:
    """All free-space nodes thinned to one per world-aligned ``step_mm`` cube (the whole-airway search).

    Kept on the free space (read-only): it depends on nothing else, and each whole-airway search asks for it.
    """
    key = ("airway_lattice", float(step_mm))
    if key not in fs._cache:
        cell = np.floor(fs.nodes_mm / step_mm).astype(np.int64)
        _, first = np.unique(cell, axis=0, return_index=True)
        nodes = np.sort(first)
        nodes.setflags(write=False)
        fs._cache[key] = nodes
    return fs._cache[key]


def _thin(idx: np.ndarray, n: int) -> np.ndarray:
    if len(idx) <= n:
        return idx
    return idx[np.linspace(0, len(idx) - 1, n).round().astype(int)]


# -------------------------------------------------------- structure objectives
@dataclass
class _Search:
    """Running best of a structure search (mutable bookkeeping inside one call)."""

    best: tuple | None = None  # (S, s_align, s_framing, visible, pose, node)
    near: list = field(default_factory=list)  # (visible, tip position) of the best infeasible casts
    nodes: set = field(default_factory=set)
    n_candidates: int = 0
    n_cast: int = 0
    notes: list = field(default_factory=list)  # how the view was found, for the surgeon
    reachable: object = None  # (ScopePose) -> bool: whether the arm holds a pose; None: not asked
    out_of_reach: int = 0  # better views the arm cannot hold, passed over


SCORE_CHUNK = 1000
"""Candidates scored per batch (bounds the (K, N, 3) temporaries; a batch this size stays in cache)."""


def _occlusion_free_scores(ctx: SideContext, cands: Candidates, R: np.ndarray, target, intrinsics
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``s_align``, ``s_framing`` and ``in_view`` of :func:`score_candidates` on :data:`RANK_SAMPLES` target samples.

    The framing and in-view terms of a tip position's candidates depend on those candidates' poses
    and the samples only, so they are kept per free-space node (on the anatomy, per side context,
    target samples and camera), keyed by a digest of the node's candidate positions and rotations,
    and reused for the same candidates bit for bit: a search asks about the same nodes again when it
    grows its region, climbs near misses, refines the winner or is repeated at a lower visibility
    threshold. Each candidate row is scored on its own (the batch it is scored in changes at most
    the last bit of its facing test's 3-term dot products, which decides only a sample lying exactly
    on the tangent plane through the tip).
    """
    coarse = target.thinned(RANK_SAMPLES)
    forward = R[:, :, 2]  # in the batches of 4000 it was always computed in (a matrix-vector product's rounding)
    s_align = np.concatenate([forward[i:i + 4000] @ (-target.facing) for i in range(0, len(cands), 4000)])
    store = _score_store(ctx, coarse, intrinsics)
    node = cands.node
    starts = np.flatnonzero(np.concatenate([[True], node[1:] != node[:-1]]))
    ends = np.append(starts[1:], len(node))
    s_framing, in_view = np.empty(len(cands)), np.empty(len(cands))
    todo, keys = [], []
    for a, b in zip(starts.tolist(), ends.tolist()):
        key = (int(node[a]), b - a, hash((cands.positions_mm[a:b].tobytes(), R[a:b].tobytes())))
        hit = store.get(key)
        if hit is not None:
            s_framing[a:b], in_view[a:b] = hit
        else:
            todo.append((a, b))
            keys.append(key)
    if todo:
        rows = np.concatenate([np.arange(a, b) for a, b in todo])
        for i in range(0, len(rows), SCORE_CHUNK):
            r = rows[i:i + SCORE_CHUNK]
            sc = score_candidates(cands.positions_mm[r], R[r], coarse, intrinsics)
            s_framing[r], in_view[r] = sc.s_framing, sc.in_view
        for (a, b), key in zip(todo, keys):
            store[key] = (s_framing[a:b].copy(), in_view[a:b].copy())
    return s_align, s_framing, in_view


def _visible_fractions(ctx: SideContext, caster, positions_mm: np.ndarray, R: np.ndarray, target, intrinsics
                       ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`visible_fractions` of candidate poses, each pose's answer kept and reused (keyed by its bytes).

    A pose's ray casts and its framing do not depend on the other poses cast with it; the same pose
    is cast again when a search is repeated (a lower visibility threshold, the arm's reach asked) or
    refines around where it has been.
    """
    store = _target_store(ctx, "viewpoint_visibility", target, intrinsics, id(caster))
    keys = [hash((positions_mm[i].tobytes(), R[i].tobytes())) for i in range(len(positions_mm))]
    vis, s_framing = np.empty(len(keys)), np.empty(len(keys))
    miss = []
    for i, k in enumerate(keys):
        hit = store.get(k)
        if hit is None:
            miss.append(i)
        else:
            vis[i], s_framing[i] = hit
    if miss:
        v, f = visible_fractions(caster, positions_mm[miss], R[miss], target, intrinsics)
        vis[miss], s_framing[miss] = v, f
        for i, a, b in zip(miss, v.tolist(), f.tolist()):
            store[keys[i]] = (a, b)
    return vis, s_framing


def _target_store(ctx: SideContext, kind: str, target, *more) -> dict:
    """A dict kept on the anatomy for one side context, set of target samples and ``more`` (the camera...)."""
    key = (kind, ctx.side, round(ctx.scope.radius_mm, 6), round(float(ctx.clearance_mm), 6),
           round(float(ctx.grid_step_mm), 6), float(ctx.scope.optics_deg), target.key, len(target.points_mm),
           hash((target.points_mm.tobytes(), target.normals.tobytes())), *more)
    return ctx.anatomy.derived(key, dict)


def _score_store(ctx: SideContext, coarse, intrinsics) -> dict:
    """``(node, candidates, digest of their poses) → (s_framing, in_view)`` for one target's ranking samples."""
    return _target_store(ctx, "viewpoint_scores", coarse, intrinsics)


def _evaluate(cands: Candidates, target, caster, intrinsics, config: ViewpointConfig, n_cast: int,
              by_view: bool, search: _Search, ctx: SideContext) -> bool:
    """Score candidates, ray cast the most promising, keep the best feasible in ``search``; True if one was."""
    if not len(cands):
        return False
    search.nodes.update(np.unique(cands.node).tolist())
    search.n_candidates += len(cands)
    R = cands.world_R_cameras
    s_align, s_framing, in_view = _occlusion_free_scores(ctx, cands, R, target, intrinsics)
    score = 0.5 * s_align + 0.5 * s_framing
    # Occlusion only removes samples, so in_view (on a subsample: with some slack) bounds the visible fraction.
    ok = np.flatnonzero(in_view >= config.min_visible_fraction - RANK_SLACK)
    if not len(ok):
        return False
    rank = in_view[ok] + 0.25 * score[ok] if by_view else score[ok] + 0.5 * in_view[ok]
    order = ok[np.argsort(-rank)[:n_cast]]
    vis, s_framing = _visible_fractions(ctx, caster, cands.positions_mm[order], R[order], target, intrinsics)
    search.n_cast += len(order)
    top = np.argsort(-vis)[:NEAR_MISSES]
    search.near += [(float(vis[j]), cands.positions_mm[order[j]]) for j in top]
    good = np.flatnonzero(vis >= config.min_visible_fraction)
    pressing = np.zeros(len(order))
    if len(good):
        clearance, safe = shaft_clearance(ctx, cands.positions_mm[order[good]], cands.shaft_axes[order[good]])
        pressing[good] = contact_estimate_mm(ctx.anatomy, ctx.scope.radius_mm, clearance)
        good = good[safe]
    if not len(good):
        return False
    # Views are ranked by score less a contact penalty: among views nearly as good, one that does not press.
    s_view = 0.5 * s_align[order] + 0.5 * s_framing
    s = s_view - CONTACT_PENALTY_PER_MM * pressing
    if search.reachable is not None:
        # Only a view better than the best so far can change the choice: ask the arm about those, best first.
        good = good[np.argsort(-s[good])]
        better = good[s[good] > search.best[0]] if search.best is not None else good
        for j in better[:MAX_REACH_ASKED]:
            if search.reachable(cands.pose(int(order[j]))):
                break
            search.out_of_reach += 1
        else:
            return search.best is not None
        good = np.array([j])
    j = int(good[np.argmax(s[good])])
    i = int(order[j])
    if search.best is None or s[j] > search.best[0]:
        search.best = (float(s[j]), float(s_align[i]), float(s_framing[j]), float(vis[j]), cands.pose(i),
                       int(cands.node[i]), float(s_view[j]), float(pressing[j]))
    return True


@dataclass(frozen=True)
class _ViewScorer:
    """What the candidates of one structure search are scored against (fixed for the call).

    Attributes
    ----------
    ctx : SideContext
        Approach side, scope and clearance ``d_min``.
    free_space : FreeSpace
        ``ctx``'s navigation graph; its nodes are the candidate tip positions.
    up : ndarray, shape (3,)
        Image up for the roll convention (the cavity's roof).
    caster : RayCaster
    target : TargetSurface
        Surface samples of the structure, those facing the approach side.
    intrinsics : CameraIntrinsics
    config : ViewpointConfig
    """

    ctx: SideContext
    free_space: object
    up: np.ndarray
    caster: object
    target: object
    intrinsics: CameraIntrinsics
    config: ViewpointConfig

    def evaluate(self, nodes: np.ndarray, n_proposals: int, n_cast: int, by_view: bool, search: _Search) -> bool:
        """Score the candidates at free-space ``nodes`` (M,) into ``search``; True if any is feasible."""
        cands = candidates_at(self.ctx, nodes, n_proposals, self.up)
        return _evaluate(cands, self.target, self.caster, self.intrinsics, self.config, n_cast, by_view, search,
                         self.ctx)

    def evaluate_near(self, centre_mm: np.ndarray, search: _Search) -> bool:
        """Every node within ``refine_radius_mm`` of ``centre_mm`` (3,), with twice the shaft proposals."""
        cfg = self.config
        idx = np.asarray(self.free_space.kdtree.query_ball_point(centre_mm, cfg.refine_radius_mm), dtype=int)
        return self.evaluate(idx, 2 * cfg.n_proposals, cfg.n_visibility, False, search)


def _search_grown_region(scorer: _ViewScorer, base: SearchRegion, search: _Search) -> tuple[SearchRegion, np.ndarray]:
    """Stages 1–4: the lattice of ``B``, grown by ``grow_steps_mm`` until it holds a feasible view.

    Returns
    -------
    region : SearchRegion
        The region last searched.
    seen : ndarray of int, shape (M,)
        Free-space nodes already evaluated (a grown region re-scores only its new positions).
    """
    cfg = scorer.config
    region = base
    seen = np.zeros(0, dtype=int)
    for grow in cfg.grow_steps_mm:
        region = base.grown(grow) if grow else base
        nodes = _thin(_lattice_nodes(scorer.free_space, region, cfg.position_step_mm), cfg.max_positions)
        nodes = np.setdiff1d(nodes, seen)
        seen = np.union1d(seen, nodes)
        if scorer.evaluate(nodes, cfg.n_proposals, cfg.n_visibility, False, search):
            if grow:
                search.notes.append(f"search region grown by {grow:g} mm to find a feasible view")
            break
    return region, seen


def _search_whole_airway(scorer: _ViewScorer, cavity, seen: np.ndarray, search: _Search) -> SearchRegion:
    """Stage 5: the coarse lattice of the whole reachable airway, ranked by how much of the target is in view.

    Returns
    -------
    SearchRegion
        The unbounded region around the cavity that was searched.
    """
    cfg = scorer.config
    region = SearchRegion(scorer.ctx.side, cavity.center_mm, cavity.axes, np.full(3, -np.inf), np.full(3, np.inf),
                          {"EN": "any", "LS": "any", "RF": "any"})
    nodes = np.setdiff1d(_airway_lattice(scorer.free_space, cfg.fallback_step_mm), seen)
    if scorer.evaluate(nodes, cfg.n_proposals, cfg.n_visibility_fallback, True, search):
        search.notes.append("no good view in the predicted region; searched the whole airway")
    return region


def _search_reachable(scorer: _ViewScorer, base: SearchRegion, seen: np.ndarray, search: _Search) -> None:
    """Stage 5, the last resort: the reachable tips of the largest grown region, whatever their share.

    The lattices of stages 1–5 keep the first node of each cube, and ``B``'s at most ``max_positions`` of
    them, whether a straight shaft through the nostril reaches it or not. Where the free space is mostly
    reachable that costs nothing; in a narrow nose the reachable tips are a thin tube (along the floor
    passage), a few percent of the free space, and those lattices can miss it altogether, so that a view a
    larger scope finds is missed by a smaller one. Here each ``position_step_mm`` cube of the grown ``B`` is
    represented by its node of greatest clearance (the likeliest to have a shaft), the ones a shaft
    reaches are kept, and those not yet scored are evenly thinned to ``max_positions`` and scored.
    """
    cfg = scorer.config
    ctx, fs = scorer.ctx, scorer.free_space
    region = base.grown(max(cfg.grow_steps_mm))
    nostril = ctx.anatomy.nostrils[ctx.side]
    idx = np.flatnonzero(region.contains(fs.nodes_mm) & ((fs.nodes_mm - nostril.center_mm) @ nostril.normal < 0))
    if not len(idx):
        return
    clearance = ctx.anatomy.sdf[tuple(fs.nodes_ijk[idx].T)]
    order = np.argsort(-clearance, kind="stable")
    cell = np.floor(region.coordinates(fs.nodes_mm[idx[order]]) / cfg.position_step_mm).astype(np.int64)
    _, first = np.unique(cell, axis=0, return_index=True)
    reps = np.setdiff1d(idx[order[first]], seen)
    reached = reps[[len(a) > 0 for a in node_shafts(ctx, reps, cfg.n_proposals)]]
    if scorer.evaluate(_thin(reached, cfg.max_positions), cfg.n_proposals, cfg.n_visibility, False, search):
        search.notes.append("found among the reachable tips of the grown search region")


def _near_miss_centres(search: _Search, done: list, cfg: ViewpointConfig) -> list:
    """Tip positions (3,) of the best infeasible views, at most :data:`NEAR_MISSES`, spread apart, not yet done."""
    centres = []
    for v, p in sorted(search.near, key=lambda t: -t[0]):
        if v < cfg.min_visible_fraction - NEAR_MISS_SLACK or len(centres) == NEAR_MISSES:
            break
        if all(np.linalg.norm(p - c) > 0.5 * cfg.refine_radius_mm for c in centres + done):
            centres.append(p)
    return centres


def _climb_near_misses(scorer: _ViewScorer, search: _Search) -> None:
    """Nothing reached the threshold on the coarse lattice: search densely around the near misses.

    Up to :data:`NEAR_MISS_ROUNDS` rounds, each around the best views of the previous one.
    """
    done: list = []
    for _ in range(NEAR_MISS_ROUNDS):
        centres = _near_miss_centres(search, done, scorer.config)
        if not centres:
            break
        for c in centres:
            scorer.evaluate_near(c, search)
        done += centres
        if search.best is not None:
            search.notes.append("found by a dense search around the best views of the coarse search")
            break


def _not_visible(structure: str, side: Side, d_min: float, cfg: ViewpointConfig, search: _Search) -> NotVisibleError:
    """The error for a target no feasible pose sees well, naming the best fraction found."""
    return NotVisibleError(
        f"the {structure.replace('_', ' ')} ({side}) cannot be seen well from any feasible pose: no "
        f"pose through the {side} nostril with {d_min:.2f} mm clearance sees "
        f"{100 * cfg.min_visible_fraction:.0f}% of it (best found: "
        f"{100 * max([v for v, _ in search.near], default=0.0):.1f}%"
        + (f"; {search.out_of_reach} views that do are out of the arm's reach)" if search.out_of_reach else ")"))


def _certified_viewpoint(ctx: SideContext, objective, search: _Search, region: SearchRegion,
                         watch: Stopwatch) -> Viewpoint:
    """Stage 7: the winner, re-certified (clearance along the shaft, nostril passage), as a :class:`Viewpoint`."""
    _, s_align, s_framing, vis, pose, _, s, pressing = search.best
    if pressing > 0.05:
        search.notes.append(f"this view may press the mucosa by about {pressing:.1f} mm (within the safety "
                            "model): no contact-free view scored as well")
    phi = certify_pose(ctx, pose)
    return Viewpoint(pose, objective.to_json(), s, s_align, s_framing, vis, len(search.nodes),
                     search.n_candidates, region.to_json(), phi, watch.elapsed(), tuple(search.notes),
                     search.n_cast)


def structure_viewpoint(anatomy, scene, objective, scope: Endoscope, config: ViewpointConfig,
                        intrinsics: CameraIntrinsics, reachable=None) -> Viewpoint:
    """Best feasible pose for a structure objective (see module docstring).

    ``reachable`` (``ScopePose -> bool``), when given, is asked about the views in
    score order: the best view the arm holds is taken, and the notes say how many
    better ones it could not.

    Raises
    ------
    NotVisibleError
        No feasible pose sees ``min_visible_fraction`` of the target.
    """
    watch = Stopwatch()
    side = objective.side
    node = scene.structure(objective.structure, side)
    cavity = scene.cavity(side)
    target = target_surface(anatomy, structure_key(objective.structure, side), node.facing_vector, side=side)
    ctx = side_context(anatomy, side, scope, config.clearance_mm(scope))
    fs = ctx.free_space
    up = cavity.direction("roof")  # image up toward the roof of this cavity
    scorer = _ViewScorer(ctx, fs, up, caster_for(anatomy), target, intrinsics, config)
    search = _Search(reachable=reachable)
    base = search_region(objective.region.to_json(), cavity)
    region, seen = _search_grown_region(scorer, base, search)
    if search.best is None:  # the predicted region holds no good view
        region = _search_whole_airway(scorer, cavity, seen, search)
    if search.best is None and config.refine_radius_mm > 0:
        _climb_near_misses(scorer, search)
    if search.best is None:  # the lattices may have missed a thin tube of reachable tips
        _search_reachable(scorer, base, seen, search)
        if search.best is None and config.refine_radius_mm > 0:
            _climb_near_misses(scorer, search)
    if search.best is None:
        raise _not_visible(node.structure, side, ctx.clearance_mm, config, search)
    if config.refine_radius_mm > 0:
        # Stage 6: every node near the winner, with a denser fan of shafts through the nostril.
        scorer.evaluate_near(search.best[4].position_mm, search)
    if search.out_of_reach:
        search.notes.append(f"{search.out_of_reach} better view{'s' if search.out_of_reach > 1 else ''} "
                            "out of the arm's reach passed over: the best view the arm holds is taken")
    return _certified_viewpoint(ctx, objective, search, region, watch)


def prepare_viewpoints(anatomy, side: Side, scope: Endoscope | None = None,
                       config: ViewpointConfig | None = None) -> float:
    """The per-head, per-side precomputation: free space (and its lists for A*), the shafts of the whole-airway lattice.

    Everything it builds is cached on the anatomy, so it is paid once per head
    (like the free-space graph); viewpoint generation works without it, only
    the first whole-airway search is then slower.

    Returns
    -------
    float
        Seconds it took.
    """
    watch = Stopwatch()
    scope = scope or Endoscope()
    config = config or ViewpointConfig()
    ctx = side_context(anatomy, side, scope, config.clearance_mm(scope))
    fs = ctx.free_space
    node_shafts(ctx, _airway_lattice(fs, config.fallback_step_mm), config.n_proposals)
    fs.adjacency_lists  # the graph as the lists A* reads, and whether its costs are symmetric: once per side
    if fs.edge_cost is not None:
        fs.cost_graph_is_symmetric
    caster_for(anatomy)
    return watch.elapsed()


# -------------------------------------------------------- direction objectives
def home_pose(anatomy, side: Side, scope: Endoscope, config: ViewpointConfig) -> ScopePose:
    """The pose just inside the nostril on its axis, where a pass starts."""
    return entry_axis(side_context(anatomy, side, scope, config.clearance_mm(scope))).inside


def pose_at(anatomy, scene, side: Side, p_tip_mm, scope: Endoscope | None = None,
            config: ViewpointConfig | None = None, prev_roll_up=None) -> ScopePose:
    """A feasible pose with the tip at (the free-space node nearest) ``p_tip_mm``.

    The shaft is the proposal closest to the middle of the fan of feasible
    shafts there (the most central passage through the nostril).

    Raises
    ------
    EndoNavError
        When the point is not in the reachable airway or no shaft reaches it.
    """
    scope = scope or Endoscope()
    config = config or ViewpointConfig()
    ctx = side_context(anatomy, side, scope, config.clearance_mm(scope))
    fs = ctx.free_space
    n = project_to_graph(anatomy, fs, np.asarray(p_tip_mm, dtype=float), what="tip position")
    near = np.asarray(fs.kdtree.query_ball_point(fs.nodes_mm[n], 4.0), dtype=int)
    near = near[np.argsort(np.linalg.norm(fs.nodes_mm[near] - fs.nodes_mm[n], axis=1))]
    cands = candidates_at(ctx, near[:40], config.n_proposals, scene.cavity(side).direction("roof"), prev_roll_up)
    if not len(cands):
        p = np.asarray(p_tip_mm, dtype=float)
        raise EndoNavError(f"no straight shaft through the {side} nostril reaches ({p[0]:.1f}, {p[1]:.1f}, "
                           f"{p[2]:.1f}) mm with {fs.clearance_mm:.2f} mm clearance; expected a reachable tip")
    first = cands.take(np.flatnonzero(cands.node == cands.node[0]))
    mean = first.shaft_axes.mean(0)
    return first.pose(int(np.argmax(first.shaft_axes @ mean)))


def _first_reachable(cands, cost: np.ndarray, reachable, notes: list) -> int:
    """Index of the lowest-``cost`` candidate the arm holds (``reachable`` None: the lowest), or -1."""
    order = np.argsort(cost)
    order = order[np.isfinite(cost[order])]
    if reachable is None or not len(order):
        return int(order[0]) if len(order) else -1
    for n, i in enumerate(order[:4 * MAX_REACH_ASKED]):
        if reachable(cands.pose(int(i))):
            if n:
                notes.append(f"{n} better pose{'s' if n > 1 else ''} out of the arm's reach passed over")
            return int(i)
    return -1


def direction_viewpoint(anatomy, scene, objective, scope: Endoscope, config: ViewpointConfig,
                        current: ScopePose | None, reachable=None) -> Viewpoint:
    """Pose for a directional objective relative to the current pose (see module docstring).

    ``reachable`` (``ScopePose -> bool``), when given: the best pose the arm holds.
    """
    watch = Stopwatch()
    side = objective.side
    if side is None:
        raise EndoNavError("a direction command needs a side; pass --side left or right")
    cavity = scene.cavity(side)
    d_min = config.clearance_mm(scope)
    ctx = side_context(anatomy, side, scope, d_min)
    fs = ctx.free_space
    current = current or home_pose(anatomy, side, scope, config)
    up = cavity.direction("roof")
    want = cavity.direction(objective.direction)
    p0 = current.position_mm
    mag = objective.magnitude
    f0 = current.forward
    notes = []
    dist = np.linalg.norm(fs.nodes_mm - p0, axis=1)
    if objective.direction in ("entry", "nasopharynx"):
        move = MOVE_MM[mag]
        goal = p0 + move * want
        # Nodes around the goal depth, not behind the start: the tip must travel the requested way.
        depth_all = (fs.nodes_mm - p0) @ want
        d_goal = np.linalg.norm(fs.nodes_mm - goal, axis=1)
        idx = np.flatnonzero((depth_all > 0.3 * move) & (d_goal < 0.6 * move + 4.0))
        idx = _thin(idx[np.argsort(d_goal[idx])], 4 * config.max_positions)[: config.max_positions]
        cands = candidates_at(ctx, idx, config.n_proposals, up, current.roll_up)
        if not len(cands):
            raise EndoNavError(f"the tip cannot move {mag} toward the {objective.direction} from "
                               f"({p0[0]:.1f}, {p0[1]:.1f}, {p0[2]:.1f}) mm with {d_min:.2f} mm clearance")
        fwd, pos = cands.forward, cands.positions_mm
        depth = (pos - p0) @ want
        off = np.linalg.norm((pos - p0) - depth[:, None] * want, axis=1)
        # Reach the new depth along EN, stay on the line, keep looking the same way.
        cost = np.abs(depth - move) + 0.3 * off - 4.0 * (fwd @ f0)
        _, safe = shaft_clearance(ctx, pos, cands.shaft_axes)
        if not safe.any():
            raise EndoNavError(f"the tip cannot move {mag} toward the {objective.direction} from "
                               f"({p0[0]:.1f}, {p0[1]:.1f}, {p0[2]:.1f}) mm with {d_min:.2f} mm clearance")
        i = _first_reachable(cands, np.where(safe, cost, np.inf), reachable, notes)
        if i < 0:
            raise EndoNavError(f"the tip cannot move {mag} toward the {objective.direction} from "
                               f"({p0[0]:.1f}, {p0[1]:.1f}, {p0[2]:.1f}) mm in a pose the arm can hold")
        n_positions = len(np.unique(cands.node))
    else:
        i, cands, n_positions = None, None, 0
        for radius in (1.5, LOOK_RADIUS_MM[mag] / 2, LOOK_RADIUS_MM[mag]):
            idx = np.flatnonzero(dist <= radius)
            idx = _thin(idx[np.argsort(dist[idx])], config.max_positions)
            c = candidates_at(ctx, idx, config.n_proposals, up, current.roll_up)
            if not len(c):
                continue
            gain = c.forward @ want
            _, safe = shaft_clearance(ctx, c.positions_mm, c.shaft_axes)
            if not safe.any():
                continue
            gain = np.where(safe, gain, -np.inf)
            # Point the requested way; barely move the tip to do it.
            j = _first_reachable(c, -(gain - 0.01 * np.linalg.norm(c.positions_mm - p0, axis=1)), reachable, notes)
            if j < 0:
                continue
            i, cands, n_positions = j, c, len(np.unique(c.node))
            if gain[j] - f0 @ want >= MIN_TURN and gain[j] > 0:
                break
        if cands is None:
            raise EndoNavError(f"no feasible pose within {LOOK_RADIUS_MM[mag]:g} mm of ({p0[0]:.1f}, {p0[1]:.1f}, "
                               f"{p0[2]:.1f}) mm to look toward the {objective.direction}")
        if cands.forward[i] @ want <= f0 @ want:
            notes.append(f"the view cannot turn further toward the {objective.direction} from here")
    pose = cands.pose(i)
    phi = certify_pose(ctx, pose)
    nan = float("nan")
    region = {"from_mm": p0.tolist(), "direction": objective.direction, "magnitude": mag,
              "moved_mm": float(np.linalg.norm(pose.position_mm - p0))}
    return Viewpoint(pose, objective.to_json(), nan, float(pose.forward @ want), nan, nan, n_positions,
                     len(cands), region, phi, watch.elapsed(), tuple(notes))


def target_viewpoint(anatomy, scene, objective, scope: Endoscope | None = None, current: ScopePose | None = None,
                     config: ViewpointConfig | None = None, intrinsics: CameraIntrinsics | None = None,
                     reachable=None) -> Viewpoint:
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
        Default the scope's camera (:attr:`Endoscope.intrinsics`, its field of view).
    reachable : callable, optional
        ``ScopePose -> bool``: whether the arm holds a pose (e.g.
        :meth:`endonav.robot.reach.ArmReach.reachable`); the best pose it holds is
        taken and the viewpoint's notes say what was passed over. None: not asked.

    Raises
    ------
    EndoNavError
        When nothing feasible shows the target.
    """
    scope = scope or Endoscope()
    config = config or ViewpointConfig()
    intrinsics = intrinsics or scope.intrinsics
    if objective.kind == "structure":
        return structure_viewpoint(anatomy, scene, objective, scope, config, intrinsics, reachable)
    return direction_viewpoint(anatomy, scene, objective, scope, config, current, reachable)


__all__ = ["Candidates", "Viewpoint", "ViewpointConfig", "candidates_at", "home_pose", "pose_at",
           "prepare_viewpoints", "target_viewpoint"]
