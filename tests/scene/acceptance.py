"""The issue's anatomical acceptance checks on a scene graph, shared by the synthetic and phantom tests."""

from __future__ import annotations

import re

import numpy as np

from endonav.anatomy.ontology import other_side


def check_acceptance(graph, sides=("left", "right")) -> None:
    for side in sides:
        s = lambda name: graph.structure(name, side)  # noqa: E731
        it, mt = s("inferior_turbinate"), s("middle_turbinate")
        assert it.facing == "septal", (side, it.text)
        assert mt.facing == "septal", (side, mt.text)
        assert mt.location["RF"] < it.location["RF"], (side, mt.location, it.location)
        for name in ("eustachian_tube", "nasopharynx"):
            n = s(name)
            assert n.location["EN"] >= 0.35 and n.location_buckets["EN"].endswith("_nasopharynx"), (side, n.text)
        nostril = s("nostril")
        assert nostril.location["EN"] <= -0.35 and nostril.location_buckets["EN"].endswith("_entry"), nostril.text
        assert s("inferior_meatus").location["RF"] > s("middle_meatus").location["RF"], side


def swap_sides(text: str) -> str:
    return re.sub(r"\b(left|right)\b", lambda m: other_side(m.group(1)), text)


def assert_same_descriptors(a, b, *, mirrored: bool = False, atol: float = 1e-6) -> None:
    """Every descriptor and sentence of graph ``a`` equals ``b``'s (sides swapped when mirrored)."""
    assert set(a.cavities) == set(b.cavities)
    assert len(a.structures) == len(b.structures)
    for n in a.structures:
        side = other_side(n.side) if mirrored else n.side
        m = b.structure(n.structure, side)
        for k in ("EN", "LS", "RF"):
            assert abs(n.location[k] - m.location[k]) < atol, (n.structure, side, k, n.location, m.location)
        assert n.facing == m.facing, (n.structure, side)
        np.testing.assert_allclose(n.span, m.span, atol=atol)
        np.testing.assert_allclose(np.sort(n.radii_mm), np.sort(m.radii_mm), atol=1e-6)
        assert (swap_sides(n.text) if mirrored else n.text) == m.text
    for side, f in a.cavities.items():
        g = b.cavity(other_side(side) if mirrored else side)
        np.testing.assert_allclose(f.radii_mm, g.radii_mm, atol=1e-6)
