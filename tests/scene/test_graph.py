import json

import numpy as np
import pytest

from endonav.errors import EndoNavError
from endonav.scene.buckets import DIRECTIONS
from endonav.scene.graph import SceneGraph, build_scene_graph
from tests.scene.acceptance import check_acceptance
from tests.scene.synthetic import synthetic_head


def test_synthetic_head_meets_the_anatomical_acceptance_checks(synth_graph):
    check_acceptance(synth_graph)


def test_json_has_the_documented_shape_and_round_trips(synth_graph):
    d = json.loads(json.dumps(synth_graph.to_json()))
    assert set(d) == {"cavities", "structures"}
    assert set(d["cavities"]) == {"left", "right"}
    for c in d["cavities"].values():
        assert set(c) == {"center_mm", "axes", "radii_mm"}
        assert set(c["axes"]) == set(c["radii_mm"]) == {"EN", "LS", "RF"}
    keys = {"structure", "side", "center_mm", "axes", "radii_mm", "location", "facing", "span", "text"}
    for n in d["structures"]:
        assert set(n) == keys
        assert set(n["location"]) == {"EN", "LS", "RF"}
        assert n["facing"] in DIRECTIONS
        assert n["side"] in ("left", "right") and n["span"][0] <= n["span"][1]
        assert n["structure"] != "exterior"
    back = SceneGraph.from_json(d)
    assert back.structure("middle_turbinate", "left").text == synth_graph.structure("middle_turbinate", "left").text
    np.testing.assert_allclose(back.cavity("right").axes, synth_graph.cavity("right").axes)


def test_nasal_cavity_node_sits_at_the_cavity_centre(synth_graph):
    for side in ("left", "right"):
        n = synth_graph.structure("nasal_cavity", side)
        assert all(abs(v) < 0.15 for v in n.location.values())
        assert n.text.startswith(f"The {side} nasal cavity lies near the {side} nasal-cavity center")


def test_shared_structures_appear_once_in_each_cavity_frame(synth_graph):
    for name in ("septum", "nasopharynx"):
        nodes = [n for n in synth_graph.structures if n.structure == name]
        assert sorted(n.side for n in nodes) == ["left", "right"]
        assert all(n.shared for n in nodes)
    # the septum is septal of each cavity centre and faces that cavity's lateral wall
    for side in ("left", "right"):
        sep = synth_graph.structure("septum", side)
        assert sep.location["LS"] > 0.35 and sep.facing == "lateral"
    with pytest.raises(EndoNavError, match="needs a side"):
        synth_graph.structure("septum")


def test_sided_lookup_errors_are_clear(synth_graph):
    with pytest.raises(EndoNavError, match="unknown structure"):
        synth_graph.structure("frontal_lobe", "left")
    with pytest.raises(EndoNavError, match="side must be"):
        synth_graph.structure("middle_turbinate", "up")
    with pytest.raises(EndoNavError, match="needs a side"):
        synth_graph.structure("middle_turbinate")


def test_nasalseg_style_head_gives_the_graph_of_what_it_has():
    a = synthetic_head(nasalseg=True)
    g = build_scene_graph(a)
    assert {(n.structure, n.side) for n in g.structures} == {
        (s, side) for s in ("nasal_cavity", "nasopharynx") for side in ("left", "right")}
    for side in ("left", "right"):
        n = g.structure("nasopharynx", side)
        assert n.location["EN"] > 0.35 and n.facing == "entry"
    with pytest.raises(EndoNavError, match="has no middle turbinate"):
        g.structure("middle_turbinate", "left")
    assert "nasopharynx" in g.description()


def test_single_cavity_head_has_one_frame(synth_head):
    from endonav.anatomy.model import Anatomy

    a = synth_head
    keep = tuple(e for e in a.label_table if e.side != "right")
    labels = np.where(np.isin(a.labels, [e.id for e in keep]), a.labels, 0)
    meshes = {k: m for k, m in a.meshes.items() if not k.endswith("_right")}
    g = build_scene_graph(Anatomy(labels, a.affine, keep, {"left": a.nostrils["left"]}, meshes, {}))
    assert set(g.cavities) == {"left"}
    assert g.structure("septum").side == "left"
    check_acceptance(g, sides=("left",))
    with pytest.raises(EndoNavError, match="no right nasal cavity"):
        g.cavity("right")


def test_structure_without_a_mesh_is_meshed_on_the_fly(synth_head, synth_graph):
    from endonav.anatomy.model import Anatomy

    a = synth_head
    meshes = {k: m for k, m in a.meshes.items() if k != "middle_turbinate_left"}
    g = build_scene_graph(Anatomy(a.labels, a.affine, a.label_table, a.nostrils, meshes, {}))
    n, ref = g.structure("middle_turbinate", "left"), synth_graph.structure("middle_turbinate", "left")
    assert n.facing == ref.facing == "septal"
    for k in ("EN", "LS", "RF"):
        assert abs(n.location[k] - ref.location[k]) < 0.1
