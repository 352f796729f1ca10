"""Target viewpoints on phantom heads, checked with independent code (vp_checks: dense SDF, outline polygon, rays,
and the independent safety check on the real head under the safety model).

Viewpoints are planned on the planner's tissue view of each head (``planning_head``: a scope may indent mucosa
a little and keeps clear of bone); the checks measure the real head behind it (``view.tissue_of[0]``).
"""

from __future__ import annotations

import functools
import re

import numpy as np
import pytest

from endonav.anatomy.ontology import structure_key
from endonav.command.interpret import interpret
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.catalogue import scope_from_spec
from endonav.endoscope.scope import Endoscope
from endonav.errors import EndoNavError, NotVisibleError
from endonav.scene.graph import build_scene_graph
from endonav.viewpoint.scoring import target_surface
from endonav.viewpoint.select import (
    MOVE_MM,
    ViewpointConfig,
    pose_at,
    target_viewpoint,
)
from tests.camera.head_points import floor_passage_point
from tests.conftest import planning_head
from tests.viewpoint.vp_checks import (
    fresh_wall_caster,
    nostril_margin_mm,
    shaft_min_sdf,
    tissue_safety,
    visible_fraction,
)

SCOPE = Endoscope()  # 4 mm, 0°
CONFIG = ViewpointConfig()
K = CameraIntrinsics.default()

# What a straight scope through the nostril can show on the realistic phantom (slit passages, decongested;
# under the tissue-aware safety model the deep airway is reached along the floor passage only). The openings
# and spaces the scope looks into must be seen as much as the stage asks by default, 30 % of their facing
# surface. The cavity's walls are seen from the slits beside them, at grazing angles: the 30 % of the roomy
# old phantom is out of reach (best poses found by scoring every shaft of every reachable tip on the demo
# head: the cavity as a whole 25 %, the inferior turbinate 12-15 %), so the walls are required to be seen
# 10 %, and only those that are seen twice that on the demo head (the cavity, the septum) are asked for.
OPENING, WALL = CONFIG.min_visible_fraction, 0.10
#: (structure, scope, required visible fraction) on every head: the 2.7 mm scope passes the floor passage
#: into the nasopharynx on every seed (the 4 mm one does not on all: on some its shaft would press into mucosa
#: or come near bone beyond the safety model's limits on the way).
EVERY_HEAD = [("inferior_meatus", "2.7/0", OPENING), ("eustachian_tube", "2.7/0", OPENING),
              ("nasopharynx", "2.7/0", OPENING)]
#: On the demo head only: the 4 mm scope to the inferior meatus and the nasopharynx, the 2.7 mm onto walls.
DEMO_HEAD = [("inferior_meatus", "4.0/0", OPENING), ("eustachian_tube", "4.0/0", OPENING),
             ("nasopharynx", "4.0/0", OPENING), ("nasal_cavity", "2.7/0", WALL), ("septum", "2.7/0", WALL)]
SIDES = ("left", "right")
CASES = ([(0, s, side, spec, f) for s, spec, f in EVERY_HEAD + DEMO_HEAD for side in SIDES]
         + [pytest.param(seed, s, side, spec, f, marks=pytest.mark.slow)
            for seed in range(1, 6) for s, spec, f in EVERY_HEAD for side in SIDES])


@functools.lru_cache(maxsize=8)
def _head(seed):
    """The head's tissue view (planned on), its scene graph and a fresh ray caster over its wall."""
    view = planning_head(seed)
    return view, build_scene_graph(view), fresh_wall_caster(view)


def _objective(scene, structure, side):
    words = "nasopharynx" if structure == "nasopharynx" else structure.replace("_", " ")
    (obj,) = interpret(f"inspect the {words}", scene, side=side)
    assert (obj.structure, obj.side) == (structure, side)
    return obj


@functools.lru_cache(maxsize=256)
def _viewpoint(seed, structure, side, spec="4.0/0", required=OPENING):
    view, scene, _ = _head(seed)
    try:
        return target_viewpoint(view, scene, _objective(scene, structure, side), scope_from_spec(spec), None,
                                ViewpointConfig(min_visible_fraction=required), K)
    except EndoNavError as exc:
        return exc


def _assert_safe(view, side, pose, scope, margin_mm=CONFIG.margin_mm):
    """The pose keeps the planner's criterion densely and passes the independent check on the real head."""
    assert shaft_min_sdf(view, side, pose) >= scope.radius_mm + margin_mm - 1e-3  # navigable field, every 0.1 mm
    report = tissue_safety(view, side, pose, scope, margin_mm)
    assert report.ok, report.failures
    model = view.tissue_of[1]
    assert report.max_indentation_mm <= model.max_indentation_mm + report.tolerance_mm
    assert report.min_hard_clearance_mm >= model.hard_clearance_mm - report.tolerance_mm
    assert report.peak_force_n <= model.max_force_n
    # The shaft passes the nostril opening, at least the scope radius inside its outline.
    assert nostril_margin_mm(view, side, pose) >= scope.radius_mm - 0.05


@pytest.mark.parametrize("seed,structure,side,spec,required", CASES)
def test_structure_viewpoint_is_safe_and_sees_the_target(seed, structure, side, spec, required):
    view, scene, caster = _head(seed)
    vp = _viewpoint(seed, structure, side, spec, required)
    if isinstance(vp, EndoNavError):
        raise vp
    scope = scope_from_spec(spec)
    assert vp.pose.optics_deg == scope.optics_deg
    _assert_safe(view, side, vp.pose, scope)
    # Visibility by a fresh ray cast over the wall mesh with an own projection.
    target = target_surface(view, structure_key(structure, side), scene.structure(structure, side).facing_vector,
                            side=side)
    seen = visible_fraction(caster, target.points_mm, target.normals, vp.pose, K)
    assert seen >= required
    assert seen == pytest.approx(vp.visible_fraction, abs=0.02)
    # The reported score is the paper's: ½ f̂ᵀ(−g) + ½ S_framing.
    assert vp.s_align == pytest.approx(vp.pose.forward @ -scene.structure(structure, side).facing_vector, abs=1e-6)
    assert vp.score == pytest.approx(0.5 * vp.s_align + 0.5 * vp.s_framing, abs=1e-9)
    assert 0 < vp.s_framing <= 1 and vp.n_candidates >= vp.n_positions > 0


def test_shared_septum_is_viewed_on_the_approach_side_face():
    view, scene, _ = _head(0)
    both = target_surface(view, "septum", np.zeros(3))
    for side, sign in (("left", -1), ("right", 1)):  # RAS: patient right is +x
        face = target_surface(view, "septum", np.zeros(3), side=side)
        assert 0.3 * len(both.points_mm) < len(face.points_mm) < 0.7 * len(both.points_mm)
        assert np.mean(sign * face.normals[:, 0] > 0.3) > 0.75  # the rest: floor and roof edges


def test_viewpoint_json_round_trip():
    import json

    vp = _viewpoint(0, "eustachian_tube", "left", "2.7/0")
    d = json.loads(json.dumps(vp.to_json()))
    assert set(d["pose"]) >= {"position_mm", "forward", "up", "shaft_axis"}
    assert d["visible_fraction"] == pytest.approx(vp.visible_fraction)
    assert d["objective"]["structure"] == "eustachian_tube"


# ------------------------------------------------------------------ directions
def _floor_pose(view, scene, side, scope=SCOPE):
    """A feasible pose with the tip in the floor passage a quarter of the way to the choana (behind the valve).

    Deeper in the passage a straight shaft through the nostril has almost no room to pivot (its view turns by
    a degree or two at mid-depth); here it turns by several degrees every way.
    """
    p = floor_passage_point(view, side, 0.25)
    base = view.tissue_of[0]
    assert base.label_at(p[None])[0] in base.ids(kind="air", side=side)  # the real airway of that side
    pose = pose_at(view, scene, side, p, scope, CONFIG)
    assert np.linalg.norm(pose.position_mm - p) < 2.0
    return pose


LOOKS = [("look up", "roof"), ("look down", "floor"), ("look lateral", "lateral"),
         ("look toward the septum", "septal")]


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("words,direction", LOOKS)
def test_look_commands_turn_the_view_the_requested_way(side, words, direction):
    view, scene, _ = _head(0)
    start = _floor_pose(view, scene, side)
    (obj,) = interpret(words, scene, side=side)
    assert obj.direction == direction
    vp = target_viewpoint(view, scene, obj, SCOPE, start, CONFIG, K)
    want = scene.cavity(side).direction(direction)
    assert vp.pose.forward @ want > 0
    assert vp.pose.forward @ want > start.forward @ want + 0.02  # it turned toward it (more than 1°)
    _assert_safe(view, side, vp.pose, SCOPE)


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("words,direction,sign", [("advance", "nasopharynx", 1), ("withdraw", "entry", 1)])
def test_advance_and_withdraw_move_the_tip_along_en(side, words, direction, sign):
    view, scene, _ = _head(0)
    start = _floor_pose(view, scene, side)
    (obj,) = interpret(words, scene, side=side)
    assert obj.direction == direction
    vp = target_viewpoint(view, scene, obj, SCOPE, start, CONFIG, K)
    en = scene.cavity(side).direction(direction)
    moved = (vp.pose.position_mm - start.position_mm) @ en
    assert moved > 0.4 * MOVE_MM[obj.magnitude]
    assert vp.pose.forward @ en > 0 if direction == "nasopharynx" else True
    _assert_safe(view, side, vp.pose, SCOPE)


def test_thirty_degree_scope_looks_up_with_roll():
    view, scene, _ = _head(0)
    scope30 = Endoscope(optics_deg=30)
    start = pose_at(view, scene, "left", _floor_pose(view, scene, "left").position_mm, scope30, CONFIG)
    (obj,) = interpret("look up", scene, side="left")
    vp = target_viewpoint(view, scene, obj, scope30, start, CONFIG, K)
    roof = scene.cavity("left").direction("roof")
    # Rolling a 30° scope turns its view off the shaft: here toward the roof.
    assert vp.pose.optics_deg == 30 and vp.pose.forward @ roof > vp.pose.shaft_axis @ roof
    _assert_safe(view, "left", vp.pose, scope30)


# ---------------------------------------------------------------------- errors
def test_unseeable_target_is_a_clear_error_not_a_pose():
    view, scene, _ = _head(0)
    (obj,) = interpret("inspect the eustachian tube", scene, side="left")  # seen in part (see CASES), not all
    with pytest.raises(NotVisibleError, match="cannot be seen well from any feasible pose"):
        target_viewpoint(view, scene, obj, SCOPE, None, ViewpointConfig(min_visible_fraction=0.99), K)


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("structure", ["middle_turbinate", "middle_meatus"])
def test_what_a_4mm_scope_cannot_reach_is_a_clear_error(structure, side):
    """The middle turbinate and its meatus lie above the inferior turbinate, beyond slits a 4 mm shaft does not
    enter: the viewpoint stage's search finds no pose that sees 30 % of them, and the error says how little the best
    one saw. (Not that no pose sees them: the bound's search finds poses in slivers along the clearance limit that see
    about 6 % of the middle turbinate, which the examination's dense view search offers as a fallback.)"""
    vp = _viewpoint(0, structure, side)
    assert isinstance(vp, NotVisibleError), vp
    msg = str(vp)
    assert f"the {structure.replace('_', ' ')} ({side}) cannot be seen well from any feasible pose" in msg
    assert "2.50 mm clearance sees 30% of it" in msg
    assert float(re.search(r"best found: ([0-9.]+)%", msg).group(1)) < 5.0


@pytest.mark.parametrize("field,value", [("margin_mm", -0.1), ("margin_mm", float("nan")), ("position_step_mm", 0.0),
                                         ("fallback_step_mm", float("inf")), ("refine_radius_mm", -1.0),
                                         ("n_proposals", 0), ("max_positions", 2.5), ("min_visible_fraction", 0.0),
                                         ("min_visible_fraction", 1.2), ("grow_steps_mm", ()),
                                         ("grow_steps_mm", (0.0, -4.0))])
def test_bad_viewpoint_settings_are_clear_errors(field, value):
    with pytest.raises(EndoNavError, match=f"viewpoint {field}"):
        ViewpointConfig(**{field: value})
    ViewpointConfig(**{field: getattr(CONFIG, field)})  # the default is accepted


def test_clearance_larger_than_the_airway_is_a_clear_error():
    view, scene, _ = _head(0)
    (obj,) = interpret("inspect the eustachian tube", scene, side="left")
    with pytest.raises(EndoNavError):
        target_viewpoint(view, scene, obj, SCOPE, None, ViewpointConfig(margin_mm=12.0), K)


def test_pose_at_a_point_in_tissue_is_a_clear_error():
    view, scene, _ = _head(0)
    lo, _ = view.bounds_mm()
    with pytest.raises(EndoNavError, match="clearance|reachable"):
        pose_at(view, scene, "left", lo + 1.0, SCOPE, CONFIG)
