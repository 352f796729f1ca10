"""Target viewpoints on phantom heads, checked with independent code (vp_checks: dense SDF, outline polygon, rays)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from endonav.anatomy.ontology import structure_key
from endonav.command.interpret import interpret
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.scope import Endoscope
from endonav.errors import EndoNavError, NotVisibleError
from endonav.scene.graph import build_scene_graph
from endonav.viewpoint.scoring import target_surface
from endonav.viewpoint.select import (
    MOVE_MM,
    ViewpointConfig,
    candidates_at,
    pose_at,
    prepare_viewpoints,
    target_viewpoint,
)
from tests.conftest import phantom_head
from tests.viewpoint.vp_checks import (
    fresh_wall_caster,
    nostril_margin_mm,
    shaft_min_sdf,
    visible_fraction,
)

SIDED = ["nasal_cavity", "inferior_turbinate", "middle_turbinate", "inferior_meatus", "middle_meatus",
         "eustachian_tube", "choana"]
TARGETS = [(s, side) for side in ("left", "right") for s in SIDED + ["nasopharynx", "septum"]]
SEEDS = [0] + [pytest.param(s, marks=pytest.mark.slow) for s in range(1, 6)]
SCOPE = Endoscope()
CONFIG = ViewpointConfig()
K = CameraIntrinsics.default()

@functools.lru_cache(maxsize=8)
def _head(seed):
    anatomy = phantom_head(seed)
    scene = build_scene_graph(anatomy)
    for side in ("left", "right"):
        prepare_viewpoints(anatomy, side, SCOPE, CONFIG)
    return anatomy, scene, fresh_wall_caster(anatomy)


@functools.lru_cache(maxsize=256)
def _viewpoint(seed, structure, side):
    anatomy, scene, _ = _head(seed)
    words = "nasopharynx" if structure == "nasopharynx" else structure.replace("_", " ")
    (obj,) = interpret(f"inspect the {words}", scene, side=side)
    assert (obj.structure, obj.side) == (structure, side)
    try:
        return target_viewpoint(anatomy, scene, obj, SCOPE, None, CONFIG, K)
    except EndoNavError as exc:
        return exc


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("structure,side", TARGETS)
def test_structure_viewpoint_is_safe_and_sees_the_target(seed, structure, side):
    anatomy, scene, caster = _head(seed)
    vp = _viewpoint(seed, structure, side)
    if isinstance(vp, EndoNavError):
        raise vp
    d_min = SCOPE.radius_mm + CONFIG.margin_mm
    # Clearance: dense SDF samples from the tip back to the nostril-plane crossing.
    assert shaft_min_sdf(anatomy, side, vp.pose) >= d_min - 1e-3
    # The shaft passes the nostril opening, at least the scope radius inside its outline.
    assert nostril_margin_mm(anatomy, side, vp.pose) >= SCOPE.radius_mm - 0.05
    # Visibility by a fresh ray cast over the wall mesh with an own projection.
    target = target_surface(anatomy, structure_key(structure, side), scene.structure(structure, side).facing_vector,
                            side=side)
    seen = visible_fraction(caster, target.points_mm, target.normals, vp.pose, K)
    assert seen >= CONFIG.min_visible_fraction
    assert seen == pytest.approx(vp.visible_fraction, abs=0.02)
    # The reported score is the paper's: ½ f̂ᵀ(−g) + ½ S_framing.
    assert vp.s_align == pytest.approx(vp.pose.forward @ -scene.structure(structure, side).facing_vector, abs=1e-6)
    assert vp.score == pytest.approx(0.5 * vp.s_align + 0.5 * vp.s_framing, abs=1e-9)
    assert 0 < vp.s_framing <= 1 and vp.n_candidates >= vp.n_positions > 0


def test_shared_septum_is_viewed_on_the_approach_side_face():
    anatomy, scene, _ = _head(0)
    both = target_surface(anatomy, "septum", np.zeros(3))
    for side, sign in (("left", -1), ("right", 1)):  # RAS: patient right is +x
        face = target_surface(anatomy, "septum", np.zeros(3), side=side)
        assert 0.3 * len(both.points_mm) < len(face.points_mm) < 0.7 * len(both.points_mm)
        assert np.mean(sign * face.normals[:, 0] > 0.3) > 0.75  # the rest: floor and roof edges


def test_viewpoint_json_round_trip():
    import json

    vp = _viewpoint(0, "choana", "left")
    d = json.loads(json.dumps(vp.to_json()))
    assert set(d["pose"]) >= {"position_mm", "forward", "up", "shaft_axis"}
    assert d["visible_fraction"] == pytest.approx(vp.visible_fraction)
    assert d["objective"]["structure"] == "choana"


# ------------------------------------------------------------------ directions
def _mid_cavity_pose(anatomy, scene, side):
    """A feasible pose with the tip at the free-space node nearest the cavity centre that a shaft reaches."""
    from endonav.access.context import side_context

    ctx = side_context(anatomy, side, SCOPE, CONFIG.clearance_mm(SCOPE))
    fs = ctx.free_space
    order = np.argsort(np.linalg.norm(fs.nodes_mm - scene.cavity(side).center_mm, axis=1))
    for n in order[:400]:
        if len(candidates_at(ctx, [n], CONFIG.n_proposals, scene.cavity(side).direction("roof"))):
            return pose_at(anatomy, scene, side, fs.nodes_mm[n], SCOPE, CONFIG)
    raise AssertionError("no reachable tip near the cavity centre")


LOOKS = [("look up", "roof"), ("look down", "floor"), ("look lateral", "lateral"),
         ("look toward the septum", "septal")]


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("words,direction", LOOKS)
def test_look_commands_turn_the_view_the_requested_way(side, words, direction):
    anatomy, scene, _ = _head(0)
    start = _mid_cavity_pose(anatomy, scene, side)
    (obj,) = interpret(words, scene, side=side)
    assert obj.direction == direction
    vp = target_viewpoint(anatomy, scene, obj, SCOPE, start, CONFIG, K)
    want = scene.cavity(side).direction(direction)
    assert vp.pose.forward @ want > 0
    assert vp.pose.forward @ want > start.forward @ want + 0.02  # it turned toward it
    assert shaft_min_sdf(anatomy, side, vp.pose) >= CONFIG.clearance_mm(SCOPE) - 1e-3
    assert nostril_margin_mm(anatomy, side, vp.pose) >= SCOPE.radius_mm - 0.05


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("words,direction,sign", [("advance", "nasopharynx", 1), ("withdraw", "entry", 1)])
def test_advance_and_withdraw_move_the_tip_along_en(side, words, direction, sign):
    anatomy, scene, _ = _head(0)
    start = _mid_cavity_pose(anatomy, scene, side)
    (obj,) = interpret(words, scene, side=side)
    assert obj.direction == direction
    vp = target_viewpoint(anatomy, scene, obj, SCOPE, start, CONFIG, K)
    en = scene.cavity(side).direction(direction)
    moved = (vp.pose.position_mm - start.position_mm) @ en
    assert moved > 0.4 * MOVE_MM[obj.magnitude]
    assert vp.pose.forward @ en > 0 if direction == "nasopharynx" else True
    assert shaft_min_sdf(anatomy, side, vp.pose) >= CONFIG.clearance_mm(SCOPE) - 1e-3
    assert nostril_margin_mm(anatomy, side, vp.pose) >= SCOPE.radius_mm - 0.05


def test_thirty_degree_scope_looks_up_with_roll():
    anatomy, scene, _ = _head(0)
    scope30 = Endoscope(optics_deg=30)
    start = pose_at(anatomy, scene, "left", _mid_cavity_pose(anatomy, scene, "left").position_mm, scope30, CONFIG)
    (obj,) = interpret("look up", scene, side="left")
    vp = target_viewpoint(anatomy, scene, obj, scope30, start, CONFIG, K)
    roof = scene.cavity("left").direction("roof")
    # Rolling a 30° scope turns its view off the shaft: here toward the roof.
    assert vp.pose.optics_deg == 30 and vp.pose.forward @ roof > vp.pose.shaft_axis @ roof
    assert shaft_min_sdf(anatomy, "left", vp.pose) >= CONFIG.clearance_mm(scope30) - 1e-3


# ---------------------------------------------------------------------- errors
def test_unseeable_target_is_a_clear_error_not_a_pose():
    anatomy, scene, _ = _head(0)
    (obj,) = interpret("inspect the middle turbinate", scene, side="left")
    with pytest.raises(NotVisibleError, match="cannot be seen well from any feasible pose"):
        target_viewpoint(anatomy, scene, obj, SCOPE, None, ViewpointConfig(min_visible_fraction=0.99), K)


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
    anatomy, scene, _ = _head(0)
    (obj,) = interpret("inspect the choana", scene, side="left")
    with pytest.raises(EndoNavError):
        target_viewpoint(anatomy, scene, obj, SCOPE, None, ViewpointConfig(margin_mm=12.0), K)


def test_pose_at_a_point_in_tissue_is_a_clear_error():
    anatomy, scene, _ = _head(0)
    lo, _ = anatomy.bounds_mm()
    with pytest.raises(EndoNavError, match="clearance|reachable"):
        pose_at(anatomy, scene, "left", lo + 1.0, SCOPE, CONFIG)
