"""Viewpoint stage: from a validated objective to one reachable endoscope pose.

Modules
-------
region
    The bounded tip search region ``B`` from the objective's region buckets,
    scaled by the cavity's semi-axes.
orientations
    Nostril-pivot orientation proposals: at a tip position, the straight
    shafts through the nostril opening (shrunk by the scope radius) that the
    backward view sees and that keep SDF clearance along their whole length
    inside the anatomy; roll by continuity or the image-up convention, several
    rolls for angled optics. Shared with the planner, which calls it per
    waypoint (:func:`~endonav.viewpoint.orientations.shaft_proposals_batch`).
scoring
    ``S = ½ S_align + ½ S_framing`` and the visibility of the target.
select
    Structure and direction viewpoints (:func:`~endonav.viewpoint.select.target_viewpoint`).
"""
