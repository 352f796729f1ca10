"""Legs planned ahead on a second core: the same plan as in line, each outcome where the caller looks for it.

The child is a real forked process; the legs of the first tests are stand-ins (strings) so the walk's
bookkeeping can be followed exactly, the last test plans the demo head's nasal-cavity pass both ways.
"""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np
import pytest

from endonav.access.context import side_context
from endonav.endoscope.catalogue import scope_from_spec
from endonav.errors import EndoNavError
from endonav.exam.protocol import load_protocol
from endonav.exam.run import ExamConfig, Examination
from endonav.planning.legs_ahead import LEGS_AHEAD_MIN_STOPS, LegsAhead, legs_ahead_possible
from endonav.planning.planner import PlannerConfig
from tests.conftest import phantom_head

pytestmark = pytest.mark.skipif(not legs_ahead_possible(), reason="needs fork and two CPUs")


def _eventually(take, a, b, timeout_s: float = 10.0):
    """``take(a, b)`` once the child has answered it (None until then)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = take(a, b)
        if got is not None:
            return got
        time.sleep(0.01)
    raise AssertionError(f"no answer for the leg {a} -> {b}")


def _leg(a, b):
    if (a, b) == (1, 2):
        raise EndoNavError("no way from 1 into 2")
    if (a, b) == (3, 4):
        raise RuntimeError("a bug, not a planning outcome")
    return f"{a}->{b}"


def test_the_child_walks_the_stops_as_the_caller_does():
    with LegsAhead(_leg, 6, optional={2}) as ahead:
        ahead.at(-1, [])
        assert _eventually(ahead.take, -1, 0) == ("-1->0", None)
        ahead.at(0, [0])
        assert _eventually(ahead.take, 0, 1) == ("0->1", None)
        ahead.at(1, [0, 1])
        leg, error = _eventually(ahead.take, 1, 2)
        assert leg is None and isinstance(error, EndoNavError) and str(error) == "no way from 1 into 2"
        ahead.at(2, [0, 1])  # stop 2 is optional: left out, the next leg starts at stop 1
        assert _eventually(ahead.take, 1, 3) == ("1->3", None)
        assert ahead.take(2, 3) is None  # never planned: the walk left stop 2 out
        ahead.at(3, [0, 1, 3])
        # Not a planning outcome: the child sends nothing usable and waits for the caller, who plans it.
        time.sleep(0.2)
        assert ahead.take(3, 4) is None
        ahead.at(4, [0, 1, 3, 4])  # the caller planned 3 -> 4 itself: the child goes on from there
        assert _eventually(ahead.take, 4, 5) == ("4->5", None)
        assert ahead.taken == 4


def test_the_child_starts_again_where_the_caller_went_another_way():
    with LegsAhead(_leg, 6) as ahead:
        ahead.at(-1, [])
        assert _eventually(ahead.take, -1, 0) == ("-1->0", None)
        # The caller left stop 0 out (its arm could not follow the leg, which the child cannot know).
        ahead.at(0, [])
        assert _eventually(ahead.take, -1, 1) == ("-1->1", None)
        ahead.at(1, [1])
        assert _eventually(ahead.take, 1, 2) is not None  # (its failure, stop 2 not being optional here)


def _dies_at_3(a, b):
    if b == 3:
        os._exit(3)
    return f"{a}->{b}"


def test_a_child_that_dies_leaves_the_rest_to_the_caller():
    with LegsAhead(_dies_at_3, 6) as ahead:
        ahead.at(-1, [])
        assert _eventually(ahead.take, -1, 0) == ("-1->0", None)
        ahead._child.join(timeout=10.0)
        assert not ahead._child.is_alive()
        ahead.at(2, [0, 1, 2])
        assert ahead.take(2, 3) is None  # answered at once: nothing to wait for
    ahead.close()  # a second close does nothing


def test_the_demo_pass_is_the_same_planned_ahead_and_in_line(monkeypatch):
    """The nasal-cavity pass of the demo head's left side, with the arm and the 30° scope, from the same
    knowledge of the shafts: the same poses and joints bit for bit, and most legs came from the child."""
    head = phantom_head(0)
    exam = Examination(head, "phantom:0", tempfile.mkdtemp(), ("left",), load_protocol(),
                       scope=scope_from_spec("4.0/30"),
                       config=ExamConfig(upper_bound=False, save_frames=0, view_search="light"),
                       warn=lambda m: None, bound_in_background=False)
    exam.prepare("left")
    first = load_protocol().passes[0]
    taken = []
    close = LegsAhead.close

    def counting_close(self):
        if not self._receive.closed:
            taken.append(self.taken)
        close(self)

    monkeypatch.setattr(LegsAhead, "close", counting_close)
    # Both from the same knowledge of the nodes' shafts (a pass keeps what its legs found, for the next)
    ctx = side_context(exam.plan_anatomy, "left", exam.scope, PlannerConfig().clearance_mm(exam.scope))
    known = ctx.shaft_knowledge()
    _, _, ahead, _ = exam.plan_pass("left", first)
    assert ctx.restore_shaft_knowledge(known)  # the pass kept what its legs found
    exam.legs_ahead = False
    _, _, in_line, _ = exam.plan_pass("left", first)
    n_stops = len(ahead.legs)
    assert n_stops >= LEGS_AHEAD_MIN_STOPS and len(taken) == 1
    assert taken[0] >= n_stops // 2, (taken, n_stops)
    assert ahead.names == in_line.names and ahead.skipped == in_line.skipped
    frames = [np.array([p.world_T_tip for p in plan.trajectory.poses]) for plan in (ahead, in_line)]
    assert np.array_equal(*frames)
    assert np.array_equal(ahead.joints.q, in_line.joints.q)
    assert ahead.safety.to_json() == in_line.safety.to_json()


def _slow_leg(a, b):
    time.sleep(0.05)
    if (a, b) == (5, 6):
        raise EndoNavError("no way from 5 into 6")
    return f"{a}->{b} in {os.getpid()}"


def test_a_caller_that_catches_up_plans_legs_from_the_end_and_the_child_takes_its_outcomes():
    """Geometry (50 ms a leg) slower than the arm (10 ms a leg, after 200 ms for the entry): the caller catches
    the child up, plans the last legs itself while it would wait, and the child, reaching them, goes on with the
    caller's outcomes (the failure into stop 6 included: stop 6 is optional, so the leg into 7 starts at 5)."""
    n = 12
    with LegsAhead(_slow_leg, n, optional={6}) as ahead:
        reached, planners = [], set()
        time.sleep(0.2)  # the arm takes the entry
        for b in range(n):
            a = reached[-1] if reached else -1
            ahead.at(b - 1, reached)
            got = ahead.take(a, b)
            leg, error = got if got is not None else (None, None)
            if got is None:  # the caller plans it itself, as the pass does
                try:
                    leg = _slow_leg(a, b)
                except EndoNavError as exc:
                    error = exc
            if error is not None:
                assert (a, b) == (5, 6) and b in {6}
                continue
            assert leg.startswith(f"{a}->{b} in ")
            planners.add(leg.rsplit(" ", 1)[1])
            reached.append(b)
            time.sleep(0.01)  # the arm follows the leg
        assert reached == [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11]
        assert planners == {str(os.getpid()), str(ahead._child.pid)}  # both planned legs
        assert ahead._child.exitcode is None  # and the child is still there, not dead of an error
        assert ahead.taken >= n - 3
