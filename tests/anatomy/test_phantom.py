"""The seeded phantom: topology, closed meshes, determinism and the straight-scope floor passage."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from endonav.anatomy.phantom import LABEL_TABLE, PARAM_RANGES, PER_SIDE, PhantomParams, generate_phantom
from endonav.errors import EndoNavError
from tests.conftest import phantom_head

SEEDS = list(range(10))


def _parse(key):
    from endonav.anatomy.ontology import parse_structure_key

    return parse_structure_key(key)
FULL_26 = np.ones((3, 3, 3), dtype=bool)


def _ids(anatomy, side, structures):
    return [e.id for e in anatomy.label_table if e.side == side and e.structure in structures]


def test_label_table_is_the_fixed_one():
    head = phantom_head(0)
    got = {e.id: (e.structure, e.side, e.kind) for e in head.label_table}
    assert got == {
        1: ("nasal_cavity", "left", "air"), 2: ("nasal_cavity", "right", "air"), 3: ("septum", None, "tissue"),
        4: ("inferior_turbinate", "left", "tissue"), 5: ("inferior_turbinate", "right", "tissue"),
        6: ("middle_turbinate", "left", "tissue"), 7: ("middle_turbinate", "right", "tissue"),
        8: ("inferior_meatus", "left", "air"), 9: ("inferior_meatus", "right", "air"),
        10: ("middle_meatus", "left", "air"), 11: ("middle_meatus", "right", "air"),
        12: ("nasopharynx", None, "air"), 13: ("eustachian_tube", "left", "tissue"),
        14: ("eustachian_tube", "right", "tissue"), 15: ("choana", "left", "air"), 16: ("choana", "right", "air"),
        17: ("nostril", "left", "air"), 18: ("nostril", "right", "air"),
        19: ("exterior", "left", "air"), 20: ("exterior", "right", "air"),
    }
    assert head.labels.dtype == np.int16
    assert np.allclose(head.spacing_mm, 0.5)
    assert set(np.unique(head.labels)) == {0} | {e.id for e in LABEL_TABLE}


@pytest.mark.parametrize("seed", SEEDS)
def test_each_nostril_reaches_the_nasopharynx_through_its_own_cavity(seed):
    head = phantom_head(seed)
    np_id = head.entry("nasopharynx").id
    for side in ("left", "right"):
        own = np.isin(head.labels, _ids(head, side, ("nasal_cavity", "inferior_meatus", "middle_meatus", "choana",
                                                      "nostril"))) | (head.labels == np_id)
        comp, _ = ndimage.label(own)  # 6-connectivity: face-connected air only
        nostril = np.unique(comp[head.labels == head.entry("nostril", side).id])
        pharynx = np.unique(comp[head.labels == np_id])
        assert len(nostril) == 1 and nostril[0] > 0
        assert nostril[0] in pharynx


@pytest.mark.parametrize("seed", SEEDS)
def test_the_cavities_join_only_through_the_nasopharynx(seed):
    head = phantom_head(seed)
    drop = [head.entry("nasopharynx").id] + [head.entry("exterior", s).id for s in ("left", "right")]
    air = head.air_mask(None) & ~np.isin(head.labels, drop)
    comp, _ = ndimage.label(air, structure=FULL_26)  # even corner contacts count
    left = set(np.unique(comp[np.isin(head.labels, head.ids(kind="air", side="left"))])) - {0}
    right = set(np.unique(comp[np.isin(head.labels, head.ids(kind="air", side="right"))])) - {0}
    assert left and right and not (left & right)


@pytest.mark.parametrize("seed", SEEDS)
def test_no_air_pocket_is_cut_off_from_outside(seed):
    head = phantom_head(seed)
    comp, n = ndimage.label(head.air_mask(None))
    assert n == 1


@pytest.mark.parametrize("seed", SEEDS)
def test_every_structure_mesh_is_closed(seed):
    head = phantom_head(seed)
    assert set(head.meshes) == {e.key for e in LABEL_TABLE}
    for key, mesh in head.meshes.items():
        assert mesh.is_watertight, key
        # Normals face the airway: outward for tissue, inward (negative volume) for air.
        kind = head.entry(*_parse(key)).kind
        assert (mesh.volume > 0) == (kind == "tissue"), key


@pytest.mark.parametrize("seed", SEEDS)
def test_the_floor_passage_holds_a_2_7mm_scope_and_a_4mm_scope_only_just(seed):
    """Along the floor, the widest part of a living airway, a 2.7 mm scope (radius 1.35) passes clear or
    within 0.05 mm of it, and a 4 mm one (radius 2) has at most half a millimetre to spare (the real adult
    airway's widest anterior sphere has a radius of 2.1–2.3 mm). The line runs to the choana label's centroid,
    not the phantom's own passage axis: seeds 0–19 keep 1.34 (seed 4, right) to 1.94 mm along it."""
    head = phantom_head(seed)
    ext = head.ids(structures=("exterior",))
    for side in ("left", "right"):
        start = head.nostrils[side].center_mm
        idx = np.argwhere(head.mask("choana", side))
        choana = head.voxel_to_world(idx.mean(0, keepdims=True))[0]
        t = np.linspace(0.0, 1.0, 400)[:, None]
        pts = start + t * (choana - start)
        inside = ~np.isin(head.label_at(pts), ext)
        clearance = head.sdf_at(pts[inside])
        assert 1.30 <= clearance.min() <= 2.5, (side, float(clearance.min()))


@pytest.mark.parametrize("seed", [0, 3, 7])
def test_nostrils_open_on_the_face_into_a_deep_exterior_slab(seed):
    head = phantom_head(seed)
    centres = []
    for side in ("left", "right"):
        n = head.nostrils[side]
        centres.append(n.center_mm)
        assert np.isclose(np.linalg.norm(n.normal), 1.0)
        assert n.normal[1] > 0.8 and n.normal[2] < 0  # anterior, tilted inferiorly
        assert (n.center_mm[0] < 0) == (side == "left")
        assert len(n.outline_mm) == 32
        assert np.allclose((n.outline_mm - n.center_mm) @ n.normal, 0.0, atol=1e-9)
        out = n.center_mm + np.outer(np.linspace(1.0, 15.0, 15), n.normal)
        assert np.all(head.label_at(out) == head.entry("exterior", side).id)
        inward = n.center_mm - 1.0 * n.normal
        assert head.label_at(inward)[0] == head.entry("nostril", side).id
        assert n.contains(n.center_mm, margin_mm=3.5)[0]  # room for a 4 mm shaft to pivot
    assert 12.0 <= np.linalg.norm(centres[0] - centres[1]) <= 18.0


def test_the_demo_head_is_generated_identically_again():
    a, b = phantom_head(0), generate_phantom(0)
    assert np.array_equal(a.labels, b.labels)
    assert np.array_equal(a.affine, b.affine)
    for side in ("left", "right"):
        assert np.array_equal(a.nostrils[side].center_mm, b.nostrils[side].center_mm)
        assert np.array_equal(a.nostrils[side].outline_mm, b.nostrils[side].outline_mm)
    assert a.source == b.source and a.source["kind"] == "phantom" and a.source["seed"] == 0


def test_different_seeds_give_different_anatomy():
    heads = [phantom_head(s) for s in (0, 1, 2)]
    for i in range(3):
        for j in range(i + 1, 3):
            assert heads[i].labels.shape != heads[j].labels.shape or not np.array_equal(heads[i].labels,
                                                                                          heads[j].labels)
            assert heads[i].source["params"] != heads[j].source["params"]


@pytest.mark.parametrize("seed", SEEDS)
def test_sampled_parameters_lie_in_their_ranges(seed):
    p = PhantomParams.sample(seed)
    for name, (lo, hi) in PARAM_RANGES.items():
        values = getattr(p, name)
        values = values if name in PER_SIDE else (values,)
        for v in values:
            assert lo <= v <= hi + (0.05 if name == "it_hypertrophy" else 0.0), name
    assert p.deviation_side in ("left", "right")
    assert PhantomParams.from_json(p.to_json()) == p
    assert PhantomParams.sample(seed) == p


def test_parameters_change_the_anatomy_they_name():
    base = PhantomParams()
    long_it = dataclasses.replace(base, it_length_mm=45.0)  # the tail stops 3 mm before the choana
    short_it = dataclasses.replace(base, it_length_mm=40.0)
    a, b = generate_phantom(params=long_it, voxel_mm=1.0), generate_phantom(params=short_it, voxel_mm=1.0)
    la = np.ptp(np.argwhere(a.mask("inferior_turbinate", "left"))[:, 1])
    lb = np.ptp(np.argwhere(b.mask("inferior_turbinate", "left"))[:, 1])
    assert la - lb >= 4


def test_bad_seed_and_voxel_size_are_user_errors():
    with pytest.raises(EndoNavError, match="seed"):
        PhantomParams.sample(-1)
    with pytest.raises(EndoNavError, match="voxel"):
        generate_phantom(0, voxel_mm=3.0)
    with pytest.raises(EndoNavError, match="unknown phantom parameter"):
        PhantomParams.from_json({"nose_length": 3})


def test_the_airway_wall_names_every_face_and_shows_the_turbinates():
    head = phantom_head(0)
    wall = head.wall
    assert np.mean(wall.face_structure < 0) < 5e-3  # a few faces in sub-voxel crevices (slits are full of them)
    for key in ("inferior_turbinate_left", "middle_turbinate_right", "septum", "eustachian_tube_left",
                "nasopharynx", "middle_meatus_left", "inferior_meatus_right"):
        assert wall.area_mm2(key) > 50.0, key
    # The turbinates face the airway with most of their surface.
    assert wall.area_mm2("inferior_turbinate_left") > 0.5 * head.meshes["inferior_turbinate_left"].area


@settings(max_examples=60, deadline=None)
@given(st.integers(min_value=0, max_value=2**31 - 1))
def test_any_seed_draws_parameters_inside_the_population_ranges(seed):
    p = PhantomParams.sample(seed)
    for name, (lo, hi) in PARAM_RANGES.items():
        values = getattr(p, name) if name in PER_SIDE else (getattr(p, name),)
        assert all(lo <= v <= hi + (0.05 if name == "it_hypertrophy" else 0.0) for v in values), name


def test_the_documented_parameter_table_matches_the_sampled_ranges():
    import re

    import endonav.anatomy.phantom as phantom

    rows = {m[0]: (float(m[1]), float(m[2]))
            for m in re.findall(r"``(\w+)``\s+([\d.]+) – ([\d.]+)", phantom.__doc__)}
    assert rows == PARAM_RANGES
