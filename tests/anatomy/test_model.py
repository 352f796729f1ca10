"""The anatomy value, ontology, meshing and airway wall on the hand-made two-cavity head."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from endonav.anatomy.meshing import label_meshes, mask_surface
from endonav.anatomy.model import LabelEntry, Nostril
from endonav.anatomy.ontology import STRUCTURES, SIDES, parse_structure_key, structure_info, structure_key
from endonav.errors import EndoNavError

from . import synthetic as S


@pytest.fixture(scope="module")
def head():
    return S.two_cavity_anatomy(1.0)


# ------------------------------------------------------------------ ontology
def test_structure_keys_round_trip():
    for name, info in STRUCTURES.items():
        sides = SIDES if info.sided else (None,)
        for side in sides:
            assert parse_structure_key(structure_key(name, side)) == (name, side)
    assert structure_key("septum", "left") == "septum"  # shared structures ignore a side


def test_ontology_errors():
    with pytest.raises(EndoNavError, match="unknown structure 'superior_turbinate'"):
        structure_info("superior_turbinate")
    with pytest.raises(EndoNavError, match="needs a side"):
        structure_key("middle_turbinate", None)
    with pytest.raises(EndoNavError, match="unknown structure key"):
        parse_structure_key("septum_left")


def test_label_entry_validation():
    e = LabelEntry.from_json({"id": 3, "structure": "middle_turbinate", "side": "left", "kind": "tissue"})
    assert e.key == "middle_turbinate_left" and LabelEntry.from_json(e.to_json()) == e
    with pytest.raises(EndoNavError, match="lacks 'kind'"):
        LabelEntry.from_json({"id": 3, "structure": "septum", "side": None})
    with pytest.raises(EndoNavError, match="not 'air' or 'tissue'"):
        LabelEntry.from_json({"id": 3, "structure": "septum", "side": None, "kind": "bone"})


# ------------------------------------------------------------------ nostril
def test_nostril_contains_with_margin():
    sq = np.array([[-5, 0, -5], [5, 0, -5], [5, 0, 5], [-5, 0, 5]], float)
    n = Nostril("left", np.zeros(3), np.array([0, 2.0, 0]), sq)
    n = Nostril.from_json("left", n.to_json())
    assert np.allclose(n.normal, [0, 1, 0])
    pts = np.array([[0, 0, 0], [4, 3, 0], [4.5, 0, 4.5], [6, 0, 0]], float)
    assert n.contains(pts).tolist() == [True, True, True, False]
    assert n.contains(pts, margin_mm=2.0).tolist() == [True, False, False, False]
    with pytest.raises(EndoNavError, match="malformed"):
        Nostril.from_json("left", {"center_mm": [0, 0]})


# ------------------------------------------------------------------ frames, masks, sdf
_HEAD = S.two_cavity_anatomy(1.0).transformed(np.array(
    [[0.0, -1.0, 0.0, 3.0], [1.0, 0.0, 0.0, -2.0], [0.0, 0.0, 1.0, 7.0], [0.0, 0.0, 0.0, 1.0]]))


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-50, 100, allow_nan=False), min_size=3, max_size=3))
def test_voxel_world_inverse(p):
    assert np.allclose(_HEAD.voxel_to_world(_HEAD.world_to_voxel(np.array(p))), p)


@settings(max_examples=20, deadline=None)
@given(st.floats(-3.0, 3.0), st.floats(-1.5, 1.5), st.floats(0.3, 2.0))
def test_voxel_world_inverse_for_an_oblique_affine(yaw, pitch, scale):
    from scipy.spatial.transform import Rotation

    oblique = S.two_cavity_anatomy(1.0)
    oblique.affine[:3, :3] = Rotation.from_euler("zy", [yaw, pitch]).as_matrix() * np.array([scale, 1.0, 0.7])
    ijk = np.array([[0.0, 0.0, 0.0], [3.5, -2.0, 7.25], [10.0, 20.0, 30.0]])
    assert np.allclose(oblique.world_to_voxel(oblique.voxel_to_world(ijk)), ijk)


def test_label_at_and_masks(head):
    left = [-S.CAVITY_X, 50.0, S.CAVITY_Z + 5]
    right = [S.CAVITY_X, 50.0, S.CAVITY_Z + 5]
    assert head.label_at(np.array([left, right, [0, 50, S.CAVITY_Z], [0, 0, 20], [500, 0, 0]])).tolist() == [
        S.IDS["nasal_cavity_left"], S.IDS["nasal_cavity_right"], S.IDS["septum"], S.IDS["nasopharynx"], 0]
    air_l = head.air_mask("left")
    # the left airway is the left cavity plus the shared nasopharynx, never the right cavity
    assert air_l[head.mask("nasal_cavity", "left")].all() and air_l[head.mask("nasopharynx")].all()
    assert not air_l[head.mask("nasal_cavity", "right")].any()
    assert not head.air_mask(None)[head.mask("septum")].any()
    with pytest.raises(EndoNavError, match="not in this anatomy"):
        head.mask("middle_turbinate", "left")


def test_sdf_is_distance_to_tissue(head):
    # on the cavity axis, the nearest tissue is the medial/lateral wall, 4.5 mm away (at y=75, no turbinate)
    d = head.sdf_at(np.array([[-S.CAVITY_X, 75.0, S.CAVITY_Z], [0.0, 50.0, S.CAVITY_Z]]))
    assert d[0] == pytest.approx(S.CAVITY_RX, abs=0.8)
    assert d[1] < -1.0  # inside the septum
    g = head.sdf_gradient_at(np.array([[-S.CAVITY_X - 2.5, 75.0, S.CAVITY_Z]]))[0]
    assert g[0] > 0.9  # near the lateral wall, free space lies medially (+x for the left cavity)


# ------------------------------------------------------------------ meshes
def test_meshes_are_closed_and_face_the_airway(head):
    for key, m in head.meshes.items():
        s, _ = parse_structure_key(key)
        assert m.is_watertight, key
        # air structures are seen from inside (inward normals, negative volume), tissue from outside
        assert (m.volume < 0) == (STRUCTURES[s].kind == "air"), key
    vox = head.mask("nasal_cavity", "left").sum()
    assert abs(head.meshes["nasal_cavity_left"].volume) == pytest.approx(vox, rel=0.08)


def test_mask_surface_of_a_ball():
    ii, jj, kk = np.mgrid[:40, :40, :40]
    ball = (ii - 20) ** 2 + (jj - 20) ** 2 + (kk - 20) ** 2 <= 10 ** 2
    affine = np.diag([0.5, 0.5, 0.5, 1.0])
    m = mask_surface(ball, affine, faces_air=False)
    assert m.is_watertight and m.volume > 0
    assert m.area == pytest.approx(4 * np.pi * 5.0 ** 2, rel=0.05)
    flipped = mask_surface(ball, np.diag([-0.5, 0.5, 0.5, 1.0]), faces_air=True)  # reflecting affine
    assert flipped.volume < 0
    with pytest.raises(EndoNavError, match="empty label"):
        mask_surface(np.zeros((5, 5, 5), bool), affine, faces_air=False)


def test_label_meshes_on_boxes_equal_full_volume_masks(head):
    """Each label meshed on its find_objects box is the mesh of its whole-volume mask, to the bit."""
    meshes = label_meshes(head.labels, head.affine, head.label_table, step=2)
    assert set(meshes) == set(head.keys())
    for e in head.label_table:
        full = mask_surface(head.labels == e.id, head.affine, faces_air=(e.kind == "air"), step=2)
        assert np.array_equal(meshes[e.key].vertices, full.vertices), e.key
        assert np.array_equal(meshes[e.key].faces, full.faces), e.key


# ------------------------------------------------------------------ mirrored / transformed
def test_mirrored_swaps_sides(head):
    m = head.mirrored()
    assert np.allclose(m.nostrils["left"].center_mm, head.nostrils["right"].center_mm * [-1, 1, 1])
    assert m.entry("nasal_cavity", "left").id == head.entry("nasal_cavity", "right").id
    b0 = head.meshes["inferior_turbinate_right"].bounds
    b1 = m.meshes["inferior_turbinate_left"].bounds
    assert np.allclose(b1[:, 0], -b0[::-1, 0]) and np.allclose(b1[:, 1:], b0[:, 1:])
    # the mirrored left cavity is where the original right one was, in world coordinates
    p = np.array([[S.CAVITY_X, 50.0, S.CAVITY_Z + 5]])
    assert m.label_at(p * [-1, 1, 1])[0] == head.label_at(p)[0] == m.entry("nasal_cavity", "left").id
    assert m.meshes["inferior_turbinate_left"].volume > 0  # still faces the airway


def test_transformed_moves_everything(head):
    T = np.eye(4)
    c, s = np.cos(0.3), np.sin(0.3)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [5, -3, 2]
    t = head.transformed(T)
    p = np.array([[-S.CAVITY_X, 50.0, S.CAVITY_Z + 5]])
    q = p @ T[:3, :3].T + T[:3, 3]
    assert t.label_at(q)[0] == head.label_at(p)[0]
    assert np.allclose(t.nostrils["left"].center_mm, T[:3, :3] @ head.nostrils["left"].center_mm + T[:3, 3])
    assert t.sdf_at(q)[0] == pytest.approx(head.sdf_at(p)[0], abs=1e-4)


# ------------------------------------------------------------------ airway wall
def test_airway_wall_labels_every_face(head):
    w = head.wall
    assert (w.face_structure >= 0).all()
    total = sum(w.area_mm2(k) for k in w.keys)
    assert total == pytest.approx(w.mesh.area, rel=1e-9)
    # the septum is seen from both cavities: its wall area is about two side faces 70 mm x ~32 mm
    assert 2 * 70 * 25 < w.area_mm2("septum") < 2 * 70 * 40
    assert w.area_mm2("inferior_turbinate_left") > 100
    assert w.submesh("septum").area == pytest.approx(w.area_mm2("septum"))


def test_fingerprint_follows_the_labels_and_the_affine():
    a, b = S.two_cavity_anatomy(1.0), S.two_cavity_anatomy(1.0)
    assert a.fingerprint == b.fingerprint and len(a.fingerprint) == 16
    c = S.two_cavity_anatomy(1.0)
    c.labels[tuple(np.array(c.labels.shape) // 2)] += 1  # one voxel relabelled
    assert c.fingerprint != a.fingerprint
    d = S.two_cavity_anatomy(1.0)
    d.affine[0, 3] += 0.5  # the same voxels, moved
    assert d.fingerprint != a.fingerprint


@settings(max_examples=300, deadline=None)
@given(st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False) for _ in range(3)]).filter(
    lambda v: np.linalg.norm(v) > 1e-3))
def test_a_nostril_round_trips_through_json_bit_for_bit(v):
    """A saved head must load exactly as generated: re-normalizing a unit normal can move its last digit."""
    n = np.asarray(v) / np.linalg.norm(v)
    outline = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    a = Nostril("left", np.array([1.5, -2.0, 3.25]), n, outline)
    b = Nostril.from_json("left", a.to_json())
    assert np.array_equal(a.normal, b.normal) and np.array_equal(a.center_mm, b.center_mm)
    assert np.array_equal(a.outline_mm, b.outline_mm)
    scaled = Nostril.from_json("left", {**a.to_json(), "normal": list(3.0 * n)})  # a user's normal: made unit
    assert abs(np.linalg.norm(scaled.normal) - 1.0) < 1e-12
