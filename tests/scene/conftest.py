"""Scene-stage fixtures: a synthetic head and its scene graph, built once."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from synthetic import synthetic_head  # noqa: E402


@pytest.fixture(scope="session")
def synth_head():
    return synthetic_head(shift_mm=1.5)


@pytest.fixture(scope="session")
def synth_graph(synth_head):
    from endonav.scene.graph import build_scene_graph

    return build_scene_graph(synth_head)
