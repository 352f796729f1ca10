"""Saved head directory: exact round trip, readable by other tools, clear errors on damage."""

from __future__ import annotations

import json

import nibabel as nib
import numpy as np
import pytest
import trimesh

from endonav.anatomy.headdir import load_head, save_head
from endonav.errors import EndoNavError

from . import synthetic as S


def assert_same_anatomy(a, b):
    assert np.array_equal(a.labels, b.labels) and b.labels.dtype == np.int16
    assert np.array_equal(a.affine, b.affine)
    assert a.label_table == b.label_table
    assert set(a.nostrils) == set(b.nostrils)
    for side, n in a.nostrils.items():
        m = b.nostrils[side]
        assert np.array_equal(n.center_mm, m.center_mm)
        assert np.array_equal(n.normal, m.normal)
        assert np.array_equal(n.outline_mm, m.outline_mm)
    assert set(a.meshes) == set(b.meshes)
    for key, m in a.meshes.items():
        assert np.array_equal(m.vertices, b.meshes[key].vertices), key
        assert np.array_equal(m.faces, b.meshes[key].faces), key


@pytest.fixture(scope="module")
def synth():
    a = S.two_cavity_anatomy(1.0)
    # an affine that float32 NIfTI headers cannot hold exactly
    a.affine[:3, 3] += [0.1, 1 / 3, -0.7]
    a.source["note"] = np.float64(0.5)  # numpy values in source must still serialize
    return a


def test_round_trip_is_exact(tmp_path, synth):
    out = save_head(synth, tmp_path / "head")
    b = load_head(out)
    assert_same_anatomy(synth, b)
    assert b.source["type"] == "synthetic" and b.source["note"] == 0.5


def test_round_trip_keeps_meshes_outside_the_table(tmp_path, synth):
    import copy

    a = copy.copy(synth)
    a.meshes = {**synth.meshes, "airway_wall": trimesh.creation.icosphere(subdivisions=1)}
    b = load_head(save_head(a, tmp_path / "head"))
    assert np.array_equal(b.meshes["airway_wall"].faces, a.meshes["airway_wall"].faces)


def test_round_trip_phantom(tmp_path, demo_head):
    assert_same_anatomy(demo_head, load_head(save_head(demo_head, tmp_path / "demo")))


def test_format_is_readable_by_other_tools(tmp_path, synth):
    out = save_head(synth, tmp_path / "head")
    img = nib.load(str(out / "labels.nii.gz"))
    assert img.get_data_dtype() == np.int16
    assert np.allclose(img.affine, synth.affine, atol=1e-4)
    assert int(img.header["sform_code"]) == 1
    doc = json.loads((out / "anatomy.json").read_text())
    assert {"labels", "nostrils", "source"} <= set(doc)
    assert doc["labels"][0] == {"id": 1, "structure": "nasal_cavity", "side": "left", "kind": "air"}
    assert set(doc["nostrils"]["left"]) == {"center_mm", "normal", "outline_mm"}
    assert sorted(p.name for p in (out / "meshes").iterdir()) == sorted(f"{k}.ply" for k in S.IDS)
    m = trimesh.load(str(out / "meshes" / "septum.ply"))
    assert m.is_watertight and len(m.faces) == len(synth.meshes["septum"].faces)


def test_overwrite_replaces_a_head_but_not_other_dirs(tmp_path, synth):
    out = save_head(synth, tmp_path / "head")
    save_head(synth, out)  # replacing a saved head is fine
    assert_same_anatomy(synth, load_head(out))
    assert [p.name for p in tmp_path.iterdir()] == ["head"]  # no temporaries left behind
    other = tmp_path / "docs"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(EndoNavError, match="not a saved head directory"):
        save_head(synth, other)
    assert (other / "notes.txt").read_text() == "keep me"


def test_missing_mesh_is_remade(tmp_path, synth):
    out = save_head(synth, tmp_path / "head")
    (out / "meshes" / "septum.ply").unlink()
    b = load_head(out)
    assert b.meshes["septum"].is_watertight
    assert b.meshes["septum"].area == pytest.approx(synth.meshes["septum"].area, rel=1e-6)


def test_damaged_heads_give_one_line_errors(tmp_path, synth):
    out = save_head(synth, tmp_path / "head")
    with pytest.raises(EndoNavError, match="not found"):
        load_head(tmp_path / "nothing")
    lab = (out / "labels.nii.gz").read_bytes()
    (out / "labels.nii.gz").write_bytes(lab[: len(lab) // 2])
    with pytest.raises(EndoNavError, match="truncated or corrupt"):
        load_head(out)
    (out / "labels.nii.gz").write_bytes(lab)
    doc = json.loads((out / "anatomy.json").read_text())
    doc["labels"].append({"id": 42, "structure": "middle_turbinate", "side": "left", "kind": "tissue"})
    (out / "anatomy.json").write_text(json.dumps(doc))
    with pytest.raises(EndoNavError, match=r"not in labels.nii.gz.*42 \(middle_turbinate_left\)"):
        load_head(out)
    doc["labels"][-1] = {"id": 42, "structure": "middle_turbinal", "side": "left", "kind": "tissue"}
    (out / "anatomy.json").write_text(json.dumps(doc))
    with pytest.raises(EndoNavError, match="unknown structure 'middle_turbinal'"):
        load_head(out)
    (out / "anatomy.json").write_text(json.dumps(doc)[:100])
    with pytest.raises(EndoNavError, match="truncated or not valid JSON"):
        load_head(out)
    (out / "anatomy.json").unlink()
    with pytest.raises(EndoNavError, match="anatomy.json is missing"):
        load_head(out)
    (out / "anatomy.json").write_text("{}")
    (out / "meshes" / "septum.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\n")
    (out / "anatomy.json").write_text(json.dumps({**doc, "labels": doc["labels"][:-1]}))
    with pytest.raises(EndoNavError, match="septum.ply"):
        load_head(out)
