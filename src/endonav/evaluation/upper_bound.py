"""The visibility upper bound: what any feasible endoscope pose could see.

Dense tip positions through the approach side's reachable free space (a
lattice of the free-space graph's nodes, every ``step_mm``), each with its
nostril-pivot orientation proposals (shafts through the nostril with
clearance along their whole length), are observed against the surface
samples; the union is the most any examination through that nostril could
cover. Reporting an examination's coverage against it separates "the
examination missed it" from "no rigid scope through this nostril can see it".
"""

from __future__ import annotations

import numpy as np

from endonav.anatomy.ontology import Side
from endonav.camera.rays import caster_for
from endonav.evaluation.coverage import CoverageMap


def _shaft_lattice(anatomy, side: Side, scope, step_mm: float, n_proposals: int, d_min: float,
                   inside_nose_mm: float | None):
    """Cache key, lattice tip positions of the reachable free space and their shaft proposals (held by the anatomy).

    The shafts through the nostril at a tip do not depend on the caller, so
    the lattice is built once per head, side and setting and then filtered.
    """
    from endonav.access.context import side_context
    from endonav.access.freespace import free_space
    from endonav.access.shafts import shaft_proposals_batch

    key = ("shaft_lattice", side, scope.radius_mm, scope.working_length_mm, round(d_min, 6), float(step_mm),
           int(n_proposals), inside_nose_mm)

    def build():
        nodes = free_space(anatomy, side, d_min).nodes_mm
        if inside_nose_mm is not None:
            nostril = anatomy.nostrils[side]
            nodes = nodes[(nodes - nostril.center_mm) @ nostril.normal < -inside_nose_mm]
        if not len(nodes):
            return np.zeros((0, 3)), []
        _, first = np.unique(np.floor(nodes / step_mm).astype(np.int64), axis=0, return_index=True)
        positions = nodes[np.sort(first)]
        return positions, shaft_proposals_batch(side_context(anatomy, side, scope, d_min), positions, n_proposals)

    # held by the anatomy; the key is also how the poses made from these shafts are found again
    return key, *anatomy.derived(key, build)


def feasible_poses(anatomy, side: Side, scope, step_mm: float = 3.0, n_proposals: int = 12, margin_mm: float = 0.5,
                   max_per_position: int | None = 6, around_mm=None, radius_mm: float | None = None,
                   max_positions: int | None = None, inside_nose_mm: float | None = None, up=None):
    """Feasible scope poses on a lattice of the reachable free space.

    Parameters
    ----------
    step_mm : float
        Lattice spacing: one tip position per ``step_mm`` cube of free-space nodes.
    n_proposals : int
        Nostril opening points tested per position.
    max_per_position : int, optional
        Keep at most this many shafts per position, evenly spread (None: all).
    around_mm, radius_mm : optional
        Only positions within ``radius_mm`` of the point ``around_mm``.
    max_positions : int, optional
        Evenly thin the positions to at most this many.
    inside_nose_mm : float, optional
        Only tips at least this far inside the nostril plane.
    up : array_like, shape (3,), optional
        The anatomy's up for the image-up roll convention.

    Returns
    -------
    list of ScopePose
    """
    from endonav.access.shafts import poses_from_shafts

    d_min = scope.radius_mm + margin_mm
    key, positions, shafts = _shaft_lattice(anatomy, side, scope, step_mm, n_proposals, d_min, inside_nose_mm)
    pick = np.arange(len(positions))
    if around_mm is not None:
        pick = pick[np.linalg.norm(positions - np.asarray(around_mm), axis=1) <= radius_mm]
    if max_positions is not None and len(pick) > max_positions:
        pick = pick[np.linspace(0, len(pick) - 1, max_positions).round().astype(int)]
    kw = {} if up is None else {"up": up}
    # The poses of a lattice tip depend only on its shafts, the optics and the roll convention: made once.
    made = anatomy.derived(("lattice_poses", key, scope.optics_deg, max_per_position,
                            None if up is None else tuple(np.round(up, 9))), dict)
    poses = []
    for i in pick:
        if i not in made:
            props = shafts[i]
            if max_per_position is not None and len(props) > max_per_position:
                # Keep a spread of shaft directions: evenly thinned proposals.
                keep = np.linspace(0, len(props) - 1, max_per_position).round().astype(int)
                props = type(props)(props.p_tip_mm, props.shaft_axes[keep], props.crossing_mm[keep],
                                    props.clearance_mm[keep], props.source, props.n_tested)
            made[i] = poses_from_shafts(props, scope, **kw) if len(props) else []
        poses += made[i]
    return poses


def visibility_upper_bound(anatomy, side: Side, samples, scope, intrinsics, step_mm: float = 3.0,
                           n_proposals: int = 12, max_per_position: int = 6) -> CoverageMap:
    """Coverage map of the union of every feasible pose's view (see module docstring)."""
    poses = feasible_poses(anatomy, side, scope, step_mm, n_proposals, max_per_position=max_per_position)
    cov = CoverageMap(samples)
    from endonav.endoscope.scope import world_T_cameras

    cov.add_views(caster_for(anatomy), world_T_cameras(poses), intrinsics)
    return cov
