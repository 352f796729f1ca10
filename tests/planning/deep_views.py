"""The dense view search's poses of one structure on the demo head's tissue view (the deep views in slits)."""

from __future__ import annotations

from endonav.access.tissue import tissue_view
from endonav.anatomy.contact import DEFAULT_SAFETY
from endonav.anatomy.ontology import structure_key
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.exam.inspection import dense_candidates
from endonav.scene.graph import build_scene_graph
from endonav.viewpoint.scoring import target_surface


def dense_poses(head, structure: str, side: str, scope):
    """``(view, target, poses)``: the head's tissue view, the structure's target surface as seen from ``side``
    and the feasible poses of the dense view search that see it."""
    view = tissue_view(head, DEFAULT_SAFETY)
    node = build_scene_graph(head).structure(structure, side)
    target = target_surface(view, structure_key(structure, side), node.facing_vector, side=side)
    return view, target, dense_candidates(view, side, target, scope, CameraIntrinsics.default())
