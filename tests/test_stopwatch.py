"""The stage timer behind the plans' ``timings_s``: laps add up per name, in first-timed order."""

import time

import pytest

from endonav.stopwatch import Stopwatch


def test_laps_add_up_per_stage_in_first_timed_order():
    watch = Stopwatch()
    with watch.lap("astar"):
        time.sleep(0.002)
    with watch.lap("dp"):
        pass
    first = watch.times["astar"]
    with watch.lap("astar"):  # a stage timed in two pieces sums them
        time.sleep(0.002)
    assert list(watch.times) == ["astar", "dp"]
    assert first >= 0.002 and watch.times["astar"] >= first + 0.002
    assert watch.elapsed() >= watch.times["astar"] + watch.times["dp"]


def test_laps_go_into_the_callers_dict():
    times = {"freespace": 1.5}
    watch = Stopwatch(times)
    with watch.lap("safety"):
        pass
    assert watch.times is times and list(times) == ["freespace", "safety"] and times["freespace"] == 1.5


def test_a_lap_left_by_an_exception_adds_nothing():
    watch = Stopwatch()
    with pytest.raises(ValueError), watch.lap("astar"):
        raise ValueError("no path")
    assert watch.times == {}
