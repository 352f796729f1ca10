"""Sim test fixtures: reuse the cached robot objects of tests/robot."""

from __future__ import annotations

import pytest

from tests.robot import robot_cases


@pytest.fixture(scope="session")
def setup():
    return robot_cases.placed()[0]


@pytest.fixture(scope="session")
def robot():
    """The Panda at the world origin (far from the head)."""
    return robot_cases.robot()
