"""Fixtures of the command tests (the corpus helper lives next to them)."""

import pytest


@pytest.fixture(scope="session")
def demo_scene(demo_head):
    """The demo phantom's scene graph (built once)."""
    from endonav.scene.graph import build_scene_graph

    return build_scene_graph(demo_head)
