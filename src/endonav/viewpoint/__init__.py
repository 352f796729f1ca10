"""Viewpoint stage: turn a validated objective into one reachable endoscope pose that shows it.

Paper, "Target Viewpoint Optimization" and "Nostril-Constrained Orientation Generation". Where the
scope can be (free space, nostril shafts, shaft clearance) comes from the :mod:`endonav.access` kernel.

* :mod:`endonav.viewpoint.region` — the tip search region ``B`` (objective buckets × cavity semi-axes);
* :mod:`endonav.viewpoint.scoring` — target surface samples, ``S = ½ S_align + ½ S_framing``, batched
  occlusion-aware visibility;
* :mod:`endonav.viewpoint.select` — :func:`~endonav.viewpoint.select.target_viewpoint` (structure and
  direction objectives), :func:`~endonav.viewpoint.select.prepare_viewpoints` (per-head precomputation),
  :func:`~endonav.viewpoint.select.pose_at`;
* :mod:`endonav.viewpoint.commands` — ``endonav viewpoint "COMMAND" --head HEAD --side left --json``.
"""

from endonav._exports import lazy_exports

__all__ = [
    "SearchRegion", "Viewpoint", "ViewpointConfig", "home_pose", "pose_at", "prepare_viewpoints",
    "search_region", "target_surface", "target_viewpoint",
]

__getattr__, __dir__ = lazy_exports(__name__, globals(), {
    "endonav.viewpoint.select": ("Viewpoint", "ViewpointConfig", "home_pose", "pose_at", "prepare_viewpoints",
                                 "target_viewpoint"),
    "endonav.viewpoint.region": ("SearchRegion", "search_region"),
    "endonav.viewpoint.scoring": ("target_surface",),
})
