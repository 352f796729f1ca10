"""Label-volume and mesh-directory loaders on small hand-made heads (real files, real geometry)."""

from __future__ import annotations

import gzip
import json

import nibabel as nib
import nrrd
import numpy as np
import pytest
import trimesh

from endonav.anatomy.labelmaps import nasalseg_by_geometry, parse_labelmap
from endonav.anatomy.loaders_mesh import detect_units, load_mesh_dir
from endonav.anatomy.loaders_volume import load_label_volume, read_label_volume
from endonav.errors import EndoNavError

from . import synthetic as S

LPS = np.diag([-1.0, -1.0, 1.0])


def write_nifti(path, labels, affine, dtype=np.int16):
    nib.save(nib.Nifti1Image(np.asarray(labels, dtype=dtype), affine), str(path))
    return path


def write_nrrd_lps(path, labels, affine_ras, **kw):
    """NRRD in LPS space, as Slicer and NasalSeg write it."""
    header = {
        "space": "left-posterior-superior",
        "space directions": (LPS @ affine_ras[:3, :3]).T,  # rows = axis vectors
        "space origin": LPS @ affine_ras[:3, 3],
    }
    nrrd.write(str(path), np.asarray(labels), header, **kw)
    return path


def dict_map(ids):
    from endonav.anatomy.ontology import parse_structure_key

    out = {}
    for key, i in ids.items():
        s, side = parse_structure_key(key)
        out[str(i)] = {"structure": s, "side": side} if side else {"structure": s}
    return out


@pytest.fixture(scope="module")
def synth():
    labels, affine = S.label_volume(1.0)
    return labels, affine


def check_synthetic(anatomy, labels, affine):
    assert np.array_equal(anatomy.labels, labels)
    assert np.allclose(anatomy.affine, affine)
    assert anatomy.label_table == S.table_for(S.IDS)
    for side, sx in (("left", -1), ("right", 1)):
        n = anatomy.nostrils[side]
        # opening 3 mm behind the cavity front (y = 80), centred on the cavity axis
        assert np.allclose(n.center_mm, [sx * S.CAVITY_X, S.CAVITY_Y[1] - 3.0, S.CAVITY_Z], atol=0.6)
        assert np.allclose(n.normal, [0, 1, 0])
        ext = n.outline_mm.max(0) - n.outline_mm.min(0)
        assert 2 * S.CAVITY_RX - 1 <= ext[0] <= 2 * S.CAVITY_RX + 1.5
        assert 2 * S.CAVITY_RZ - 1 <= ext[2] <= 2 * S.CAVITY_RZ + 1.5
    assert set(anatomy.meshes) == set(S.IDS)
    assert all(m.is_watertight for m in anatomy.meshes.values())
    assert "middle_turbinate_left" in anatomy.source["missing"]
    assert "inferior_turbinate_left" not in anatomy.source["missing"]


def test_nifti_with_dict_labelmap(tmp_path, synth):
    labels, affine = synth
    vol = write_nifti(tmp_path / "seg.nii.gz", labels, affine)
    (tmp_path / "map.json").write_text(json.dumps(dict_map(S.IDS)))
    anatomy = load_label_volume(vol, tmp_path / "map.json")
    check_synthetic(anatomy, labels, affine)
    assert any("missing structures" in w for w in anatomy.source["warnings"])


def test_nrrd_lps_with_list_labelmap_and_sidecar(tmp_path, synth):
    labels, affine = synth
    vol = write_nrrd_lps(tmp_path / "seg.nrrd", labels, affine)
    table = [e.to_json() for e in S.table_for(S.IDS)]
    (tmp_path / "seg.labelmap.json").write_text(json.dumps(table))  # picked up without --labelmap
    anatomy = load_label_volume(vol)
    check_synthetic(anatomy, labels, affine)
    # the left cavity (named in the map) lies at RAS x < 0 after the LPS -> RAS conversion
    assert anatomy.voxel_to_world(np.argwhere(anatomy.mask("nasal_cavity", "left")))[:, 0].max() < 0


def test_detached_nhdr_and_float_labels(tmp_path, synth):
    labels, affine = synth
    vol = write_nrrd_lps(tmp_path / "seg.nhdr", labels.astype(np.float32), affine, detached_header=True)
    (tmp_path / "labelmap.json").write_text(json.dumps({"labels": [e.to_json() for e in S.table_for(S.IDS)]}))
    anatomy = load_label_volume(vol)
    check_synthetic(anatomy, labels, affine)


def test_labelmap_forms_agree():
    a = parse_labelmap(dict_map(S.IDS))
    b = parse_labelmap([e.to_json() for e in S.table_for(S.IDS)])
    c = parse_labelmap({str(i): k for k, i in S.IDS.items()})
    assert a == b == c == S.table_for(S.IDS)


NASALSEG_IDS = {"maxillary_sinus_right": 1, "maxillary_sinus_left": 2, "nasal_cavity_right": 3,
                "nasal_cavity_left": 4, "nasopharynx": 5}
README_ORDER_IDS = {"nasal_cavity_left": 1, "nasal_cavity_right": 2, "nasopharynx": 3,
                    "maxillary_sinus_left": 4, "maxillary_sinus_right": 5}


@pytest.mark.parametrize("ids, reordered", [(NASALSEG_IDS, False), (README_ORDER_IDS, True)])
def test_nasalseg_ids_checked_by_geometry(tmp_path, ids, reordered):
    labels, affine = S.label_volume(1.0, ids=ids, with_sinuses=True)
    affine = affine.copy()
    affine[0, 3] += 30.0  # head off the scanner midline: sides come from the anatomy, not x = 0
    vol = write_nrrd_lps(tmp_path / "P001_seg.nrrd", labels, affine)
    anatomy = load_label_volume(vol, "nasalseg")
    assert {e.key: e.id for e in anatomy.label_table} == ids
    assert anatomy.source["labelmap"] == "nasalseg"
    notes = " ".join(anatomy.source["warnings"])
    assert ("not in the published order" in notes) == reordered
    missing = anatomy.source["missing"]
    for key in ("septum", "inferior_turbinate_left", "middle_turbinate_right", "middle_meatus_left"):
        assert key in missing
    assert "nasal_cavity_left" not in missing
    assert anatomy.nostrils["left"].center_mm[0] < anatomy.nostrils["right"].center_mm[0]
    assert anatomy.nostrils["left"].center_mm[1] == pytest.approx(S.CAVITY_Y[1] - 3.0, abs=0.6)


def test_nasalseg_anisotropic_voxels(tmp_path):
    """NasalSeg's own voxel size (0.586 x 0.586 x 1.5 mm)."""
    labels, affine = S.label_volume((0.586, 0.586, 1.5), ids=NASALSEG_IDS, with_sinuses=True)
    anatomy = load_label_volume(write_nrrd_lps(tmp_path / "P002_seg.nrrd", labels, affine), "nasalseg")
    assert {e.key: e.id for e in anatomy.label_table} == NASALSEG_IDS
    assert np.allclose(anatomy.spacing_mm, [0.586, 0.586, 1.5])
    for side, sx in (("left", -1), ("right", 1)):
        assert np.allclose(anatomy.nostrils[side].center_mm, [sx * S.CAVITY_X, 77.0, S.CAVITY_Z], atol=0.8)
        m = anatomy.meshes[f"nasal_cavity_{side}"]
        assert m.is_watertight and abs(m.volume) == pytest.approx(
            anatomy.mask("nasal_cavity", side).sum() * 0.586 * 0.586 * 1.5, rel=0.1)


def test_nasalseg_autodetected_without_labelmap(tmp_path):
    labels, affine = S.label_volume(1.0, ids=README_ORDER_IDS, with_sinuses=True)
    vol = write_nifti(tmp_path / "case.nii.gz", labels, affine)
    anatomy = load_label_volume(vol)
    assert anatomy.entry("nasal_cavity", "left").id == 1
    assert anatomy.entry("maxillary_sinus", "right").id == 5


def test_nasalseg_geometry_with_a_missing_sinus():
    ids = {k: v for k, v in NASALSEG_IDS.items() if k != "maxillary_sinus_left"}
    labels, affine = S.label_volume(1.0, ids=ids, with_sinuses=True)
    entries, _ = nasalseg_by_geometry(labels, affine)
    assert {e.key: e.id for e in entries} == ids


def test_totalsegmentator_map(tmp_path):
    ids = {"nasal_cavity_right": 14, "nasal_cavity_left": 15, "nasopharynx": 11, "septum": 3}
    labels, affine = S.label_volume(1.0, ids=ids)  # the septum voxels play an unrelated TotalSeg id (3)
    vol = write_nifti(tmp_path / "head_glands_cavities.nii.gz", labels, affine)
    anatomy = load_label_volume(vol, "totalseg")
    assert [e.key for e in anatomy.label_table] == ["nasopharynx", "nasal_cavity_right", "nasal_cavity_left"]
    assert not np.isin(anatomy.labels, [3]).any()  # ids the map does not name become background
    assert "septum" in anatomy.source["missing"]
    assert set(anatomy.nostrils) == {"left", "right"}


# ------------------------------------------------------------------ bad volumes
def test_missing_file(tmp_path):
    with pytest.raises(EndoNavError, match="not found"):
        read_label_volume(tmp_path / "nope.nii.gz")


def test_truncated_nifti(tmp_path, synth):
    vol = write_nifti(tmp_path / "seg.nii.gz", *synth)
    data = vol.read_bytes()
    vol.write_bytes(data[: len(data) // 2])
    with pytest.raises(EndoNavError, match="truncated or corrupt"):
        read_label_volume(vol)


def test_truncated_nrrd(tmp_path, synth):
    vol = write_nrrd_lps(tmp_path / "seg.nrrd", *synth)
    data = vol.read_bytes()
    vol.write_bytes(data[: len(data) - 200])
    with pytest.raises(EndoNavError, match="truncated or corrupt"):
        read_label_volume(vol)


def test_not_3d_integer(tmp_path, synth):
    labels, affine = synth
    four_d = write_nifti(tmp_path / "4d.nii.gz", np.stack([labels, labels], -1), affine)
    with pytest.raises(EndoNavError, match="not a 3-D integer volume"):
        read_label_volume(four_d)
    ct = write_nifti(tmp_path / "ct.nii.gz", labels + 0.25, affine, dtype=np.float32)
    with pytest.raises(EndoNavError, match="not a 3-D integer volume"):
        read_label_volume(ct)
    hu = write_nifti(tmp_path / "hu.nii.gz", labels.astype(np.int16) - 1000, affine)
    with pytest.raises(EndoNavError, match="negative values"):
        read_label_volume(hu)


def test_labelmap_names_ids_not_in_volume(tmp_path, synth):
    vol = write_nifti(tmp_path / "seg.nii.gz", *synth)
    m = dict_map(S.IDS)
    m["9"] = {"structure": "middle_turbinate", "side": "left"}
    (tmp_path / "map.json").write_text(json.dumps(m))
    with pytest.raises(EndoNavError, match=r"ids not in the volume.*9 \(middle_turbinate_left\)"):
        load_label_volume(vol, tmp_path / "map.json")


def test_empty_volume(tmp_path, synth):
    labels, affine = synth
    vol = write_nifti(tmp_path / "seg.nii.gz", np.zeros_like(labels), affine)
    with pytest.raises(EndoNavError, match="empty"):
        load_label_volume(vol, "nasalseg")


def test_unknown_structure_in_labelmap(tmp_path, synth):
    vol = write_nifti(tmp_path / "seg.nii.gz", *synth)
    (tmp_path / "map.json").write_text(json.dumps({"1": {"structure": "superior_turbinate", "side": "left"}}))
    with pytest.raises(EndoNavError, match="unknown structure 'superior_turbinate'"):
        load_label_volume(vol, tmp_path / "map.json")


def test_bad_labelmap_json(tmp_path, synth):
    vol = write_nifti(tmp_path / "seg.nii.gz", *synth)
    (tmp_path / "map.json").write_text('{"1": {"structure": ')
    with pytest.raises(EndoNavError, match="not valid JSON"):
        load_label_volume(vol, tmp_path / "map.json")
    with pytest.raises(EndoNavError, match="label map 'nosuchmap' not found"):
        load_label_volume(vol, "nosuchmap")


def test_no_nostril_found(tmp_path):
    ids = dict(S.IDS)
    labels, affine = S.label_volume(1.0, ids=ids)
    # close the right cavity's front: only a 1-voxel spike reaches the anterior end
    xyz, _ = S.grid(1.0)
    right = labels == ids["nasal_cavity_right"]
    front = xyz[..., 1] > 70
    spike = (np.abs(xyz[..., 0] - S.CAVITY_X) < 0.5) & (np.abs(xyz[..., 2] - S.CAVITY_Z) < 0.5)
    labels[right & front & ~spike] = 0
    vol = write_nifti(tmp_path / "seg.nii.gz", labels, affine)
    (tmp_path / "map.json").write_text(json.dumps(dict_map(ids)))
    with pytest.raises(EndoNavError, match="no nostril found on the right side"):
        load_label_volume(vol, tmp_path / "map.json")
    # and a segmentation with only one cavity
    labels2, _ = S.label_volume(1.0, ids={"nasal_cavity_left": 1, "nasopharynx": 4})
    vol2 = write_nifti(tmp_path / "one.nii.gz", labels2, affine)
    (tmp_path / "one.json").write_text(json.dumps({"1": "nasal_cavity_left", "4": "nasopharynx"}))
    with pytest.raises(EndoNavError, match="no nostril found on the right side: the volume has no right nasal"):
        load_label_volume(vol2, tmp_path / "one.json")


# ------------------------------------------------------------------ mesh directories
@pytest.fixture(scope="module")
def synth_anatomy():
    return S.two_cavity_anatomy(1.0)


def export_dir(anatomy, d, scale=1.0, ext="stl", drop=()):
    d.mkdir(parents=True, exist_ok=True)
    for key, m in anatomy.meshes.items():
        if key in drop:
            continue
        mm = m.copy()
        mm.apply_scale(scale)
        mm.export(str(d / f"{key}.{ext}"))
    return d


@pytest.mark.parametrize("scale, ext, unit", [(1.0, "stl", "mm"), (0.001, "obj", "m"), (0.1, "ply", "cm")])
def test_mesh_dir_units_and_voxelization(tmp_path, synth_anatomy, scale, ext, unit):
    d = export_dir(synth_anatomy, tmp_path / "meshes", scale, ext)
    anatomy = load_mesh_dir(d, voxel_mm=1.0)
    assert anatomy.source["units"] == unit
    for e in anatomy.label_table:
        ref = synth_anatomy.entry(e.structure, e.side).id
        p = anatomy.voxel_to_world(np.argwhere(anatomy.labels == e.id))
        agree = (synth_anatomy.label_at(p) == ref).mean()
        n_ref = (synth_anatomy.labels == ref).sum()
        assert agree > 0.97, e.key
        assert abs(len(p) - n_ref) <= 0.05 * n_ref, e.key
    for side, sx in (("left", -1), ("right", 1)):
        assert np.allclose(anatomy.nostrils[side].center_mm, [sx * S.CAVITY_X, 77.0, S.CAVITY_Z], atol=0.8)
    assert all(m.is_watertight for m in anatomy.meshes.values())
    assert "middle_turbinate_left" in anatomy.source["missing"]


def test_detect_units_ranges():
    assert detect_units(0.12) == "m" and detect_units(9.0) == "cm" and detect_units(110.0) == "mm"
    with pytest.raises(EndoNavError, match="cannot tell the mesh units"):
        detect_units(1.0)


def fan_disk(center, radius, normal_axis=1, n=24):
    """An open disk patch (triangle fan) perpendicular to a world axis."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.zeros((n, 3))
    a, b = [i for i in range(3) if i != normal_axis]
    ring[:, a], ring[:, b] = radius * np.cos(t), radius * np.sin(t)
    verts = np.vstack([[0, 0, 0], ring]) + center
    faces = np.array([[0, 1 + i, 1 + (i + 1) % n] for i in range(n)])
    return trimesh.Trimesh(verts, faces, process=False)


def test_nostril_patch_gives_the_nostril(tmp_path, synth_anatomy):
    d = export_dir(synth_anatomy, tmp_path / "meshes")
    fan_disk([-7.0, 80.0, 20.0], 3.0).export(str(d / "nostril_left.stl"))
    anatomy = load_mesh_dir(d, voxel_mm=1.0)
    n = anatomy.nostrils["left"]
    assert np.allclose(n.center_mm, [-7.0, 80.0, 20.0], atol=0.05)
    assert np.allclose(n.normal, [0, 1, 0], atol=1e-6)  # outward: away from the cavity
    assert np.allclose(np.linalg.norm(n.outline_mm - n.center_mm, axis=1), 3.0, atol=0.05)
    assert anatomy.source["nostrils"]["right"] == "detected from the cavity"
    assert not anatomy.has("nostril", "left")  # an opening, not a volume


def test_closed_nostril_mesh_is_a_vestibule(tmp_path, synth_anatomy):
    d = export_dir(synth_anatomy, tmp_path / "meshes")
    tube = trimesh.creation.cylinder(radius=3.0, segment=[[7.0, 79.0, 22.0], [7.0, 86.0, 22.0]], sections=32)
    tube.export(str(d / "nostril_right.stl"))
    anatomy = load_mesh_dir(d, voxel_mm=1.0)
    assert anatomy.has("nostril", "right") and anatomy.entry("nostril", "right").kind == "air"
    n = anatomy.nostrils["right"]
    # the opening is the vestibule's far end, facing away from the cavity
    assert n.normal @ [0, 1, 0] > 0.95
    assert np.allclose(n.center_mm[[0, 2]], [7.0, 22.0], atol=0.6) and 84.0 <= n.center_mm[1] <= 86.5
    assert 4.0 <= np.ptp(n.outline_mm[:, 0]) <= 7.5


def test_mesh_with_a_small_hole_is_repaired(tmp_path, synth_anatomy):
    d = export_dir(synth_anatomy, tmp_path / "meshes", drop=("septum",))
    m = synth_anatomy.meshes["septum"].copy()
    m.update_faces(np.arange(1, len(m.faces)))  # one triangle missing
    m.export(str(d / "septum.stl"))
    anatomy = load_mesh_dir(d, voxel_mm=1.0)
    assert anatomy.source["repaired"] == ["septum.stl"]
    assert anatomy.mask("septum").sum() > 0.95 * synth_anatomy.mask("septum").sum()


def test_mesh_not_closed_and_not_repairable(tmp_path, synth_anatomy):
    d = export_dir(synth_anatomy, tmp_path / "meshes", drop=("septum",))
    m = synth_anatomy.meshes["septum"].copy()
    m.update_faces(m.triangles_center[:, 1] < 50)  # cut open along half its length
    m.export(str(d / "septum.stl"))
    with pytest.raises(EndoNavError, match="septum.stl is not closed and not repairable"):
        load_mesh_dir(d, voxel_mm=1.0)


def test_mesh_dir_bad_names_and_files(tmp_path, synth_anatomy):
    d = export_dir(synth_anatomy, tmp_path / "meshes")
    (d / "superior_turbinate_left.stl").write_bytes((d / "septum.stl").read_bytes())
    with pytest.raises(EndoNavError, match="unknown structure name 'superior_turbinate_left'"):
        load_mesh_dir(d)
    (d / "superior_turbinate_left.stl").unlink()
    (d / "choana_left.stl").write_bytes(b"")
    with pytest.raises(EndoNavError, match="choana_left.stl is empty"):
        load_mesh_dir(d)
    (d / "choana_left.stl").write_bytes(gzip.compress(b"garbage") * 3)
    with pytest.raises(EndoNavError, match="choana_left.stl"):
        load_mesh_dir(d)


# ------------------------------------------------------------------ the phantom as a user's segmentation
@pytest.fixture(scope="module")
def coarse_phantom(demo_head):
    """The demo phantom at 1 mm (every second voxel), as a user's volume would be."""
    labels = np.ascontiguousarray(demo_head.labels[::2, ::2, ::2])
    affine = demo_head.affine.copy()
    affine[:3, :3] *= 2
    return labels, affine


def test_phantom_volume_with_its_label_table(tmp_path, demo_head, coarse_phantom):
    labels, affine = coarse_phantom
    vol = write_nifti(tmp_path / "phantom.nii.gz", labels, affine)
    (tmp_path / "map.json").write_text(json.dumps({"labels": [e.to_json() for e in demo_head.label_table]}))
    anatomy = load_label_volume(vol, tmp_path / "map.json")
    assert anatomy.label_table == demo_head.label_table and anatomy.source["missing"] == []
    for side, truth in demo_head.nostrils.items():
        n = anatomy.nostrils[side]  # fitted to the vestibule's interface with the exterior air
        assert truth.contains(n.center_mm, margin_mm=1.5)[0]
        assert np.degrees(np.arccos(np.clip(n.normal @ truth.normal, -1, 1))) < 10


def test_phantom_as_nasalseg(tmp_path, demo_head, coarse_phantom):
    """Cavity + meatus + choana + vestibule as one cavity label per side, like a CT segmentation."""
    labels, affine = coarse_phantom
    ns = np.zeros_like(labels)
    for e in demo_head.label_table:
        if e.structure == "nasopharynx":
            ns[labels == e.id] = 5
        elif e.kind == "air" and e.structure != "exterior":
            ns[labels == e.id] = 4 if e.side == "left" else 3
    vol = write_nrrd_lps(tmp_path / "P999_seg.nrrd", ns, affine)
    anatomy = load_label_volume(vol, "nasalseg")
    assert {e.key: e.id for e in anatomy.label_table} == {"nasal_cavity_right": 3, "nasal_cavity_left": 4,
                                                          "nasopharynx": 5}
    assert "middle_turbinate_left" in anatomy.source["missing"] and "septum" in anatomy.source["missing"]
    for side, truth in demo_head.nostrils.items():
        n = anatomy.nostrils[side]
        assert truth.contains(n.center_mm)[0], side  # the detected opening lies in the real naris
        assert np.sign(n.center_mm[0]) == (-1 if side == "left" else 1)
