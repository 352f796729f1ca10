"""Acceptance on the phantom heads: a pass to every target structure on both sides, checked independently."""

import numpy as np
import pytest
from tests.conftest import phantom_head

from endonav.anatomy.ontology import SIDES, STRUCTURES, structure_key
from endonav.endoscope.scope import Endoscope
from endonav.planning.pass_plan import plan_pass
from endonav.planning.targets import standin_goal

from .checks import assert_trajectory_safe

SCOPE = Endoscope(diameter_mm=4.0)
D_MIN = 2.5
SEEDS = [0] + [pytest.param(s, marks=pytest.mark.slow) for s in range(1, 6)]


def _targets(anatomy, side):
    keys = [structure_key(s, side if info.sided else None) for s, info in STRUCTURES.items() if info.target]
    return [k for k in keys if k in anatomy.keys()]


@pytest.mark.parametrize("seed", SEEDS)
def test_pass_to_every_target_structure_keeps_clearance_and_the_nostril(seed):
    anatomy = phantom_head(seed)
    for side in SIDES:
        keys = _targets(anatomy, side)
        assert len(keys) >= 8
        goals = [standin_goal(anatomy, side, k, SCOPE, D_MIN) for k in keys]
        pp = plan_pass(anatomy, side, goals, SCOPE, names=keys)
        t = pp.trajectory
        assert pp.safety.ok, pp.safety.failures
        # Independent checks: dense SDF along every tip motion and every shaft, crossings in the outline.
        assert_trajectory_safe(anatomy, side, t.poses, SCOPE.radius_mm, D_MIN)
        # Each objective is reached exactly, in order, and smoothing never lengthened a leg.
        for i, g in zip(pp.viewpoint_indices(), goals):
            assert np.allclose(t[i].position_mm, g.position_mm) and np.allclose(t[i].shaft_axis, g.shaft_axis)
        for leg in pp.legs:
            assert leg.smoothed_length_mm <= leg.raw_length_mm + 1e-9
        # Enters and leaves outside the face on the nostril axis.
        nos = anatomy.nostrils[side]
        for k in (0, -1):
            assert (t[k].position_mm - nos.center_mm) @ nos.normal > 0
            assert np.allclose(t[k].shaft_axis, -nos.normal)
