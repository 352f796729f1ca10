"""Where a head is written: never over files endonav did not write, through symlinks, and checked first.

Real folders and files in ``tmp_path``; the phantom is never generated (the
``--out`` checks come before it).
"""

from __future__ import annotations

import copy
import gzip
import json
import os

import nibabel as nib
import numpy as np
import pytest
import trimesh

import endonav.anatomy.headdir as headdir
from endonav.anatomy.headdir import head_dir_problem, is_head_dir, load_head, save_head
from endonav.errors import EndoNavError
from tests.cli_checks import one_line_error
from tests.cli_checks import run_cli as run

from . import synthetic as S


@pytest.fixture(scope="module")
def synth():
    return S.two_cavity_anatomy(1.0)


@pytest.fixture(scope="module")
def seg(tmp_path_factory, synth):
    """A label volume and its label map, for ``endonav load``."""
    d = tmp_path_factory.mktemp("seg")
    nib.save(nib.Nifti1Image(synth.labels, synth.affine), str(d / "seg.nii.gz"))
    (d / "map.json").write_text(json.dumps({str(e.id): e.key for e in synth.label_table}))
    return d / "seg.nii.gz", d / "map.json"


def tree(root):
    """Every path under ``root`` (relative), with the content of each file."""
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None) for p in sorted(root.rglob("*"))}


def users_folder(d):
    """The folder of the security report: a foreign anatomy.json, a thesis and a scan."""
    d.mkdir()
    (d / "anatomy.json").write_text(json.dumps({"patient": "notes"}))
    (d / "thesis.tex").write_text("\\documentclass{article}")
    (d / "data").mkdir()
    (d / "data" / "scan.dcm").write_bytes(b"DICM" * 10)
    return tree(d)


# ------------------------------------------------------------------ row 4: not a head, not replaced
def test_phantom_refuses_a_folder_that_is_not_a_head(capsys, tmp_path, monkeypatch):
    import endonav.anatomy.head as head

    before = users_folder(tmp_path / "folder")
    monkeypatch.setattr(head, "phantom_head", lambda *a, **k: pytest.fail("the phantom was made before the check"))
    rc, _, err = run(capsys, "phantom", "--seed", 3, "--out", tmp_path / "folder")
    one_line_error(rc, err, "--out", "not a saved head directory", "choose a new or empty --out")
    assert tree(tmp_path / "folder") == before


def test_load_refuses_a_folder_that_is_not_a_head(capsys, tmp_path, seg):
    before = users_folder(tmp_path / "folder")
    rc, _, err = run(capsys, "load", "--labels", seg[0], "--labelmap", seg[1], "--out", tmp_path / "folder")
    one_line_error(rc, err, "not a saved head directory", '"format": "endonav-head"', "choose a new or empty --out")
    assert tree(tmp_path / "folder") == before


def test_demo_refuses_a_head_folder_that_is_not_a_head(capsys, tmp_path):
    (tmp_path / "demo").mkdir()
    before = users_folder(tmp_path / "demo" / "head")
    rc, _, err = run(capsys, "demo", "--out", tmp_path / "demo")
    one_line_error(rc, err, "head", "choose a new or empty --out")
    assert tree(tmp_path / "demo" / "head") == before


def test_a_head_is_recognised_by_its_format_marker(tmp_path, synth):
    out = save_head(synth, tmp_path / "head")
    assert is_head_dir(out)
    doc = json.loads((out / "anatomy.json").read_text())
    assert doc["format"] == "endonav-head" and doc["version"] == 1
    assert "labels.nii.gz" in doc["files"] and "meshes/septum.ply" in doc["files"]
    for bad, why in [({"patient": "notes"}, '"format"'), ({"format": "endonav-head"}, '"version"'),
                     ({"format": "endonav-head", "version": "1"}, '"version"'), ([], '"format"')]:
        (tmp_path / "x").mkdir(exist_ok=True)
        (tmp_path / "x" / "anatomy.json").write_text(json.dumps(bad))
        assert not is_head_dir(tmp_path / "x") and why in head_dir_problem(tmp_path / "x")
        with pytest.raises(EndoNavError, match="not a saved head directory"):
            save_head(synth, tmp_path / "x")
    (tmp_path / "x" / "anatomy.json").write_text("{not json")
    assert "not valid JSON" in head_dir_problem(tmp_path / "x")


def test_replacing_a_head_keeps_the_users_files(tmp_path, synth):
    out = save_head(synth, tmp_path / "head")
    (out / "notes.txt").write_text("my notes")
    (out / "data").mkdir()
    (out / "data" / "scan.dcm").write_bytes(b"DICM")
    (out / "meshes" / "my_drawing.ply").write_text("mine")
    (out / "anatomy.png").write_bytes(b"picture of the old head")  # endonav demo's picture: endonav's file
    bigger = copy.copy(synth)
    bigger.meshes = {**synth.meshes, "airway_wall": trimesh.creation.icosphere(subdivisions=1)}
    save_head(bigger, out)
    assert (out / "notes.txt").read_text() == "my notes"
    assert (out / "data" / "scan.dcm").read_bytes() == b"DICM"
    assert (out / "meshes" / "my_drawing.ply").read_text() == "mine"
    assert not (out / "anatomy.png").exists()
    b = load_head(out)
    assert set(b.meshes) == set(bigger.meshes)  # the user's PLY is not part of the head
    # the derived mesh the first replacement wrote is endonav's: a head without it removes it
    save_head(synth, out)
    assert not (out / "meshes" / "airway_wall.ply").exists()
    assert (out / "meshes" / "my_drawing.ply").read_text() == "mine"
    assert set(load_head(out).meshes) == set(synth.meshes)
    # no temporaries or old copies, inside or beside
    assert sorted(p.name for p in tmp_path.iterdir()) == ["head"]
    assert sorted(p.name for p in out.iterdir()) == ["anatomy.json", "data", "labels.nii.gz", "meshes", "notes.txt"]


def test_cli_load_over_a_head_keeps_the_users_files(capsys, tmp_path, seg, synth):
    out = save_head(synth, tmp_path / "head")
    (out / "thesis.tex").write_text("mine")
    rc, _, err = run(capsys, "load", "--labels", seg[0], "--labelmap", seg[1], "--out", out)
    assert rc == 0, err
    assert (out / "thesis.tex").read_text() == "mine"
    assert load_head(out).source["type"] == "label_volume"


def test_a_head_saved_before_the_file_list_keeps_the_users_meshes(tmp_path, synth):
    out = save_head(synth, tmp_path / "head")
    doc = json.loads((out / "anatomy.json").read_text())
    del doc["files"]  # as endonav wrote heads before it listed its files
    (out / "anatomy.json").write_text(json.dumps(doc))
    (out / "meshes" / "scan_segmentation.ply").write_text("mine")  # not a structure name: the user's
    (out / "meshes" / "middle_turbinate_left.ply").write_bytes((out / "meshes" / "septum.ply").read_bytes())
    save_head(synth, out)
    assert (out / "meshes" / "scan_segmentation.ply").read_text() == "mine"
    assert not (out / "meshes" / "middle_turbinate_left.ply").exists()  # endonav's naming: the old head's


def test_a_crafted_file_list_deletes_nothing_outside_the_head(tmp_path, synth):
    out = save_head(synth, tmp_path / "head")
    (tmp_path / "outside.txt").write_text("keep")
    (out / "meshes" / ".hidden.ply").write_text("keep")
    doc = json.loads((out / "anatomy.json").read_text())
    doc["files"] += ["../outside.txt", str(tmp_path / "outside.txt"), "meshes/../../outside.txt",
                     "meshes/.hidden.ply", "anatomy.json/../../outside.txt"]
    (out / "anatomy.json").write_text(json.dumps(doc))
    save_head(synth, out)
    assert (tmp_path / "outside.txt").read_text() == "keep"
    assert (out / "meshes" / ".hidden.ply").read_text() == "keep"


def test_an_interrupted_replacement_is_detected_and_can_be_redone(tmp_path, synth, monkeypatch):
    out = save_head(synth, tmp_path / "head")
    (out / "notes.txt").write_text("mine")
    real_replace = os.replace

    def crash_on_the_volume(src, dst):
        if str(dst).endswith("labels.nii.gz"):
            raise KeyboardInterrupt  # the user pressed Ctrl-C halfway
        return real_replace(src, dst)

    monkeypatch.setattr(headdir.os, "replace", crash_on_the_volume)
    with pytest.raises(KeyboardInterrupt):
        save_head(synth, out)
    monkeypatch.setattr(headdir.os, "replace", real_replace)
    # half old, half new: readers are told, instead of reading a mix
    with pytest.raises(EndoNavError, match="interrupted"):
        load_head(out)
    assert not any(p.name.startswith(".endonav-save-") for p in out.iterdir())  # its work folder is gone
    save_head(synth, out)  # still endonav's: it may be saved over
    b = load_head(out)
    assert np.array_equal(b.labels, synth.labels) and set(b.meshes) == set(synth.meshes)
    assert (out / "notes.txt").read_text() == "mine"


# ------------------------------------------------------------------ row 9: symlinks are followed
def test_out_through_a_symlink_writes_in_its_target(tmp_path, synth):
    target = save_head(synth, tmp_path / "heads" / "h1")
    (target / "notes.txt").write_text("mine")
    link = tmp_path / "L1"
    link.symlink_to(target)
    save_head(synth, link)
    assert link.is_symlink() and link.resolve() == target.resolve()
    assert (target / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["L1", "heads"]  # no .L1.old-<pid> litter
    assert sorted(p.name for p in (tmp_path / "heads").iterdir()) == ["h1"]
    # a link to a folder that does not exist yet: the folder is made, the link kept
    dangling = tmp_path / "L2"
    dangling.symlink_to(tmp_path / "heads" / "h2")
    save_head(synth, dangling)
    assert dangling.is_symlink() and is_head_dir(tmp_path / "heads" / "h2")
    assert sorted(p.name for p in (tmp_path / "heads").iterdir()) == ["h1", "h2"]


def test_cli_load_through_a_symlink(capsys, tmp_path, seg):
    (tmp_path / "real").mkdir()
    (tmp_path / "L1").symlink_to(tmp_path / "real")
    rc, _, err = run(capsys, "load", "--labels", seg[0], "--labelmap", seg[1], "--out", tmp_path / "L1")
    assert rc == 0, err
    assert (tmp_path / "L1").is_symlink() and is_head_dir(tmp_path / "real")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["L1", "real"]


def test_a_symlink_to_a_folder_of_other_files_is_refused(capsys, tmp_path):
    before = users_folder(tmp_path / "folder")
    (tmp_path / "L1").symlink_to(tmp_path / "folder")
    rc, _, err = run(capsys, "phantom", "--out", tmp_path / "L1")
    one_line_error(rc, err, "not a saved head directory")
    assert tree(tmp_path / "folder") == before and (tmp_path / "L1").is_symlink()


# ------------------------------------------------------------------ row 6: size from the header
def huge_nifti(path, shape, gz=True):
    """A NIfTI whose header claims ``shape`` (int16) but that holds a few bytes of data."""
    hdr = nib.Nifti1Header()
    hdr.set_data_dtype(np.int16)
    hdr.set_data_shape(shape)
    hdr.set_qform(np.eye(4), code=1)
    raw = hdr.binaryblock + b"\0" * 4 + b"\0" * 1024
    path.write_bytes(gzip.compress(raw) if gz else raw)
    return path


def test_a_huge_header_is_refused_before_reading(tmp_path):
    import time
    import tracemalloc

    from endonav.anatomy.loaders_volume import read_label_volume

    vol = huge_nifti(tmp_path / "big.nii.gz", (5000, 5000, 5000))
    tracemalloc.start()
    t0 = time.perf_counter()
    with pytest.raises(EndoNavError) as info:
        read_label_volume(vol)
    elapsed = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    msg = str(info.value)
    assert "big.nii.gz" in msg and "5000 x 5000 x 5000" in msg and "134,217,728" in msg
    assert "ENDONAV_MAX_VOXELS" in msg
    assert elapsed < 2.0 and peak < 20e6  # nothing the size of the volume was allocated


def test_a_saved_head_with_a_huge_volume_gives_one_line_from_info(capsys, tmp_path, synth):
    out = save_head(synth, tmp_path / "head")
    huge_nifti(out / "labels.nii.gz", (1150, 1150, 1150))
    rc, _, err = run(capsys, "info", "--head", out)
    one_line_error(rc, err, "labels.nii.gz", "1150 x 1150 x 1150", "1,520,875,000", "ENDONAV_MAX_VOXELS")


def test_the_limit_is_adjustable(tmp_path, monkeypatch, synth):
    from endonav.anatomy.loaders_volume import MAX_VOXELS, max_voxels, read_label_volume

    monkeypatch.delenv("ENDONAV_MAX_VOXELS", raising=False)
    assert MAX_VOXELS == 512 ** 3 and max_voxels() == MAX_VOXELS
    vol = tmp_path / "seg.nii.gz"
    nib.save(nib.Nifti1Image(synth.labels, synth.affine), str(vol))
    head = save_head(synth, tmp_path / "head")
    monkeypatch.setenv("ENDONAV_MAX_VOXELS", "1000")
    with pytest.raises(EndoNavError, match=r"over the limit of 1,000 \(ENDONAV_MAX_VOXELS\)"):
        read_label_volume(vol)
    with pytest.raises(EndoNavError, match="labels.nii.gz is too large"):
        load_head(head)
    monkeypatch.setenv("ENDONAV_MAX_VOXELS", str(synth.labels.size))
    assert read_label_volume(vol)[0].shape == synth.labels.shape  # exactly at the limit is fine
    for bad in ("lots", "-5", "0", "1.5e8"):
        monkeypatch.setenv("ENDONAV_MAX_VOXELS", bad)
        with pytest.raises(EndoNavError, match="ENDONAV_MAX_VOXELS=.*positive whole number"):
            read_label_volume(vol)


def test_a_huge_nrrd_header_is_refused_before_reading(tmp_path):
    from endonav.anatomy.loaders_volume import read_label_volume

    (tmp_path / "big.raw").write_bytes(b"\0" * 64)
    (tmp_path / "big.nhdr").write_text(
        "NRRD0004\ntype: short\ndimension: 3\nsizes: 5000 5000 5000\nencoding: raw\nendian: little\n"
        "space: left-posterior-superior\nspace directions: (1,0,0) (0,1,0) (0,0,1)\ndata file: big.raw\n"
    )
    with pytest.raises(EndoNavError, match=r"big.nhdr is too large: 5000 x 5000 x 5000"):
        read_label_volume(tmp_path / "big.nhdr")


def test_a_mesh_directory_on_a_too_fine_grid_is_refused(tmp_path, synth):
    from endonav.anatomy.loaders_mesh import load_mesh_dir

    for key, mesh in synth.meshes.items():
        mesh.export(str(tmp_path / f"{key}.stl"))
    with pytest.raises(EndoNavError, match=r"0.01 mm grid of .* is too large.*larger --voxel-mm"):
        load_mesh_dir(tmp_path, voxel_mm=0.01, units="mm")


# ------------------------------------------------------------------ row 10: damaged headers, bad --out
def corrupt_variants(tmp_path, synth):
    good = tmp_path / "good.nii"
    nib.save(nib.Nifti1Image(synth.labels, synth.affine), str(good))
    raw = bytearray(good.read_bytes())
    bad_type = bytearray(raw)
    bad_type[70:72] = np.int16(77).tobytes()  # datatype code that does not exist
    neg_dim = bytearray(raw)
    neg_dim[42:44] = np.int16(-5).tobytes()  # dim[1] < 0
    return {
        "bad_type.nii": bytes(bad_type),
        "neg_dim.nii": bytes(neg_dim),
        "short.nii": bytes(raw[:100]),
        "garbage.nii.gz": b"not a gzip file at all" * 10,
        "no_data.nii": bytes(raw[:400]),
    }


def test_corrupt_nifti_headers_give_one_line_errors_naming_the_file(capsys, tmp_path, synth, seg):
    for name, data in corrupt_variants(tmp_path, synth).items():
        vol = tmp_path / name
        vol.write_bytes(data)
        rc, _, err = run(capsys, "info", "--head", vol, "--labelmap", seg[1])
        one_line_error(rc, err, name)
        assert "corrupt" in err, err


def test_a_saved_head_with_a_corrupt_volume_header(capsys, tmp_path, synth):
    out = save_head(synth, tmp_path / "head")
    variants = corrupt_variants(tmp_path, synth)
    (out / "labels.nii.gz").write_bytes(gzip.compress(variants["bad_type.nii"]))
    rc, _, err = run(capsys, "info", "--head", out)
    one_line_error(rc, err, "labels.nii.gz", "corrupt")


@pytest.mark.parametrize("argv, fragment", [
    (["phantom", "--out", "{t}/afile/sub"], "afile is a file, not a folder"),
    (["phantom", "--out", "{t}/afile"], "is a file; expected a folder"),
    (["load", "--labels", "{seg}", "--labelmap", "{map}", "--out", "{t}/afile/sub"], "afile is a file"),
    (["load", "--labels", "{seg}", "--labelmap", "{map}", "--out", "/proc/endonav-head"], "cannot write in /proc"),
    (["render-anatomy", "--head", "demo", "--out", "{t}/afile/a.png"], "afile is a file, not a folder"),
    (["render-anatomy", "--head", "demo", "--out", "/proc/a.png"], "cannot write in /proc"),
    (["render-anatomy", "--head", "demo", "--out", "{t}"], "must end in .png"),
    (["render-anatomy", "--head", "demo", "--out", "{t}/dir.png"], "is a folder; expected a file name"),
])
def test_unwritable_out_is_reported_before_the_work(capsys, tmp_path, monkeypatch, seg, argv, fragment):
    import endonav.anatomy.commands as commands

    (tmp_path / "afile").write_text("a file")
    (tmp_path / "dir.png").mkdir()
    monkeypatch.setattr(commands, "load_head_for_cli", lambda *a, **k: pytest.fail("the head was loaded first"))
    rc, _, err = run(capsys, *[a.format(t=tmp_path, seg=seg[0], map=seg[1]) for a in argv])
    one_line_error(rc, err, fragment)
