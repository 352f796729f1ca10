import numpy as np
import pytest

from endonav.endoscope.scope import ScopePose
from endonav.planning.safety import check_trajectory

from .conftest import D_MIN


def _through_nostril(tube, p, offset=(0.0, 0.0, 0.0)):
    c = tube.nostrils["left"].center_mm + np.asarray(offset)
    return ScopePose.from_axis(p, np.asarray(p, float) - c)


def test_a_clear_pose_passes(tube, scope0):
    r = check_trajectory(tube, "left", [_through_nostril(tube, [-8.0, 3.0, 0.5])], scope0, D_MIN)
    assert r.ok, r.failures
    assert r.min_tip_clearance_mm >= D_MIN and r.min_shaft_clearance_mm >= D_MIN
    assert r.max_nostril_excess_mm <= 0


def test_shaft_missing_the_nostril_is_flagged(tube, scope0):
    pose = ScopePose.from_axis([-6.0, -20.0, 15.0], [0.0, -1.0, 0.0])  # crossing at z = 15, above the opening
    r = check_trajectory(tube, "left", [pose], scope0, D_MIN)
    assert not r.ok
    assert r.max_nostril_excess_mm > 5
    assert r.min_shaft_clearance_mm < 0  # the shaft runs through the tissue in front of the cavity
    assert r.min_tip_clearance_mm >= D_MIN


def test_tip_in_tissue_is_flagged(tube, scope0):
    r = check_trajectory(tube, "left", [_through_nostril(tube, [-14.0, -15.0, 2.0])], scope0, D_MIN)
    assert not r.ok and r.min_tip_clearance_mm < 0
    assert any("tip clearance" in f for f in r.failures)


def test_interpolated_motion_between_safe_poses_is_checked(tube, scope0):
    a, b = [-8.0, -20.0, 12.0], [-8.0, -20.0, -6.0]
    phi_ends = tube.sdf_at(np.array([a, b]))
    assert phi_ends.min() >= D_MIN  # both ends are clear...
    poses = [ScopePose.from_axis(a, [0, -1, 0]), ScopePose.from_axis(b, [0, -1, 0])]
    r = check_trajectory(tube, "left", poses, scope0, D_MIN)
    assert r.min_tip_clearance_mm < D_MIN  # ...but the tip sweeps past the turbinate in between
    assert any("tip clearance" in f for f in r.failures)


def test_orientation_step_is_measured_including_roll(tube, scope0):
    p = [-8.0, 3.0, 0.5]
    a = _through_nostril(tube, p)
    rolled = ScopePose(a.position_mm, a.shaft_axis, np.cross(a.shaft_axis, a.roll_up), 0.0)  # 90° roll
    r = check_trajectory(tube, "left", [a, rolled], scope0, D_MIN, max_orientation_step_deg=15)
    assert r.max_orientation_step_deg == pytest.approx(90.0, abs=1e-6)
    assert not r.ok and any("orientation step" in f for f in r.failures)
    assert r.to_json()["ok"] is False


def test_safety_check_shares_no_code_with_the_planner():
    import ast
    import inspect

    import endonav.planning.safety as safety

    tree = ast.parse(inspect.getsource(safety))
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not {m for m in imported if m and (m.startswith("endonav.planning") or m.startswith("endonav.viewpoint"))}


def _outer_shaft_min_sdf(anatomy, q, axis, length=20.0, step=0.05):
    s = np.arange(step, length + 1e-9, step)
    pts = q[None] - s[:, None] * axis[None]
    lo, hi = anatomy.bounds_mm()
    return float(anatomy.sdf_at(pts[np.all((pts >= lo + 1e-6) & (pts <= hi - 1e-6), axis=1)]).min())  # beyond: away from the head


def test_outer_shaft_lying_on_the_face_is_flagged(tube, scope0):
    """Tip just inside the nostril, shaft tilted 74°: it passes the opening, but outside it lies on the face."""
    p = np.array([-8.0, 14.5, 0.0])
    q = tube.nostrils["left"].center_mm + [-1.5, 0.0, 0.0]
    pose = ScopePose.from_axis(p, p - q)
    r = check_trajectory(tube, "left", [pose], scope0, D_MIN)
    assert r.min_tip_clearance_mm >= D_MIN and r.min_shaft_clearance_mm >= D_MIN and r.max_nostril_excess_mm < 0
    expected = _outer_shaft_min_sdf(tube, q, pose.shaft_axis)
    assert expected < D_MIN - 0.5
    assert r.min_face_clearance_mm == pytest.approx(expected, abs=0.05)
    assert not r.ok and len(r.failures) == 1 and "from the face" in r.failures[0]
    assert r.to_json()["min_face_clearance_mm"] == pytest.approx(expected, abs=0.05)
    assert check_trajectory(tube, "left", [pose], scope0, D_MIN, face_check_mm=0.0).ok  # only the face fails


def test_face_is_not_judged_without_exterior_labels(tube, scope0):
    """Without an ``exterior`` label the outside reads as tissue: the check cannot judge it and says so (inf)."""
    from endonav.anatomy.model import Anatomy

    labels = tube.labels.copy()
    ext_ids = [e.id for e in tube.label_table if e.structure == "exterior"]
    labels[np.isin(labels, ext_ids)] = 0
    table = tuple(e for e in tube.label_table if e.structure != "exterior")
    bare = Anatomy(labels, tube.affine, table, tube.nostrils, {}, {})
    r = check_trajectory(bare, "left", [_through_nostril(tube, [-8.0, 3.0, 0.5])], scope0, D_MIN)
    assert r.min_face_clearance_mm == np.inf and r.to_json()["min_face_clearance_mm"] == 1e9
