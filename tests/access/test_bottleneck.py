"""The narrowest point on the way (access.bottleneck) and the refusals that name it, on tube noses.

The tube noses of ``tests.anatomy.tissue_tube`` (a straight cavity tube of known air radius behind a
3 mm vestibule, 0.25 mm voxels), and one built here the same way with a double-cone narrowing of
known radius at a known depth. Real constructors, no mocks; the refusals come from the planner itself.
"""

from __future__ import annotations

import functools
import re
import time

import numpy as np
import pytest
from scipy import ndimage

from endonav.access.bottleneck import Bottleneck, narrowest_passage
from endonav.access.context import side_context
from endonav.access.entry import entry_axis
from endonav.access.tissue import tissue_view
from endonav.anatomy.contact import DEFAULT_SAFETY
from endonav.anatomy.layers import LAYER_AIR, LAYER_HARD, LAYER_MUCOSA, LAYER_OTHER
from endonav.anatomy.model import Anatomy, LabelEntry, Nostril
from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import EndoNavError
from endonav.planning.planner import plan_to_pose
from endonav.planning.safety import check_trajectory
from tests.anatomy.tissue_tube import (
    IDS,
    KINDS,
    NOSTRIL_Y,
    VESTIBULE_END_Y,
    VESTIBULE_MM,
    VOXEL_MM,
    tube_anatomy,
    voxel_grid,
)

SCOPE = Endoscope(diameter_mm=4.0, optics_deg=0.0)
GOAL_TIP = np.array([0.0, -30.0, 0.0])  # on the tube's axis, deep in it
NECK_Y, NECK_MM, TUBE_MM = -20.0, 0.9, 2.0


@functools.lru_cache(maxsize=2)
def necked_tube(neck_mm: float = NECK_MM, tube_mm: float = TUBE_MM, neck_y: float = NECK_Y) -> Anatomy:
    """As ``tube_anatomy(tube_mm, 1.5)``, but the cavity narrows to ``neck_mm`` at ``y = neck_y`` (slope 1)."""
    lo, hi = np.array([-6.0, -40.0, -6.0]), np.array([6.0, 30.0, 6.0])
    shape, affine, x, y, z = voxel_grid(lo, hi, VOXEL_MM)
    rho = np.hypot(x, z)
    radius = np.minimum(tube_mm, neck_mm + np.abs(y - neck_y))
    labels = np.where(x > 0, IDS[("septum", None)], 0).astype(np.int16)
    vestibule = (y > VESTIBULE_END_Y) & (y < NOSTRIL_Y) & (rho <= VESTIBULE_MM)
    cavity = (y >= -36.0) & (y <= VESTIBULE_END_Y) & (rho <= radius)
    exterior = y > NOSTRIL_Y
    labels[cavity] = IDS[("nasal_cavity", "left")]
    labels[vestibule] = IDS[("nostril", "left")]
    labels[exterior] = IDS[("exterior", "left")]
    layers = np.full(shape, LAYER_HARD, np.uint8)
    layers[(y > VESTIBULE_END_Y) & (rho > VESTIBULE_MM + 1.0)] = LAYER_OTHER
    layers[(y <= VESTIBULE_END_Y) & (y >= -37.5) & (rho <= radius + 1.5)] = LAYER_MUCOSA
    layers[cavity | vestibule | exterior] = LAYER_AIR
    table = tuple(LabelEntry(i, s, side, KINDS[s]) for (s, side), i in IDS.items())
    t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    outline = np.stack([VESTIBULE_MM * np.cos(t), np.full_like(t, NOSTRIL_Y), VESTIBULE_MM * np.sin(t)], axis=1)
    nostrils = {"left": Nostril("left", np.array([0.0, NOSTRIL_Y, 0.0]), np.array([0.0, 1.0, 0.0]), outline)}
    return Anatomy(labels, affine, table, nostrils, {}, {"synthetic": "necked_tube"}, stored_layers=layers)


def _independently_joined(anatomy, side, a_mm, b_mm, t) -> bool:
    """Whether the voxels of the side's air with real SDF ≥ t join the voxels under two points (26-connected)."""
    lab, _ = ndimage.label(anatomy.air_mask(side) & (anatomy.sdf >= t), np.ones((3, 3, 3), bool))
    a, b = (tuple(np.rint(anatomy.world_to_voxel(np.asarray(p, float)[None])[0]).astype(int)) for p in (a_mm, b_mm))
    return lab[a] > 0 and lab[a] == lab[b]


@pytest.mark.parametrize("air_mm", [0.8, 1.5, 2.5])
def test_the_bottleneck_of_a_straight_tube_is_its_radius(air_mm):
    head = tube_anatomy(air_mm, 1.5)
    b = narrowest_passage(head, "left", GOAL_TIP)
    assert isinstance(b, Bottleneck)
    assert b.free_radius_mm == pytest.approx(air_mm, abs=VOXEL_MM)
    assert b.navigable_mm == b.free_radius_mm and not b.tissue  # a plain anatomy: one field
    # the point is on the tube's axis, between the vestibule and the goal, and its voxel holds the value
    p = b.position_mm
    assert np.hypot(p[0], p[2]) <= VOXEL_MM and GOAL_TIP[1] - VOXEL_MM <= p[1] <= VESTIBULE_END_Y
    assert head.sdf_at(p[None])[0] == pytest.approx(b.free_radius_mm, abs=1e-5)
    # maximin, checked with labels of our own: joined at the value, not a hair above it
    nostril_out = head.nostrils["left"].center_mm + [0.0, 10.0, 0.0]
    assert _independently_joined(head, "left", nostril_out, GOAL_TIP, b.free_radius_mm)
    assert not _independently_joined(head, "left", nostril_out, GOAL_TIP, b.free_radius_mm + 1e-4)
    # through the nose (no goal): the same tube
    assert narrowest_passage(head, "left").free_radius_mm == pytest.approx(b.free_radius_mm, abs=1e-6)


def test_a_narrowing_is_found_where_it_is():
    head = necked_tube()
    t0 = time.perf_counter()
    b = narrowest_passage(head, "left", GOAL_TIP)
    dt = time.perf_counter() - t0
    assert b.free_radius_mm == pytest.approx(NECK_MM, abs=VOXEL_MM)
    assert np.linalg.norm(b.position_mm - [0.0, NECK_Y, 0.0]) <= VOXEL_MM * 1.01
    # on the planner's tissue view the limit is the same neck (ψ = SDF + 1 mm there: mucosa is thick)
    view = tissue_view(head, DEFAULT_SAFETY)
    bv = narrowest_passage(view, "left", GOAL_TIP)
    assert bv.tissue and bv.free_radius_mm == b.free_radius_mm
    assert np.linalg.norm(bv.navigable_position_mm - [0.0, NECK_Y, 0.0]) <= VOXEL_MM * 1.01
    assert bv.navigable_mm == pytest.approx(b.free_radius_mm + DEFAULT_SAFETY.max_indentation_mm + 0.4, abs=1e-4)
    assert bv.fitting_diameters_mm() == (2.7, 1.9)  # 1.35 + 0.5 ≤ 2.2 < 2.0 + 0.5
    assert "(0.0, -20.0, 0.0) mm (RAS)" in b.describe()
    assert b.to_json()["free_radius_mm"] == b.free_radius_mm
    print(f"\nnecked tube: bottleneck {b.free_radius_mm:.2f} mm at {np.round(b.position_mm, 2)} in {dt * 1e3:.0f} ms")


def test_a_goal_outside_the_side_airway_has_no_way():
    with pytest.raises(EndoNavError, match="not in the left airway"):
        narrowest_passage(tube_anatomy(1.5, 1.5), "left", [4.0, -20.0, 0.0])  # in the septum


def _plan(view, scope, goal=GOAL_TIP):
    ctx = side_context(view, "left", scope, scope.radius_mm + 0.5)
    start = entry_axis(ctx).inside
    return plan_to_pose(view, "left", start, ScopePose.from_axis(goal, [0.0, -1.0, 0.0]), scope)


def test_a_tube_narrower_than_the_scope_plans_with_contact_inside_the_limits():
    view = tissue_view(tube_anatomy(1.5, 1.5), DEFAULT_SAFETY)  # 3 mm of air for a 4 mm scope
    plan = _plan(view, SCOPE)
    report = check_trajectory(view, "left", plan.trajectory, SCOPE, SCOPE.radius_mm + 0.5)
    assert report.ok, report.failures
    assert report.tissue and 0.3 < report.max_indentation_mm <= DEFAULT_SAFETY.max_indentation_mm
    assert report.min_hard_clearance_mm >= DEFAULT_SAFETY.hard_clearance_mm
    fs = plan.extra["free_space"]
    assert 0 < fs["contact_cost"]["max_indentation_mm"] <= DEFAULT_SAFETY.max_indentation_mm


_POINT = re.compile(r"narrowest point on the way is at \((-?\d+\.\d), (-?\d+\.\d), (-?\d+\.\d)\) mm \(RAS\), "
                    r"where the passage's free radius is (\d+\.\d\d) mm")


@pytest.mark.parametrize("air_mm, mucosa_mm, fits", [
    (0.8, 2.0, "the catalogue's 2.7 mm scope would fit"),
    (0.4, 2.0, "the catalogue's 1.9 mm scope would fit"),
    (0.3, 0.8, "none of the catalogue's scopes (4.0, 2.7, 1.9 mm) would fit"),
])
def test_a_tube_too_narrow_is_refused_naming_the_narrowest_point_and_a_scope_that_fits(air_mm, mucosa_mm, fits):
    head = tube_anatomy(air_mm, mucosa_mm)
    view = tissue_view(head, DEFAULT_SAFETY)
    with pytest.raises(EndoNavError) as exc:
        _plan(view, SCOPE)
    msg = str(exc.value)
    assert fits in msg, msg
    m = _POINT.search(msg)
    assert m, msg
    x, y, z, free = (float(v) for v in m.groups())
    assert np.hypot(x, z) <= VOXEL_MM and -36.0 <= y <= VESTIBULE_END_Y  # on the tube's axis, in the tube
    assert free == pytest.approx(air_mm, abs=VOXEL_MM)
    assert "under the safety model" in msg


@pytest.mark.parametrize("air_mm, diameter_mm", [(0.8, 2.7), (0.4, 1.9)])
def test_the_scope_named_does_plan(air_mm, diameter_mm):
    view = tissue_view(tube_anatomy(air_mm, 2.0), DEFAULT_SAFETY)
    thin = Endoscope(diameter_mm=diameter_mm, optics_deg=0.0)
    plan = _plan(view, thin)
    report = check_trajectory(view, "left", plan.trajectory, thin, thin.radius_mm + 0.5)
    assert report.ok and report.max_indentation_mm <= DEFAULT_SAFETY.max_indentation_mm


def test_a_plain_tube_refusal_names_the_point_too():
    """Without the safety model (the clearance rule sdf ≥ r + 0.5) a 3 mm tube is too narrow for every scope."""
    with pytest.raises(EndoNavError, match=r"narrowest point on the way .* none of the catalogue's scopes"):
        _plan(tube_anatomy(1.0, 1.5), SCOPE)
