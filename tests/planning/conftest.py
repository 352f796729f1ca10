"""Planning fixtures: the synthetic tube nose (always) and phantom heads (when available)."""

from __future__ import annotations

import pytest

from endonav.endoscope.scope import Endoscope

from .synthetic import tube_nose


@pytest.fixture(scope="session")
def tube():
    a = tube_nose()
    a.sdf, a.wall  # build caches once
    return a


@pytest.fixture(scope="session")
def scope0():
    return Endoscope(diameter_mm=4.0, optics_deg=0.0)


D_MIN = 2.5  # 4 mm scope radius + 0.5 mm margin
