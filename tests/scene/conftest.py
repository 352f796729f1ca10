"""Scene-stage fixtures: a synthetic head and its scene graph, built once."""

from __future__ import annotations

import pytest

from tests.scene.synthetic import synthetic_head


@pytest.fixture(scope="session")
def synth_head():
    return synthetic_head(shift_mm=1.5)


@pytest.fixture(scope="session")
def synth_graph(synth_head):
    from endonav.scene.graph import build_scene_graph

    return build_scene_graph(synth_head)


@pytest.fixture(scope="session")
def phantom_graphs():
    """Scene graphs of phantom seeds 0–9 (heads from the on-disk phantom cache), built lazily."""
    from endonav.anatomy.head import phantom_head
    from endonav.scene.graph import build_scene_graph

    cache = {}

    def get(seed: int):
        if seed not in cache:
            head = phantom_head(seed)
            cache[seed] = (head, build_scene_graph(head))
        return cache[seed]

    return get
