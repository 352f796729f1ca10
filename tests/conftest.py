"""Shared fixtures: heads are generated once per session (phantoms are seeded)."""

from __future__ import annotations

import functools

import pytest

from endonav.hugepages import no_hugepages_by_default

no_hugepages_by_default()  # as the command line: before NumPy is imported (endonav.hugepages)


@functools.lru_cache(maxsize=16)
def phantom_head(seed: int):
    """The seeded phantom head (cached for the whole test session).

    Loaded as ``--head phantom:SEED`` loads it (:func:`endonav.anatomy.head.phantom_head`: the disk cache,
    which round-trips the generator exactly), so the command-line tests that run in this process get the
    same object, and what a side's preparation computed on it, as the tests that take it from here.
    """
    from endonav.anatomy.head import phantom_head as load_phantom

    return load_phantom(seed)


@pytest.fixture(scope="session")
def demo_head():
    """The built-in demo head (phantom seed 0)."""
    return phantom_head(0)


@functools.lru_cache(maxsize=16)
def planning_head(seed: int):
    """The seeded phantom as the planner sees it: its tissue view under the default safety model.

    Planning stages (free space, shafts, viewpoints, passes) test on this; rendering, layers and the
    independent checks on the real head (``phantom_head``), which the view remembers as ``tissue_of``.
    """
    from endonav.access.tissue import tissue_view
    from endonav.anatomy.contact import DEFAULT_SAFETY

    return tissue_view(phantom_head(seed), DEFAULT_SAFETY)


@pytest.fixture(scope="session")
def demo_planning():
    """The demo head's tissue view (see :func:`planning_head`)."""
    return planning_head(0)
