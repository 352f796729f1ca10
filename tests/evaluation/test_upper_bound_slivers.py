"""A structure seen only from slivers along the clearance limit is found from its own samples.

On the demo head's right side with the 4 mm 0° scope the middle turbinate is seen only from tips
within 0.02 mm of the clearance limit, 0.44–0.71 mm off the 1 mm lattice, through a few of the
nostril's points; the nearest lattice tip has half of it in its aperture, all occluded. The
search refines around such near misses of a structure it has not found yet, so the bound of the
middle turbinate no longer depends on which other structures are searched with it (searched
alone it was 0 %; with the whole side 7.9 %).
"""

from __future__ import annotations

import numpy as np
import pytest

from endonav.access.clearance import certify_pose
from endonav.access.context import side_context
from endonav.camera.rays import caster_for
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.catalogue import scope_from_spec
from endonav.endoscope.scope import world_T_cameras
from endonav.evaluation.upper_bound import upper_bound_search
from endonav.evaluation.visibility import in_view_batch, unoccluded_in_view
from endonav.exam.run import side_samples
from endonav.scene.graph import build_scene_graph
from endonav.viewpoint.scoring import target_surface

SIDE = "right"
KEY = "middle_turbinate_right"
SCOPE = scope_from_spec("4.0/0")
K = CameraIntrinsics.default()


@pytest.fixture(scope="module")
def alone(demo_head, demo_planning):
    samples = side_samples(demo_head, SIDE)
    samples = samples.subset(samples.structure == samples.keys.index(KEY))
    return upper_bound_search(demo_planning, SIDE, samples, SCOPE, K)  # the examination's settings


def test_the_middle_turbinate_is_found_from_its_own_samples(alone, demo_planning):
    view = demo_planning
    assert alone.by_structure()[KEY] >= 5.0, alone.by_structure()
    poses = [alone.witness_pose(int(i)) for i in np.flatnonzero(alone.coverage.observed)]
    # what one witness pose shows of the structure's whole surface, by the project's own visibility code
    node = build_scene_graph(view).structure("middle_turbinate", SIDE)
    target = target_surface(view, KEY, node.facing_vector)
    T = world_T_cameras(poses)
    in_view, _ = in_view_batch(target.points_mm, target.normals, T, K)
    fraction = unoccluded_in_view(caster_for(view), target.points_mm, T, in_view).mean(axis=1)
    best = poses[int(np.argmax(fraction))]
    assert fraction.max() >= 0.05, fraction.max()
    certify_pose(side_context(view, SIDE, SCOPE, SCOPE.radius_mm + 0.5), best)  # raises when not feasible
    # a sliver: the tip hugs the clearance limit
    assert view.sdf_at(best.position_mm[None])[0] < SCOPE.radius_mm + 0.5 + 0.1
