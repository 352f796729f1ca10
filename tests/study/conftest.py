"""Tiny study settings: one pass of one command, no upper bound, no frames, coarse samples (seconds per head)."""

from __future__ import annotations

import pytest

from endonav.exam.protocol import ExamPass, Protocol
from endonav.exam.run import ExamConfig

# the dense views of their own light search, not the upper bound's (a search of 15-30 s per side)
TINY_CONFIG = ExamConfig(upper_bound=False, save_frames=0, extra_views=0, arm_in_planning=False,
                         sample_spacing_mm=2.0, frame_fps=0.5, view_search="light")
TINY_PROTOCOL = Protocol("tiny", (ExamPass("nasal cavity", ("inspect the inferior turbinate",)),), "test")
SIDES = ("left",)


def tiny(**kw) -> dict:
    """Keyword arguments of :func:`run_cohort` for the tiny settings."""
    return {"config": TINY_CONFIG, "protocol": TINY_PROTOCOL, "sides": SIDES, **kw}


def log_lines(out, kind: str) -> list[list[str]]:
    """``tasks.log`` lines of one kind (``start``, ``end``, ``error``), split into words after the time."""
    path = out / "tasks.log"
    if not path.is_file():
        return []
    return [line.split()[1:] for line in path.read_text().splitlines() if line.split()[1:2] == [kind]]


@pytest.fixture(scope="session")
def broken_head(tmp_path_factory):
    """A folder that looks like a saved head (it has anatomy.json) but fails to load on the worker."""
    d = tmp_path_factory.mktemp("broken") / "broken"
    d.mkdir()
    (d / "anatomy.json").write_text("{}")
    return d
