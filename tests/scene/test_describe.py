import json

import pytest

from endonav.scene.buckets import bucket_of, phrase
from endonav.scene.describe import location_phrase, span_phrase, structure_sentence


def test_sentence_follows_the_paper_pattern():
    text = structure_sentence("middle_turbinate", "left", "left", {"EN": 0.05, "LS": -0.2, "RF": -0.7},
                              "septal", (-0.2, 0.7))
    assert text == (
        "The left middle turbinate lies considerably toward the roof and slightly toward the lateral wall "
        "relative to the left nasal-cavity center, faces the septum, and extends from slightly toward the "
        "entry side to considerably toward the nasopharynx."
    )


def test_shared_structure_sentence_names_the_cavity_not_a_side():
    text = structure_sentence("septum", None, "right", {"EN": 0.0, "LS": 0.7, "RF": 0.0}, "lateral", (-0.9, 0.9))
    assert text.startswith("The nasal septum lies considerably toward the septum relative to the right nasal-cavity")
    assert "faces the lateral wall" in text


def test_central_location_and_short_span_have_their_own_words():
    assert location_phrase({"EN": 0.1, "LS": -0.1, "RF": 0.0}) is None
    text = structure_sentence("choana", "left", "left", {"EN": 0.1, "LS": -0.1, "RF": 0.0}, "entry", (0.7, 0.75))
    assert "lies near the left nasal-cavity center" in text
    assert span_phrase((0.7, 0.75)) == "stays considerably toward the nasopharynx along the entry–nasopharynx axis"


def test_every_location_word_comes_from_the_bucket_table(synth_graph):
    for n in synth_graph.structures:
        for k, v in n.location.items():
            if bucket_of(k, v) != "center":
                assert phrase(k, v) in n.text, (n.text, k, v)
        assert phrase("EN", n.span[1]) in n.text


def test_scene_description_lists_every_structure_per_cavity(synth_graph):
    text = synth_graph.description()
    assert text.index("Left nasal cavity:") < text.index("Right nasal cavity:")
    for n in synth_graph.structures:
        assert (n.text in text) == (n.structure != "nasal_cavity")
    assert "'slightly' (0.15–0.35)" in text
    assert text.count("The nasal septum") == 2


@pytest.fixture(scope="module")
def saved_head(tmp_path_factory, synth_head):
    from endonav.anatomy.headdir import save_head

    path = tmp_path_factory.mktemp("head") / "synthetic"
    save_head(synth_head, path)
    return path


def test_cli_describe_prints_text_and_json(saved_head, capsys):
    from endonav.cli.main import main

    assert main(["describe", "--head", str(saved_head)]) == 0
    out = capsys.readouterr().out
    assert "The left middle turbinate lies" in out and "Right nasal cavity:" in out
    assert main(["describe", "--head", str(saved_head), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert set(d) == {"cavities", "structures"}
    assert any(n["structure"] == "middle_turbinate" and n["facing"] == "septal" for n in d["structures"])


def test_cli_bad_head_is_one_line_error(tmp_path, capsys):
    from endonav.cli.main import main

    assert main(["describe", "--head", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and err.count("\n") == 1


def test_cli_describes_a_nasalseg_label_volume(tmp_path, capsys):
    """A NasalSeg-style NIfTI (cavities, sinuses, nasopharynx only) is described without error."""
    import nibabel as nib
    import numpy as np

    from tests.anatomy.synthetic import label_volume  # the anatomy-I/O helper's hand-made head

    from endonav.cli.main import main

    ids = {"maxillary_sinus_right": 1, "maxillary_sinus_left": 2, "nasal_cavity_right": 3,
           "nasal_cavity_left": 4, "nasopharynx": 5}
    labels, affine = label_volume(1.0, ids, with_sinuses=True)
    path = tmp_path / "P000_seg.nii.gz"
    nib.save(nib.Nifti1Image(labels.astype(np.int16), affine), str(path))
    assert main(["describe", "--head", str(path), "--labelmap", "nasalseg", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert set(d["cavities"]) == {"left", "right"}
    names = {(n["structure"], n["side"]) for n in d["structures"]}
    assert names == {(s, side) for s in ("nasal_cavity", "nasopharynx") for side in ("left", "right")}
    for n in d["structures"]:
        if n["structure"] == "nasopharynx":
            assert n["location"]["EN"] > 0.35 and n["facing"] == "entry"
