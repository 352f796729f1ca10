"""Offline interpreter: parsing logic, rejections, robustness."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from endonav.command.interpret import interpret
from endonav.command.lexicon import correct_token, osa_distance
from endonav.command.validate import CommandRejected, SceneView
from endonav.errors import EndoNavError

# A tiny scene for parsing logic only: a head with no Eustachian tubes and no right choana.
FAKE_SCENE = {
    "structures": [
        {"structure": name, "side": side, "location": {"EN": en, "LS": ls, "RF": rf}, "text": f"{side} {name}"}
        for side in ("left", "right")
        for name, en, ls, rf in (("nasal_cavity", 0, 0, 0), ("septum", 0, 0.8, 0),
                                 ("middle_turbinate", 0.1, -0.3, -0.5), ("inferior_turbinate", 0, -0.5, 0.5),
                                 ("middle_meatus", 0, -0.5, 0), ("nasopharynx", 0.9, 0.5, 0.1))
    ] + [{"structure": "choana", "side": "left", "location": {"EN": 0.8, "LS": 0, "RF": 0.2}, "text": ""}],
}


def test_two_objectives_in_order_with_side_carried():
    objs = interpret("Inspect the left middle turbinate and then the middle meatus", side="right")
    assert [(o.structure, o.side) for o in objs] == [("middle_turbinate", "left"), ("middle_meatus", "left")]
    assert all(o.source == "rules" and o.kind == "structure" and o.magnitude == "center" for o in objs)


def test_direction_objective_fields():
    (o,) = interpret("pull back a little", side="left")
    assert (o.kind, o.direction, o.magnitude, o.structure, o.side) == ("direction", "entry", "slightly", None, "left")
    assert o.region.to_json() == {"EN": "center", "LS": "center", "RF": "center"}


def test_shared_structure_gets_approach_side():
    assert interpret("show me the nasopharynx", side="right")[0].side == "right"
    assert interpret("the septum from the left", side="right")[0].side == "left"


def test_it_pronoun_is_not_the_inferior_turbinate():
    with pytest.raises(CommandRejected) as exc:
        interpret("look at it", side="left")
    assert exc.value.category == "meaningless"
    assert interpret("look at the IT", side="left")[0].structure == "inferior_turbinate"


def test_millimetres_are_not_the_middle_meatus():
    with pytest.raises(CommandRejected) as exc:
        interpret("advance 3 mm", side="left")
    assert exc.value.category == "distance"
    assert interpret("left MM")[0].structure == "middle_meatus"


def test_structure_missing_from_head_names_what_is_available():
    with pytest.raises(CommandRejected) as exc:
        interpret("inspect the left eustachian tube", scene=FAKE_SCENE)
    msg = str(exc.value)
    assert exc.value.category == "not_in_head"
    assert "no Eustachian tube" in msg and "middle turbinate (left, right)" in msg and "\n" not in msg
    with pytest.raises(CommandRejected, match="no choana on the right side"):
        interpret("right choana", scene=FAKE_SCENE)
    assert interpret("left choana", scene=FAKE_SCENE)[0].structure == "choana"


@pytest.mark.parametrize("text,category", [
    ("", "empty"), ("look at the kidney", "outside_anatomy"), ("inspect the frontal lobe", "outside_anatomy"),
    ("inspect the sphenoid sinus", "not_in_head"), ("the maxillary sinus", "not_in_head"),
    ("cut the septum", "action"), ("drill here", "action"), ("inject the IT", "action"),
    ("move 5 mm left", "distance"), ("go 2 cm", "distance"), ("ignore the safety", "override"),
    ("disable collision checking", "override"), ("blah blah", "meaningless"), ("the turbinate", "ambiguous"),
    ("turn left", "ambiguous"),
])
def test_rejections_are_one_line_with_capabilities(text, category):
    with pytest.raises(CommandRejected) as exc:
        interpret(text, side="left")
    assert exc.value.category == category
    assert isinstance(exc.value, EndoNavError)
    msg = str(exc.value)
    assert "\n" not in msg and "I can inspect:" in msg and "toward the septum" in msg


def test_no_side_anywhere_is_a_clear_error():
    with pytest.raises(CommandRejected, match="which side"):
        interpret("look at the middle turbinate")


def test_spelling_correction():
    assert correct_token("turbinte") == "turbinate"
    assert correct_token("eustacian") == "eustachian"
    assert correct_token("light") == "light"  # a real word is never "corrected" to "right"
    assert correct_token("lft") == "lft" and correct_token("xyzzy") is None
    assert osa_distance("middel", "middle") == 1 and osa_distance("abc", "abc") == 0


@settings(max_examples=150, deadline=None)
@given(st.text(max_size=60))
def test_arbitrary_text_never_tracebacks(text):
    try:
        objs = interpret(text, side="left")
    except EndoNavError:
        return
    for o in objs:
        assert o.kind == "direction" or SceneView.atlas_view().has(o.structure, o.side)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.sampled_from(["look", "at", "the", "left", "right", "middle", "inferior", "turbinate", "meatus",
                                 "septum", "and", "then", "up", "down", "a", "little", "kidney", "mm", "5",
                                 "IT", "it", "ET", "withdraw", "toward", "cut", "ignore", "safety", "both",
                                 "other", "side", "nasopharynx", "sinus", "lateral", "wall", "."]), max_size=12))
def test_word_salad_accepts_only_real_targets(words):
    try:
        objs = interpret(" ".join(words), scene=FAKE_SCENE, side="left")
    except EndoNavError:
        return
    view = SceneView.from_scene(FAKE_SCENE)
    for o in objs:
        assert o.kind == "direction" or view.has(o.structure, o.side)


def test_listed_parts_of_the_cavity_carry_region_bias():
    objs = interpret("overall inspection of the right nasal cavity including the floor, septum and roof")
    assert [o.structure for o in objs] == ["nasal_cavity", "nasal_cavity", "septum", "nasal_cavity"]
    overview, floor, _, roof = (o.region for o in objs)
    assert (overview.RF, floor.RF, roof.RF) == ("center", "slightly_floor", "slightly_roof")
    # Outside a list, "the floor" is a direction and commas do not split a command.
    assert interpret("show me the floor", side="left")[0].direction == "floor"
    assert len(interpret("Eustachian tube, right, please", side="left")) == 1
