"""Fixtures of the command tests (the corpus helper lives next to them)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="session")
def demo_scene(demo_head):
    """The demo phantom's scene graph (built once)."""
    from endonav.scene.graph import build_scene_graph

    return build_scene_graph(demo_head)
