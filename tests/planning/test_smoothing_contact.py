"""Shortcut smoothing on a tissue view keeps the contact-free corridor A* chose (the two-corridor nose)."""

from __future__ import annotations

import numpy as np
import pytest

from endonav.access.freespace import free_space, segment_clearance
from endonav.access.tissue import tissue_view
from endonav.anatomy.contact import DEFAULT_SAFETY
from endonav.planning.astar import plan_tip_path
from endonav.planning.smoothing import PRESSING_TOLERANCE_MM2, pressing_integral, resample, shortcut_indices
from tests.access.test_contact_cost import CORRIDOR_Y, D_MIN, GOAL, R, START, WIDE_X, two_corridor_nose


@pytest.fixture(scope="module")
def view():
    return tissue_view(two_corridor_nose(True), DEFAULT_SAFETY)


def _pressing(view, pts):
    return float(pressing_integral(view, pts[:-1], pts[1:], D_MIN).sum())


def test_the_straight_shortcut_is_navigable_but_presses(view):
    """What the pressing check is for: the straight segment through the narrow corridor keeps the
    planner's clearance on the tissue view, yet the tip presses the mucosa all along it."""
    assert segment_clearance(view, START[None], GOAL[None])[0] >= D_MIN
    pressed = pressing_integral(view, START[None], GOAL[None], D_MIN)[0]
    head = view.tissue_of[0]
    ys = np.linspace(CORRIDOR_Y[0] + 1, CORRIDOR_Y[1] - 1, 50)
    depth = np.clip(R - head.sdf_at(np.stack([np.zeros_like(ys), ys, np.zeros_like(ys)], 1)), 0, None)
    assert pressed >= depth.mean() * (len(ys) - 1) * (ys[1] - ys[0]) - 0.5  # independent estimate, 18 mm of it
    assert pressed > 5.0


def test_smoothing_keeps_the_contact_free_corridor(view):
    fs = free_space(view, "left", D_MIN, 1.0, radius_mm=R)
    path = plan_tip_path(view, fs, START, GOAL)
    keep = shortcut_indices(view, path.points_mm, D_MIN)
    smooth = path.points_mm[keep]
    assert len(keep) < len(path.points_mm)  # it did shorten the path
    # every point of the smoothed path between the chambers is still in the wide corridor
    along = resample(smooth, 0.5)
    mid = (along[:, 1] < CORRIDOR_Y[1] - 1) & (along[:, 1] > CORRIDOR_Y[0] + 1)
    assert mid.sum() > 20 and np.all(along[mid, 0] > WIDE_X - 2.0)
    assert _pressing(view, smooth) <= _pressing(view, path.points_mm) + PRESSING_TOLERANCE_MM2 * (len(keep) - 1)
    assert segment_clearance(view, smooth[:-1], smooth[1:]).min() >= D_MIN


def test_off_a_tissue_view_there_is_no_pressing_to_judge():
    head = two_corridor_nose(True)
    assert pressing_integral(head, START[None], GOAL[None], D_MIN) is None
