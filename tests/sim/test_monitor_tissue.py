"""The execution monitor in tissue mode: stops a scope pressed into the wall, counts contact along a run.

The tube nose of tests/anatomy/tissue_tube.py is placed on the demo head's left
nostril, so the Panda placed beside the demo head reaches it.
"""

import json
import re

import numpy as np
import pytest
from tests.anatomy.tissue_tube import NOSTRIL_Y, VESTIBULE_END_Y, placed_like, tissue_view, tube_anatomy
from tests.robot import robot_cases

from endonav.anatomy.contact import DEFAULT_SAFETY
from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import PassInfeasible
from endonav.robot.ik import solve_trajectory
from endonav.robot.timing import time_parameterize
from endonav.sim.execute import execute
from endonav.sim.monitor import SafetyMonitor
from endonav.sim.run import densify, run_pass

SCOPE = Endoscope(diameter_mm=4.0, optics_deg=0.0)
R = SCOPE.radius_mm


def _tube(air_mm, mucosa_mm):
    """The tube on the demo head's left nostril, and its local → world transform."""
    where = placed_like(robot_cases.phantom_head(0).nostrils["left"])
    return tube_anatomy(air_mm, mucosa_mm, where), np.asarray(where).reshape(4, 4)


def _pose(T, y, x=0.0):
    """Tip at local (x, y, 0), shaft through the nostril centre (world frame); outside the nose along −y."""
    tip = T[:3, :3] @ [x, y, 0.0] + T[:3, 3]
    pivot = T[:3, :3] @ [0.0, NOSTRIL_Y, 0.0] + T[:3, 3]
    axis = tip - pivot if y < NOSTRIL_Y - 1.0 else -T[:3, 1]
    return ScopePose.from_axis(tip, axis, T[:3, 2])


def _monitor(head, **kw):
    q = np.full(7, 10.0)
    return SafetyMonitor(head, "left", SCOPE, -q, q, **kw)


def test_a_pose_pressed_2mm_into_the_septum_is_stopped_and_located():
    head, T = _tube(2.0, 3.0)  # a 4 mm lumen: the centred scope barely touches
    mon = _monitor(head, safety_model=DEFAULT_SAFETY)
    assert mon.check_shaft(0, 0.0, _pose(T, -20.0).world_T_tip) is None
    v = mon.check_shaft(1, 0.01, _pose(T, -20.0, x=2.0).world_T_tip)  # tip 2 mm toward the septum (+x)
    assert v is not None and v.check == "indentation" and v.limit == 1.0
    assert v.value == pytest.approx(2.0, abs=0.3)
    local = np.linalg.solve(T, [*v.point_mm, 1.0])[:3]
    assert local[1] == pytest.approx(-20.0, abs=0.6) and local[0] > 1.5  # at the tip, on the septal side
    assert "septum" in v.detail and "indentation" in v.message()
    stats = mon.contact_stats()
    assert stats["steps"] == 2 and stats["max_indentation_mm"] == pytest.approx(v.value)
    assert stats["max_indentation_step"] == 1 and "septum" in stats["structures_touched"]
    json.dumps(mon.to_json())
    # without a model the old clearance check stops the centred pose already
    assert _monitor(head).check_shaft(0, 0.0, _pose(T, -20.0).world_T_tip).check == "shaft_clearance"


def test_a_tissue_view_is_monitored_on_its_base():
    head, T = _tube(2.0, 3.0)
    mon = _monitor(tissue_view(head, DEFAULT_SAFETY))
    assert mon.tissue and mon.anatomy is head
    assert mon.check_shaft(0, 0.0, _pose(T, -20.0, x=2.0).world_T_tip).check == "indentation"


def test_thin_mucosa_stops_on_hard_clearance():
    head, T = _tube(1.5, 0.6)
    v = _monitor(head, safety_model=DEFAULT_SAFETY).check_shaft(0, 0.0, _pose(T, -20.0).world_T_tip)
    assert v is not None and v.check == "hard_clearance" and v.value < v.limit == 0.5


@pytest.fixture(scope="module")
def setup():
    return robot_cases.placed()[0]


def test_an_injected_push_into_the_wall_is_refused_before_it_runs(setup):
    head, T = _tube(2.0, 3.0)
    poses = [_pose(T, y) for y in (5.0, -10.0, -20.0)] + [_pose(T, -20.0, x=2.0)]  # in, then 2 mm sideways
    with pytest.raises(PassInfeasible) as info:
        run_pass(setup, head, poses, "left", name="push", endoscope=SCOPE, safety_model=DEFAULT_SAFETY)
    assert info.value.stage == "execution check" and "indentation" in info.value.reason


def test_the_monitor_stops_an_injected_push_where_it_happens(setup):
    # the same spline executed without the check before it: the monitor stops it on its own
    head, T = _tube(2.0, 3.0)
    poses = [_pose(T, y) for y in (5.0, -10.0, -20.0)] + [_pose(T, -20.0, x=2.0)]
    mon = SafetyMonitor(head, "left", SCOPE, setup.q_lower, setup.q_upper, setup.velocity_limit, setup.joint_names,
                        safety_model=DEFAULT_SAFETY)
    log = execute(setup, time_parameterize(setup, solve_trajectory(setup, densify(poses)[0]).q), mon)
    stop = log.stop
    assert stop is not None and stop.check == "indentation", stop and stop.message()
    assert 1.0 < stop.value < 1.2  # the first step beyond the limit (+ tolerance), not the end of the push
    tip_local = np.linalg.solve(T, [*log.p_tip_mm[-1], 1.0])[:3]
    assert tip_local[1] == pytest.approx(-20.0, abs=0.2) and 0.5 < tip_local[0] < 2.0
    point_local = np.linalg.solve(T, [*stop.point_mm, 1.0])[:3]
    assert np.linalg.norm(point_local - tip_local) < 1.0  # reported at the tip, where it presses
    assert mon.contact_stats()["max_indentation_mm"] == pytest.approx(stop.value)
    assert log.to_json()["stop"]["check"] == "indentation"


def test_contact_statistics_of_a_run_along_the_narrow_tube(setup):
    head, T = _tube(1.5, 1.5)
    depth = 30.0
    poses = [_pose(T, y) for y in (5.0, -10.0, -depth)]
    r = run_pass(setup, head, poses, "left", name="tube", endoscope=SCOPE, safety_model=DEFAULT_SAFETY)
    assert r.completed, r.log.stop and r.log.stop.message()
    c = r.contact
    # in contact from √(r² − 1.4²) before the step into the tube (y = −4.125) to the end of the run
    lead = np.sqrt(R ** 2 - 1.4 ** 2)
    assert c["contact_length_mm"] == pytest.approx(depth + VESTIBULE_END_Y - 0.125 + lead, abs=0.6)
    y_tip = np.linalg.solve(T, np.c_[r.log.p_tip_mm, np.ones(len(r.log.times))].T)[1]
    travel_in_tube = np.abs(np.diff(y_tip))[y_tip[1:] < VESTIBULE_END_Y].sum()
    assert c["contact_length_mm"] == pytest.approx(travel_in_tube + lead, abs=0.6)
    assert 0 < c["contact_time_s"] <= r.log.duration_s and c["steps"] == len(r.log.times)
    assert c["max_indentation_mm"] == pytest.approx(0.5, abs=0.25) and c["min_hard_clearance_mm"] >= 0.5
    assert 0 < c["peak_force_n"] < 2.0 and c["structures_touched"]
    js = json.loads(json.dumps(r.to_json()))
    assert js["contact"] == c and js["safety_model"]["max_force_n"] == 2.0
    # the same run without a model is judged by the clearance limits: refused before it moves
    with pytest.raises(PassInfeasible) as info:
        run_pass(setup, head, poses, "left", name="tube", endoscope=SCOPE)
    assert info.value.stage == "execution check"
    assert re.search(r"clearance \d\.\d\d mm < 2\.00 mm", info.value.reason), info.value.reason  # the radius
    # a plain run that keeps clear of the walls of a wider tube: its record has no contact keys
    wide, T = _tube(3.0, 1.5)
    plain = run_pass(setup, wide, [_pose(T, y) for y in (5.0, -10.0, -depth)], "left", name="tube", endoscope=SCOPE)
    assert plain.completed and "contact" not in plain.to_json() and plain.contact is None
