"""The visibility upper bound's search on real geometry (the synthetic tube nose, planned on its tissue view).

* every pose the bound counts is feasible by the project's independent checks
  (the one-pose safety check, the viewpoint stage's certification) and sees its
  sample by the project's own visibility code;
* the bound is monotone: a nested denser lattice, or refinement on top of a
  search, never lowers it;
* the convergence check (half the step, twice the nostril points) holds on a
  small case, and the examination computes the search at the converged settings.
"""

from __future__ import annotations

import numpy as np
import pytest

from endonav.access.clearance import certify_pose
from endonav.access.context import side_context
from endonav.access.tissue import tissue_view
from endonav.camera.rays import caster_for
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.scope import Endoscope
from endonav.evaluation import upper_bound as ub
from endonav.evaluation.visibility import observe_samples
from endonav.exam.run import ExamConfig, side_samples
from endonav.planning.safety import check_trajectory
from tests.planning.synthetic import tube_nose

SIDE = "left"
MARGIN_MM = 0.5
COARSE = dict(step_mm=3.0, n_proposals=16)  # a small search: seconds on the tube nose


@pytest.fixture(scope="module")
def setup():
    nose = tube_nose()
    view = tissue_view(nose)  # what the examination plans the bound on
    scope = Endoscope(diameter_mm=4.0, optics_deg=0.0)
    samples = side_samples(nose, SIDE, spacing_mm=2.0)
    return view, scope, samples, CameraIntrinsics.default()


@pytest.fixture(scope="module")
def coarse(setup):
    view, scope, samples, K = setup
    return ub.upper_bound_search(view, SIDE, samples, scope, K, **COARSE)


def test_every_counted_pose_is_feasible_and_sees_its_sample(setup, coarse):
    view, scope, samples, K = setup
    seen = np.flatnonzero(coarse.coverage.observed)
    assert 0.2 * len(samples) < len(seen) < len(samples)
    ctx = side_context(view, SIDE, scope, scope.radius_mm + MARGIN_MM)
    caster = caster_for(view)
    for i in seen[np.linspace(0, len(seen) - 1, 30).round().astype(int)]:
        pose = coarse.witness_pose(int(i))
        report = check_trajectory(view, SIDE, [pose], scope, scope.radius_mm + MARGIN_MM)
        assert report.ok, (int(i), report.failures)
        certify_pose(ctx, pose)  # raises on a shaft without clearance or outside the nostril
        obs = observe_samples(caster, samples.points_mm, samples.normals, pose.world_T_camera, K)
        assert obs.observed[i], int(i)
        assert coarse.coverage.weight[i] == pytest.approx(obs.weight[i], rel=1e-6, abs=1e-12)
    assert coarse.witness_pose(int(np.flatnonzero(~coarse.coverage.observed)[0])) is None


def test_denser_settings_never_lower_the_bound(setup, coarse):
    view, scope, samples, K = setup
    sparse = ub.upper_bound_search(view, SIDE, samples, scope, K, 3.0, 16, levels=0, boundary=False)
    nested = ub.upper_bound_search(view, SIDE, samples, scope, K, 1.5, 16, levels=0, boundary=False)
    # the 1.5 mm lattice holds the 3 mm one: every sample the sparse search sees, the denser one sees
    assert not (sparse.coverage.observed & ~nested.coverage.observed).any()
    assert nested.coverage.observed.sum() > sparse.coverage.observed.sum()
    # boundary layers and refinement only add poses
    assert not (sparse.coverage.observed & ~coarse.coverage.observed).any()
    for key, v in sparse.by_structure().items():
        assert nested.by_structure()[key] >= v and coarse.by_structure()[key] >= v
    assert [s["stage"] for s in coarse.stages][:2] == ["lattice", "boundary"]
    assert coarse.stages[-1]["stage"] == "refine"


def test_the_convergence_check_holds_on_a_small_case(setup):
    # 32 nostril points: with 16 the tube's nasal cavity moves 1.26 points at twice the points (the
    # refinement around samples seen from up to 6 tips finds more there at 32), 0.18 with 32 (2026-12-18)
    view, scope, samples, K = setup
    check = ub.bound_convergence(view, SIDE, samples, scope, K, step_mm=3.0, n_proposals=32)
    assert check["default"]["step_mm"] == 3.0 and check["denser"]["step_mm"] == 1.5
    assert check["default"]["n_proposals"] == 32 and check["denser"]["n_proposals"] == 64
    assert set(check["structures"]) == set(samples.keys)
    for v in check["structures"].values():
        assert v["difference"] == pytest.approx(v["denser"] - v["default"], abs=2e-3)
    assert check["max_abs_difference"] == max(abs(v["difference"]) for v in check["structures"].values())
    assert check["converged"], check["structures"]
    assert check["max_abs_difference"] <= ub.CONVERGENCE_TOLERANCE


def test_the_examination_computes_the_converged_search(setup, coarse):
    view, scope, samples, K = setup
    cfg = ExamConfig()
    assert (cfg.upper_bound_step_mm, cfg.upper_bound_proposals) == (ub.DEFAULT_STEP_MM, ub.DEFAULT_PROPOSALS)
    as_given = ub.visibility_upper_bound(view, SIDE, samples, scope, K, **COARSE)
    assert np.array_equal(as_given.observed, coarse.coverage.observed)
    default = ub.visibility_upper_bound(view, SIDE, samples, scope, K)
    # the converged settings see more than the coarse search, refinement and all
    assert default.observed.sum() > coarse.coverage.observed.sum()
