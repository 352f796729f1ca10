"""Region prediction and validation on the real phantom head's scene graph."""

from __future__ import annotations

import pytest

from endonav.command.interpret import interpret
from endonav.command.region import bucket_step, predict_region, step_bucket
from endonav.command.validate import CommandRejected, SceneView
from endonav.scene.buckets import AXES, bucket_of


def test_rule_in_bucket_steps():
    # A lateral-wall turbinate: in front of it, a bit septal of it, at its level.
    r = predict_region({"EN": 0.2, "LS": -0.5, "RF": 0.45})
    assert (r.EN, r.LS, r.RF) == ("center", "slightly_lateral", "moderately_floor")
    # The far end: toward the nasopharynx but off the wall, RF kept off the roof/floor.
    r = predict_region({"EN": 1.05, "LS": 0.95, "RF": 0.9})
    assert (r.EN, r.LS, r.RF) == ("considerably_nasopharynx", "considerably_septal", "considerably_floor")
    # Structure parts: one more step.
    assert predict_region({"EN": 0, "LS": 0, "RF": 0}, [("EN", "entry")]).EN == "moderately_entry"
    for axis in AXES:
        for step in range(-4, 5):
            assert bucket_step(axis, step_bucket(axis, step)) == step


@pytest.mark.parametrize("side", ["left", "right"])
def test_regions_on_phantom_follow_the_rule(demo_scene, side):
    view = SceneView.from_scene(demo_scene)
    for name in ("middle_turbinate", "inferior_turbinate", "eustachian_tube", "nasopharynx", "septum"):
        (o,) = interpret(f"inspect the {name.replace('_', ' ')}", demo_scene, side)
        loc = view.location(name, side)
        steps = {a: bucket_step(a, bucket_of(a, loc[a])) for a in AXES}
        got = {a: bucket_step(a, getattr(o.region, a)) for a in AXES}
        assert got["EN"] == max(-4, steps["EN"] - 1)  # in front of it
        assert abs(got["LS"]) <= abs(steps["LS"])  # toward the cavity centre
        assert abs(got["RF"]) <= 3
    mt = interpret("middle turbinate", demo_scene, side)[0].region
    assert bucket_step("LS", mt.LS) >= bucket_step("LS", bucket_of("LS", view.location("middle_turbinate", side)["LS"]))
    et = interpret("ET", demo_scene, side)[0].region
    assert bucket_step("EN", et.EN) >= 2  # toward the nasopharynx end
    assert bucket_step("RF", et.RF) >= 0  # floor-ish, not up at the roof


def test_phantom_scene_accepts_its_targets_and_rejects_absent_ones(demo_scene):
    view = SceneView.from_scene(demo_scene)
    assert ("middle_turbinate", "left") in view.targets() and ("nostril", "left") not in view.targets()
    assert "Eustachian" in view.description()
    objs = interpret("both eustachian tubes then the septum", demo_scene, "left")
    assert [(o.structure, o.side) for o in objs] == [("eustachian_tube", "left"), ("eustachian_tube", "right"),
                                                     ("septum", "right")]
    with pytest.raises(CommandRejected) as exc:
        interpret("inspect the left maxillary sinus", demo_scene)
    assert exc.value.category == "not_in_head" and "middle turbinate (left, right)" in str(exc.value)
    # The nostril is the entry, never an inspection target: at most a withdrawal toward it.
    assert all(o.structure is None for o in interpret("look at the nostril", demo_scene, "left"))
