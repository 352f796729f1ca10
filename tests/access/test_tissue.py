"""The tissue view the planner works on: its contact estimate is the real indentation, whatever the view's slack."""

from __future__ import annotations

import numpy as np
from tests.conftest import phantom_head

from endonav.access.tissue import DEFAULT_SLACK_MM, contact_estimate_mm, planning_limits, tissue_view
from endonav.anatomy.contact import DEFAULT_SAFETY, hard_distance_at

RADIUS_MM = 2.0


def _mucosa_points(head, n=400):
    """Points in the left cavity where a shaft of RADIUS_MM indents the mucosa 0.1–0.9 mm and the mucosa, not the
    hard layer, bounds the allowance (so the estimate is exact there, not from the safe side)."""
    m = head.mask("nasal_cavity", "left")
    P = head.voxel_to_world(np.argwhere(m))
    phi = head.sdf_at(P)
    keep = (phi > RADIUS_MM - DEFAULT_SAFETY.max_indentation_mm + 0.1) & (phi < RADIUS_MM - 0.1)
    P, phi = P[keep], phi[keep]
    mucosa_bound = phi + DEFAULT_SAFETY.max_indentation_mm < hard_distance_at(head, P) - \
        DEFAULT_SAFETY.hard_clearance_mm - 0.3
    P, phi = P[mucosa_bound], phi[mucosa_bound]
    pick = np.random.default_rng(0).choice(len(P), size=min(n, len(P)), replace=False)
    return P[pick], phi[pick]


def test_the_contact_estimate_is_the_real_indentation_on_a_view_with_any_slack():
    # A robust plan works on a view with more slack (the default plus its margin): the field is lower by the
    # margin, and the estimate read from it must still be the indentation the real wall would take.
    head = phantom_head(0)
    P, phi = _mucosa_points(head)
    assert len(P) >= 100
    real = RADIUS_MM - phi  # how far the shaft's surface reaches into the mucosa, on the real head
    for slack in (DEFAULT_SLACK_MM, DEFAULT_SLACK_MM + 1.0):
        view = tissue_view(head, DEFAULT_SAFETY, slack_mm=slack)
        estimate = contact_estimate_mm(view, RADIUS_MM, view.sdf_at(P))
        assert np.abs(estimate - real).max() < 0.05, slack  # the two fields interpolate a little differently
        assert planning_limits(view).hard_clearance_mm == DEFAULT_SAFETY.hard_clearance_mm + slack
    assert not contact_estimate_mm(head, RADIUS_MM, head.sdf_at(P)).any()  # no safety model: no contact allowed
