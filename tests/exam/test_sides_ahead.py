"""A later side's passes run in a second process beside the first side's: the same examination, sooner.

* the records, coverage and progress messages are those of the examination run side after side
  (the wall times aside), and they reach ``exam.json`` in the order of the sides;
* an examination stopped by the first side (a protocol command not understood) keeps no trace of
  the later side's passes run ahead.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from endonav.errors import EndoNavError
from endonav.exam.protocol import ExamPass, Protocol
from endonav.exam.run import ExamConfig, Examination

CONFIG = ExamConfig(upper_bound=False, save_frames=0, extra_views=0, view_search="light")
WALL_TIMES = {"planning_s", "ik_time_s", "time_s", "preparation_s"}


def _without_wall_times(value):
    if isinstance(value, dict):
        return {k: _without_wall_times(v) for k, v in value.items() if k not in WALL_TIMES}
    if isinstance(value, list):
        return [_without_wall_times(v) for v in value]
    return value


def _examine(demo_head, out, protocol, background):
    said = []
    exam = Examination(demo_head, "demo", out, ("left", "right"), protocol, config=CONFIG,
                       progress=said.append, warn=lambda msg: said.append("warning: " + msg),
                       bound_in_background=background)
    return exam, said


def test_the_second_side_run_beside_the_first_is_the_same_examination(tmp_path, demo_head):
    protocol = Protocol("one", (ExamPass("floor", ("inspect the inferior turbinate",)),))
    runs = {}
    for background in (True, False):
        exam, said = _examine(demo_head, tmp_path / str(background), protocol, background)
        state = exam.run()
        runs[background] = (exam, said, state)
    ahead, seq = runs[True], runs[False]
    assert ahead[0]._ahead_sides == {"right"} and seq[0]._ahead_sides == set()
    assert ahead[2]["complete"] and seq[2]["complete"]
    for side in ("left", "right"):
        got, want = ahead[2]["sides"][side], seq[2]["sides"][side]
        assert [p["status"] for p in got["passes"]] == ["done"]
        assert _without_wall_times(got) == _without_wall_times(want)
        assert got["preparation_s"] > 0
        a = np.load(tmp_path / "True" / side / "coverage.npz")
        b = np.load(tmp_path / "False" / side / "coverage.npz")
        assert sorted(a.files) == sorted(b.files) and all(np.array_equal(a[k], b[k]) for k in a.files)
        assert (tmp_path / "True" / side / "pass_1" / "execution.npz").is_file()
    # the messages of the side run ahead are said when its turn comes, in the order of a run side after side
    beside = [m for m in ahead[1] if "second process" in m]
    assert beside == ["right: passes planned and executed in a second process, beside the left side's "
                      "(reported in order)"]
    assert [m for m in ahead[1] if m not in beside] == seq[1]
    assert json.loads((tmp_path / "True" / "exam.json").read_text())["sides"] == ahead[2]["sides"]


def test_an_examination_the_first_side_stops_keeps_nothing_of_the_side_run_ahead(tmp_path, demo_head):
    protocol = Protocol("two", (ExamPass("floor", ("inspect the inferior turbinate",)),
                                ExamPass("dance", ("dance with the inferior turbinate",))))
    written = tmp_path / "right" / "pass_1" / "execution.npz"

    def progress(msg):  # the left side's second pass waits until the child has executed the right's first
        if msg.startswith("left pass 2"):
            t0 = time.monotonic()
            while not written.is_file() and time.monotonic() - t0 < 120:
                time.sleep(0.05)
            assert written.is_file()

    exam = Examination(demo_head, "demo", tmp_path, ("left", "right"), protocol, config=CONFIG, progress=progress,
                       warn=lambda msg: None)
    with pytest.raises(EndoNavError, match="dance"):
        exam.run()
    assert exam._ahead_sides == {"right"}
    state = json.loads((tmp_path / "exam.json").read_text())
    assert [p["status"] for p in state["sides"]["left"]["passes"]] == ["done"]
    assert not state["sides"].get("right", {}).get("passes")
    # the child was ended and what it wrote removed: nothing on disk claims a pass exam.json does not hold
    assert not any(child.is_alive() for _, child, _ in exam._sides_ahead._pipes)
    assert not list((tmp_path / "right").glob("pass_*/*"))
