"""The dense view search: the deep views of the back of the nose that the viewpoint stage's lattice misses.

The demo head's left side with the 4 mm 0° scope: the viewpoint stage's lattice finds views of about a
third of the choana; the dense search finds the deep views the upper bound counts, the pass reaches them
along their own shafts, and covers far more of the choana and the nasopharynx.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from endonav.endoscope.catalogue import scope_from_spec
from endonav.exam.protocol import ExamPass, Protocol
from endonav.exam.run import ExamConfig, Examination

SCOPE = scope_from_spec("4.0/0")
PASS = ExamPass("posterior", ("go to the choana", "inspect the nasopharynx"))


def _run(head, out, dense: bool):
    # with the dense views, the bound too: they come from one search (ExamConfig.view_search)
    config = ExamConfig(upper_bound=dense, save_frames=0, extra_views=2, dense_views=dense)
    return Examination(head, "demo", out, ("left",), Protocol("posterior", (PASS,)), scope=SCOPE, config=config,
                       warn=lambda m: None).run()


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return tmp_path_factory.mktemp("dense")


@pytest.fixture(scope="module")
def runs(demo_head, base):
    return {dense: _run(demo_head, base / str(dense), dense) for dense in (False, True)}


def test_the_dense_search_finds_better_views_of_the_back_of_the_nose(runs):
    (plain,), (dense,) = runs[False]["sides"]["left"]["passes"], runs[True]["sides"]["left"]["passes"]
    assert plain["status"] == dense["status"] == "done"
    assert not any("dense view search" in n for vp in plain["viewpoints"] for n in vp["notes"])
    # The dense search's views are at least as good, and the deep views it adds to the inspection (what
    # no lattice view near the first one shows) complete much more of the back of the nose: on the demo
    # head 38 → 65 % of the choana and of the nasopharynx.
    for a, b in zip(plain["viewpoints"], dense["viewpoints"]):
        assert b["visible_fraction"] >= a["visible_fraction"] - 1e-9
    cov_plain, cov_dense = (runs[d]["sides"]["left"]["coverage"] for d in (False, True))
    assert cov_dense["choana"] > cov_plain["choana"] + 10, (cov_plain, cov_dense)
    assert cov_dense["nasopharynx"] > cov_plain["nasopharynx"] + 10, (cov_plain, cov_dense)


def test_with_it_the_pass_reaches_the_deep_views_safely(runs):
    (record,) = runs[True]["sides"]["left"]["passes"]
    assert record["status"] == "done", record.get("reason")
    assert not record.get("skipped_commands")
    assert record["safety"]["ok"] and record["safety"]["min_hard_clearance_mm"] >= 0.5
    assert record["safety"]["max_indentation_mm"] <= 1.0
    assert all(vp["visible_fraction"] >= 0.05 for vp in record["viewpoints"])
    coverage = runs[True]["sides"]["left"]["coverage"]
    assert coverage["nasopharynx"] > 50 and coverage["choana"] > 50


def test_the_deep_views_were_reached_along_their_shafts(runs, base):
    plan = json.loads((base / "True" / "left" / "pass_1" / "plan.json").read_text())["plan"]
    stretches = [leg["shaft_lines"] for leg in plan["legs"] if "shaft_lines" in leg]
    assert stretches and max(s["in_mm"] for s in stretches) > 30  # in along a view's own shaft
    assert max(s["out_mm"] for s in stretches) > 30  # and out again along a shaft
    assert plan["safety"]["ok"]


def test_dense_candidates_lie_inside_the_nose():
    """With a robust margin the field narrows until the bound's search finds views from the exterior slab
    (phantom 0's inferior turbinate, seen from 8 mm outside the nostril); those are not candidates."""
    from endonav.access.tissue import DEFAULT_SLACK_MM, tissue_view
    from endonav.anatomy.contact import DEFAULT_SAFETY
    from endonav.endoscope.calibration import CameraIntrinsics
    from endonav.evaluation.upper_bound import upper_bound_search
    from endonav.evaluation.samples import SurfaceSamples
    from endonav.exam.inspection import DENSE_SEARCH, INSIDE_NOSE_MM, dense_candidates
    from endonav.scene.graph import build_scene_graph
    from endonav.viewpoint.scoring import target_surface
    from tests.conftest import phantom_head

    head = phantom_head(0)
    view = tissue_view(head, DEFAULT_SAFETY, slack_mm=DEFAULT_SLACK_MM + 0.84)
    facing = build_scene_graph(head).structure("inferior_turbinate", "left").facing_vector
    target = target_surface(view, "inferior_turbinate_left", facing)
    K = CameraIntrinsics.default()
    nostril = head.nostrils["left"]
    depth = lambda p: -float((p.position_mm - nostril.center_mm) @ nostril.normal)  # noqa: E731
    # what the bound's search itself counts includes tips outside the nose ...
    found = upper_bound_search(view, "left", SurfaceSamples(target.points_mm, target.normals,
                               np.zeros(len(target.points_mm), dtype=int), (target.key,), 0.0), SCOPE, K,
                               **DENSE_SEARCH)
    witnesses = [found.witness_pose(int(i)) for i in np.flatnonzero(found.coverage.observed)]
    assert any(depth(p) < 0 for p in witnesses)
    # ... the candidates do not
    cands = dense_candidates(view, "left", target, SCOPE, K)
    assert cands and all(depth(p) > INSIDE_NOSE_MM for p in cands)


def test_a_lattice_viewpoints_extra_views_come_from_the_dense_poses_too(demo_head, tmp_path):
    """The 30° scope's view of the left Eustachian tube is the lattice's (it sees over 30 %), yet what it
    misses is seen from deep poses only the dense search has: the extra views take them."""
    from endonav.camera.rays import caster_for
    from endonav.endoscope.calibration import CameraIntrinsics
    from endonav.evaluation.visibility import observe_samples
    from endonav.exam.inspection import dense_candidates, extra_views
    from endonav.viewpoint.scoring import target_surface

    scope = scope_from_spec("4.0/30")
    exam = Examination(demo_head, "demo", tmp_path, ("left",), None, scope,
                       ExamConfig(upper_bound=False, save_frames=0, extra_views=8, view_search="light"),
                       warn=lambda m: None)
    objectives, viewpoints, _, _ = exam.plan_pass("left", ExamPass("tube", ("inspect the Eustachian tube",)))
    vp = viewpoints[0]
    assert vp.region.get("kind") != "dense view search"  # the lattice's own viewpoint
    node = exam.scene.structure("eustachian_tube", "left")
    target = target_surface(demo_head, "eustachian_tube_left", node.facing_vector)
    caster, K = caster_for(demo_head), CameraIntrinsics.default()

    def seen(views):
        out = np.zeros(len(target.points_mm), dtype=bool)
        for p in views:
            out |= observe_samples(caster, target.points_mm, target.normals, p.world_T_camera, K).observed
        return out.mean()

    dense = dense_candidates(exam.plan_anatomy, "left", target, scope, K, exam.view_source)
    chosen = exam.extra_views("left", objectives[0], vp.pose)
    lattice_only = extra_views(exam.plan_anatomy, "left", target, vp.pose, scope, caster, K, n_extra=8,
                               up=-exam.scene.cavity("left").axis("RF"))
    assert any(any(p is d for d in dense) for p in chosen)
    assert seen([vp.pose] + chosen) > seen([vp.pose] + lattice_only) + 0.3  # measured: 84 % against 33 %


def test_what_the_bound_sees_and_the_pass_missed_has_a_candidate_view(runs, base, demo_head):
    """The dense views are the witness poses of the bound's own search: every sample the bound counts and
    the examination did not see is seen from one of the poses the examination could have taken."""
    from endonav.anatomy.ontology import structure_key
    from endonav.camera.rays import caster_for
    from endonav.endoscope.calibration import CameraIntrinsics
    from endonav.endoscope.scope import world_T_cameras
    from endonav.evaluation.coverage import CoverageMap
    from endonav.exam.inspection import dense_candidates
    from endonav.exam.run import side_samples
    from endonav.viewpoint.scoring import target_surface

    exam = Examination(demo_head, "demo", base / "again", ("left",), Protocol("posterior", (PASS,)), scope=SCOPE,
                       config=ExamConfig(upper_bound=True, save_frames=0, extra_views=2), warn=lambda m: None)
    bound, seen = (np.load(base / "True" / "left" / f"{f}.npz")["observed"] for f in ("upper_bound", "coverage"))
    samples = side_samples(demo_head, "left")
    K = CameraIntrinsics.default()
    checked = 0
    for name in ("choana", "nasopharynx"):
        key = structure_key(name, "left") if name == "choana" else name
        target = target_surface(demo_head, key, exam.scene.structure(name, "left").facing_vector)
        cands = dense_candidates(exam.plan_anatomy, "left", target, SCOPE, K, exam.view_source)
        idx = samples.of(key)
        missed = idx[bound[idx] & ~seen[idx]]
        assert len(cands) > 20 and len(missed) > 0, (name, len(cands), len(missed))
        union = CoverageMap(samples.subset(np.isin(np.arange(len(samples)), missed)))
        union.add_views(caster_for(demo_head), world_T_cameras(cands), K)
        assert union.observed.mean() > 0.97, (name, union.observed.mean())
        checked += len(missed)
    assert checked > 20


def _exam_with_the_bound(demo_head, base, config=None):
    """An examination of the demo's left side on the plan anatomy whose bound search ``runs`` registered."""
    return Examination(demo_head, "demo", base / "asked", ("left",), Protocol("posterior", (PASS,)), scope=SCOPE,
                       config=config or ExamConfig(upper_bound=True, save_frames=0, extra_views=2),
                       warn=lambda m: None)


def _objective(exam, command):
    from endonav.command.interpret import interpret

    (objective,) = interpret(command, exam.scene, side="left")
    return objective


def test_a_structure_whose_bound_is_under_the_needed_share_is_refused_without_a_search(runs, base, demo_head,
                                                                                          monkeypatch):
    """The left middle meatus with the 4 mm scope: its visibility upper bound (the share of its samples any pose
    of the bound's search sees, read here from the examination's saved bound) is under 3 %, so no pose can see
    the 5 % a viewpoint needs. The examination says so with that figure instead of running the viewpoint stage's
    search twice to find out; that search, run here, finds nothing either."""
    from endonav.errors import NotVisibleError
    from endonav.exam import run as exam_run
    from endonav.exam.run import side_samples
    from endonav.viewpoint import select

    import dataclasses

    exam = _exam_with_the_bound(demo_head, base)
    objective = _objective(exam, "inspect the middle meatus")
    bound = np.load(base / "True" / "left" / "upper_bound.npz")["observed"]
    share = bound[side_samples(demo_head, "left").of("middle_meatus_left")].mean()
    assert share < exam.config.min_visible_fraction - exam_run.BOUND_SLACK, share
    asked = []
    real = select.target_viewpoint
    monkeypatch.setattr(select, "target_viewpoint", lambda *a, **k: asked.append(a) or real(*a, **k))
    no_partial = dataclasses.replace(exam.config, partial_visible_fraction=0.0)  # (a partial view: below)
    with pytest.raises(NotVisibleError, match="cannot be seen well from any feasible pose") as refused:
        exam_run.examination_viewpoint(exam.plan_anatomy, exam.scene, objective, SCOPE, None, no_partial,
                                       exam.intrinsics)
    assert not asked
    said = float(_re_search(r"upper bound through the left nostril is ([0-9.]+)%", str(refused.value)))
    assert abs(said - 100 * share) < 0.06, (said, share)
    with pytest.raises(NotVisibleError):
        real(exam.plan_anatomy, exam.scene, objective, SCOPE, None,
             select.ViewpointConfig(min_visible_fraction=exam.config.min_visible_fraction), exam.intrinsics)


def _re_search(pattern, text):
    import re

    found = re.search(pattern, text)
    assert found, text
    return found.group(1)


def test_a_dense_view_that_sees_the_preferred_share_is_taken_without_the_lower_search(runs, base, demo_head,
                                                                                       monkeypatch):
    """Where the viewpoint stage finds no view of the preferred share and a witness pose of the bound's search
    sees that much, the dense view is taken without the stage's second search at the lower threshold. The
    nasopharynx from the left with the 4 mm scope, the preferred share set just under what its best dense view
    sees, 57 % (the stage, asked for that share here, finds none)."""
    import dataclasses

    from endonav.errors import NotVisibleError
    from endonav.exam import run as exam_run
    from endonav.viewpoint import select

    exam = _exam_with_the_bound(demo_head, base)
    objective = _objective(exam, "inspect the nasopharynx")
    dense = exam_run._dense_viewpoint(exam.plan_anatomy, exam.scene, objective, SCOPE, exam.config, exam.intrinsics,
                                      None)
    config = dataclasses.replace(exam.config, preferred_visible_fraction=dense.visible_fraction - 1e-3)
    assert config.preferred_visible_fraction > exam.config.preferred_visible_fraction
    with pytest.raises(NotVisibleError):
        select.target_viewpoint(exam.plan_anatomy, exam.scene, objective, SCOPE, None,
                                select.ViewpointConfig(min_visible_fraction=config.preferred_visible_fraction),
                                exam.intrinsics)
    asked = []
    real = select.target_viewpoint
    monkeypatch.setattr(select, "target_viewpoint", lambda *a, **k: asked.append(a[5].min_visible_fraction)
                        or real(*a, **k))
    vp = exam_run.examination_viewpoint(exam.plan_anatomy, exam.scene, objective, SCOPE, None, config,
                                        exam.intrinsics)
    assert vp.region.get("kind") == "dense view search"
    assert vp.visible_fraction == pytest.approx(dense.visible_fraction)
    assert asked == [config.preferred_visible_fraction]  # the stage's search at the preferred share only


def test_next_best_views_are_chosen_on_what_the_bound_sees(runs, base, demo_head):
    """The left inferior turbinate with the 4 mm scope: about a fifth of it can be seen from any feasible
    pose (its bound). Its next-best views are chosen on the samples the bound's search sees, so a view that
    adds 1 % of what can be seen is taken though it adds a fifth of a percent of the whole. Chosen on all of
    the structure's samples, as before, the views stop where each adds under 1 % of the whole, and together
    see less of it (measured: 8 views against 3, 18.6 % of the turbinate against 16.0 %, its bound 19.6 %)."""
    from endonav.camera.rays import caster_for
    from endonav.evaluation.visibility import observe_samples
    from endonav.exam import run as exam_run
    from endonav.exam.inspection import dense_candidates, extra_views
    from endonav.exam.run import side_samples
    from endonav.viewpoint.scoring import TargetSurface, target_surface

    exam = _exam_with_the_bound(demo_head, base, ExamConfig(upper_bound=True, save_frames=0, extra_views=8))
    key, objective = "inferior_turbinate_left", _objective(exam, "inspect the inferior turbinate")
    samples = side_samples(demo_head, "left")
    idx = samples.of(key)
    saved = np.load(base / "True" / "left" / "upper_bound.npz")["observed"]  # the search's, with the pass's own
    covered = np.load(base / "True" / "left" / "coverage.npz")["observed"]
    target = target_surface(demo_head, key, exam.scene.structure("inferior_turbinate", "left").facing_vector)
    chosen_on = exam._coverage_target("left", target)
    rows = {tuple(p) for p in chosen_on.points_mm.tolist()}
    on = idx[[tuple(p) in rows for p in samples.points_mm[idx].tolist()]]
    assert len(on) == len(chosen_on.points_mm) and 0.1 < len(on) / len(idx) < 0.5, (len(on), len(idx))
    assert saved[on].all()  # every sample chosen on is in the bound
    assert covered[idx[saved[idx] & ~np.isin(idx, on)]].all()  # the rest of the bound: what the pass itself saw

    first = exam_run.examination_viewpoint(exam.plan_anatomy, exam.scene, objective, SCOPE, None, exam.config,
                                           exam.intrinsics).pose
    caster, K = caster_for(demo_head), exam.intrinsics
    now = exam.extra_views("left", objective, first)
    whole = TargetSurface(key, samples.points_mm[idx], samples.normals[idx], target.facing)
    before = extra_views(exam.plan_anatomy, "left", whole, first, SCOPE, caster, K, n_extra=8, min_gain=0.01,
                         up=-exam.scene.cavity("left").axis("RF"),
                         more=dense_candidates(exam.plan_anatomy, "left", target, SCOPE, K, exam.view_source))

    def seen(views):
        out = np.zeros(len(idx), dtype=bool)
        for p in [first, *views]:
            out |= observe_samples(caster, whole.points_mm, whole.normals, p.world_T_camera, K).observed
        return out.mean()

    assert len(now) > len(before), (len(now), len(before))
    assert seen(now) > seen(before) + 0.01, (seen(now), seen(before))


def _eustachian_tube_just_out_of_view(demo_head, base, partial: float):
    """(examination, objective, best dense view, config) for the left Eustachian tube with the 4 mm scope, the
    needed share set just over what its best dense view sees; the partial floor ``partial`` (0: none) or, when
    negative, that much under the best view."""
    import dataclasses

    from endonav.exam import run as exam_run

    exam = _exam_with_the_bound(demo_head, base)
    objective = _objective(exam, "inspect the Eustachian tube")
    dense = exam_run._dense_viewpoint(exam.plan_anatomy, exam.scene, objective, SCOPE, exam.config, exam.intrinsics,
                                      None)
    need = dense.visible_fraction + 0.01
    config = dataclasses.replace(exam.config, min_visible_fraction=need, preferred_visible_fraction=need + 0.05,
                                 partial_visible_fraction=partial if partial >= 0 else dense.visible_fraction + partial)
    return exam, objective, dense, config


def test_a_refusal_names_what_the_dense_search_and_the_bound_see(runs, base, demo_head):
    """Where neither the viewpoint stage nor the dense view search finds a pose that sees the needed share,
    the refusal says what the dense search's best pose and the bound's poses together see, not only the
    stage's best (which reads 0 % where its lattice misses the slits the views come from). The left
    Eustachian tube with the 4 mm scope, the needed share set just over what its best dense view sees."""
    from endonav.errors import NotVisibleError
    from endonav.exam import run as exam_run
    from endonav.exam.run import side_samples

    exam, objective, dense, config = _eustachian_tube_just_out_of_view(demo_head, base, partial=0.0)
    with pytest.raises(NotVisibleError) as refused:
        exam_run.examination_viewpoint(exam.plan_anatomy, exam.scene, objective, SCOPE, None, config,
                                       exam.intrinsics)
    message = str(refused.value)
    assert "\n" not in message and "cannot be seen well from any feasible pose" in message, message
    best = float(_re_search(r"dense view search finds no pose that sees \d+% of eustachian tube left \(best ([0-9.]+)%",
                            message))
    assert best == pytest.approx(100 * dense.visible_fraction, abs=0.06)
    together = float(_re_search(r"bound's search together sees ([0-9.]+)%", message))
    saved = np.load(base / "True" / "left" / "upper_bound.npz")["observed"]  # the search's, with the pass's own
    assert best < together <= 100 * saved[side_samples(demo_head, "left").of("eustachian_tube_left")].mean() + 0.06


def test_a_structure_no_pose_sees_enough_of_is_inspected_from_the_best_pose_said_so(runs, base, demo_head):
    """A partial view: the left Eustachian tube with the 4 mm scope, the needed share set just over what its
    best dense view sees. Where the examination would leave the command out it takes that view (what any
    feasible pose shows most of), and its first note says it is partial, what it sees and what the bound's
    poses together see. Under the partial floor it is refused as before."""
    import dataclasses

    from endonav.errors import NotVisibleError
    from endonav.exam import run as exam_run
    from endonav.evaluation.report import PARTIAL_VIEW

    exam, objective, dense, config = _eustachian_tube_just_out_of_view(demo_head, base, partial=-0.01)
    need = config.min_visible_fraction
    vp = exam_run.examination_viewpoint(exam.plan_anatomy, exam.scene, objective, SCOPE, None, config,
                                        exam.intrinsics)
    assert vp.visible_fraction == pytest.approx(dense.visible_fraction)
    assert np.allclose(vp.pose.position_mm, dense.pose.position_mm) and np.allclose(vp.pose.shaft_axis, dense.pose.shaft_axis)
    note = vp.notes[0]
    assert note.startswith(PARTIAL_VIEW) and "\n" not in note, note
    assert f"this one sees {100 * dense.visible_fraction:.1f}% of its surface" in note, note
    assert f"no feasible pose sees {100 * need:.0f}% of the eustachian tube (left)" in note, note
    assert "bound's search together sees" in note, note
    above = dataclasses.replace(config, partial_visible_fraction=dense.visible_fraction + 0.005)
    with pytest.raises(NotVisibleError, match="cannot be seen well from any feasible pose"):
        exam_run.examination_viewpoint(exam.plan_anatomy, exam.scene, objective, SCOPE, None, above,
                                       exam.intrinsics)
