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

from endonav.camera.rays import caster_for
from endonav.evaluation.coverage import CoverageMap


def feasible_poses(anatomy, side: str, scope, step_mm: float = 3.0, n_proposals: int = 12, margin_mm: float = 0.5,
                   max_per_position: int = 6):
    """Feasible scope poses on a lattice of the reachable free space.

    Returns
    -------
    list of ScopePose
    """
    from endonav.planning.freespace import free_space
    from endonav.viewpoint.orientations import poses_from_shafts, shaft_proposals_batch

    d_min = scope.radius_mm + margin_mm
    fs = free_space(anatomy, side, d_min)
    cell = np.floor(fs.nodes_mm / step_mm).astype(np.int64)
    _, first = np.unique(cell, axis=0, return_index=True)
    positions = fs.nodes_mm[np.sort(first)]
    poses = []
    for props in shaft_proposals_batch(anatomy, side, positions, scope, d_min, n_proposals):
        if not len(props):
            continue
        # Keep a spread of shaft directions: evenly thinned proposals.
        keep = np.linspace(0, len(props) - 1, min(max_per_position, len(props))).round().astype(int)
        sub = type(props)(props.p_tip_mm, props.shaft_axes[keep], props.crossing_mm[keep],
                          props.clearance_mm[keep], props.source, props.n_tested)
        poses += poses_from_shafts(sub, scope)
    return poses


def visibility_upper_bound(anatomy, side: str, samples, scope, intrinsics, step_mm: float = 3.0,
                           n_proposals: int = 12, max_per_position: int = 6) -> CoverageMap:
    """Coverage map of the union of every feasible pose's view (see module docstring)."""
    poses = feasible_poses(anatomy, side, scope, step_mm, n_proposals, max_per_position=max_per_position)
    cov = CoverageMap(samples)
    from endonav.endoscope.scope import world_T_cameras

    cov.add_views(caster_for(anatomy), world_T_cameras(poses), intrinsics)
    return cov
