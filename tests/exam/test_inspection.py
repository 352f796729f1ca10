"""Next-best views (:func:`endonav.exam.inspection.extra_views`): they stop once they show enough.

The demo head's left inferior turbinate with the 4 mm scope, from the examination's own viewpoint; the views
are judged here on the same thinned samples by the project's visibility code, view by view.
"""

from __future__ import annotations

import numpy as np
import pytest

from endonav.camera.rays import caster_for
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.catalogue import scope_from_spec
from endonav.evaluation.visibility import observe_samples
from endonav.exam.inspection import SELECTION_SAMPLES, dense_candidates, extra_views
from endonav.exam.protocol import ExamPass
from endonav.exam.run import ExamConfig, Examination
from endonav.viewpoint.scoring import target_surface

SCOPE = scope_from_spec("4.0/0")


@pytest.fixture(scope="module")
def turbinate(demo_head, tmp_path_factory):
    """(keyword arguments of ``extra_views`` for the left inferior turbinate from its viewpoint, caster, K)."""
    exam = Examination(demo_head, "demo", tmp_path_factory.mktemp("views"), ("left",), None, SCOPE,
                       ExamConfig(upper_bound=False, save_frames=0, extra_views=0, view_search="light"),
                       warn=lambda m: None)
    _, viewpoints, _, _ = exam.plan_pass("left", ExamPass("turbinate", ("inspect the inferior turbinate",)))
    node = exam.scene.structure("inferior_turbinate", "left")
    target = target_surface(demo_head, "inferior_turbinate_left", node.facing_vector)
    caster, K = caster_for(demo_head), CameraIntrinsics.default()
    kwargs = dict(anatomy=exam.plan_anatomy, side="left", target=target, first=viewpoints[0].pose, scope=SCOPE,
                  caster=caster, intrinsics=K, up=-exam.scene.cavity("left").axis("RF"),
                  more=dense_candidates(exam.plan_anatomy, "left", target, SCOPE, K, exam.view_source))
    return kwargs


def _seen_fractions(kw, views) -> list[float]:
    """What the viewpoint and the first k views show of the thinned samples, k = 0 … len(views)."""
    sub = kw["target"].thinned(SELECTION_SAMPLES)
    seen = np.zeros(len(sub.points_mm), dtype=bool)
    out = []
    for pose in [kw["first"], *views]:
        seen |= observe_samples(kw["caster"], sub.points_mm, sub.normals, pose.world_T_camera,
                                kw["intrinsics"]).observed
        out.append(float(seen.mean()))
    return out


def _key(pose) -> tuple:
    return tuple(np.round(pose.world_T_camera, 9).ravel())


def test_views_stop_once_they_show_enough_of_the_structure(turbinate):
    every = extra_views(**turbinate, n_extra=14, min_gain=0.01)
    assert len(every) >= 3, len(every)
    # in the greedy order (the tour reorders them): each next view is the one adding most
    order, left = [], list(every)
    assert len(turbinate["target"].thinned(SELECTION_SAMPLES).points_mm) > 50  # fractions of enough samples
    while left:
        gains = [_seen_fractions(turbinate, order + [p])[-1] for p in left]
        order.append(left.pop(int(np.argmax(gains))))
    fractions = _seen_fractions(turbinate, order)
    assert all(b > a for a, b in zip(fractions, fractions[1:]))  # every view adds
    k = 2
    enough = (fractions[k] + fractions[k - 1]) / 2  # reached with the k-th view, not before
    some = extra_views(**turbinate, n_extra=14, min_gain=0.01, enough=enough)
    assert {_key(p) for p in some} == {_key(p) for p in order[:k]}, (len(some), k)
    assert _seen_fractions(turbinate, some)[-1] >= enough > fractions[k - 1]
    # already shown: no view at all; and the cap still holds
    assert extra_views(**turbinate, n_extra=14, min_gain=0.01, enough=fractions[0]) == []
    assert len(extra_views(**turbinate, n_extra=1, min_gain=0.01)) == 1
