"""Shared fixtures: heads are generated once per session (phantoms are seeded)."""

from __future__ import annotations

import functools

import pytest


@functools.lru_cache(maxsize=16)
def phantom_head(seed: int):
    """The seeded phantom head (cached for the whole test session)."""
    from endonav.anatomy.phantom import generate_phantom

    return generate_phantom(seed)


@pytest.fixture(scope="session")
def demo_head():
    """The built-in demo head (phantom seed 0)."""
    return phantom_head(0)
