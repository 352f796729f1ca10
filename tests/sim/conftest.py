"""Sim test fixtures: reuse the cached robot objects of tests/robot."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "robot"))

import robot_cases  # noqa: E402


@pytest.fixture(scope="session")
def setup():
    return robot_cases.placed()[0]


@pytest.fixture(scope="session")
def robot():
    """The Panda at the world origin (far from the head)."""
    return robot_cases.robot()
