"""Robot test fixtures (cached objects live in robot_cases.py, shared with tests/sim)."""

from __future__ import annotations

import pytest
from tests.robot import robot_cases


@pytest.fixture(scope="session")
def robot():
    return robot_cases.robot()


@pytest.fixture(scope="session")
def placed():
    return robot_cases.placed()


@pytest.fixture(scope="session")
def setup(placed):
    return placed[0]
