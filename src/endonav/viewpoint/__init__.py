"""Viewpoint stage: turn a validated objective into one reachable endoscope pose that shows it.

Paper, "Target Viewpoint Optimization" and "Nostril-Constrained Orientation Generation".

* :mod:`endonav.viewpoint.region` — the tip search region ``B`` (objective buckets × cavity semi-axes);
* :mod:`endonav.access.shafts` — nostril-pivot shaft proposals at a tip position (planning stage's);
* :mod:`endonav.viewpoint.scoring` — target surface samples, ``S = ½ S_align + ½ S_framing``, batched
  occlusion-aware visibility;
* :mod:`endonav.viewpoint.select` — :func:`~endonav.viewpoint.select.target_viewpoint` (structure and
  direction objectives), :func:`~endonav.viewpoint.select.prepare_viewpoints` (per-head precomputation),
  :func:`~endonav.viewpoint.select.pose_at`, :func:`~endonav.viewpoint.select.shaft_clearance`;
* :mod:`endonav.viewpoint.commands` — ``endonav viewpoint "COMMAND" --head HEAD --side left --json``.
"""
