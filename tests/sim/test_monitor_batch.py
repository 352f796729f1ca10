"""Execution in blocks (SafetyMonitor.check_steps) logs exactly what checking one step at a time logs.

The reference is the execution loop as it ran before blocks: forward kinematics of one step, then
:meth:`SafetyMonitor.check`, stopping at the first violation. Every comparison is exact (bit-identical
arrays, equal violations, equal contact statistics and contact points).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from tests.robot import robot_cases
from tests.sim.test_monitor_tissue import SCOPE, _pose, _tube

from endonav.anatomy.contact import DEFAULT_SAFETY
from endonav.endoscope.scope import Endoscope
from endonav.robot.ik import solve_trajectory
from endonav.robot.model import forward_kinematics_mm
from endonav.robot.timing import JointTrajectory, time_parameterize
from endonav.sim import monitor as monitor_module
from endonav.sim.execute import BLOCK_STEPS, ExecutionLog, control_times, execute
from endonav.sim.monitor import SafetyLimits, SafetyMonitor
from endonav.sim.run import densify


def _stepwise(setup, trajectory: JointTrajectory, monitor: SafetyMonitor) -> ExecutionLog:
    """The reference: one control step at a time, FK and :meth:`SafetyMonitor.check` per step."""
    times = control_times(trajectory.duration, 100.0)
    q, qd = (np.atleast_2d(x) for x in trajectory.sample(times))
    data = setup.model.createData()
    tips = np.empty((len(times), 4, 4))
    stop, last = None, len(times) - 1
    for k in range(len(times)):
        tips[k] = forward_kinematics_mm(setup, q[k], data)
        stop = monitor.check(k, float(times[k]), q[k], tips[k], qd[k])
        if stop is not None:
            last = k
            break
    sl = slice(0, last + 1)
    contact = monitor.contact_points() if monitor.tissue else None
    return ExecutionLog("", "", times[sl], q[sl], qd[sl], tips[sl], 0.0, 100.0, trajectory.duration, stop, contact)


def _assert_same(ref: ExecutionLog, ref_monitor: SafetyMonitor, log: ExecutionLog, monitor: SafetyMonitor) -> None:
    for k in ("times", "q", "qd", "world_T_tip_mm"):
        assert np.array_equal(getattr(log, k), getattr(ref, k)), k
    assert log.stop == ref.stop  # step, time, check, value, limit, detail and point
    assert log.to_json() == ref.to_json()
    assert monitor.tissue == ref_monitor.tissue
    if monitor.tissue:
        assert monitor.contact_stats() == ref_monitor.contact_stats()
        a, b = log.contact, ref.contact
        assert a.structures == b.structures and len(a) == len(b)
        for k in a.ARRAYS:
            assert np.array_equal(getattr(a, k), getattr(b, k)), k


def _monitor(setup, anatomy, side="left", scope=None, **kw) -> SafetyMonitor:
    return SafetyMonitor(anatomy, side, scope or Endoscope(), setup.q_lower, setup.q_upper, setup.velocity_limit,
                         setup.joint_names, SafetyLimits(), **kw)


@pytest.fixture(scope="module")
def pressed_run(setup):
    """The demo head's left insertion step by step, monitored in tissue mode (it touches mucosa all along)."""
    mon = _monitor(setup, robot_cases.planning_head(0))
    return _stepwise(setup, robot_cases.timed("left"), mon), mon


@pytest.mark.parametrize("block", [BLOCK_STEPS, 37])
def test_a_clean_run_in_tissue_mode_logs_the_same_in_blocks(setup, pressed_run, block):
    ref, ref_mon = pressed_run
    assert ref.completed and ref_mon.contact_stats()["steps_in_contact"] > 1000 and len(ref.contact) > 50
    mon = _monitor(setup, robot_cases.planning_head(0))
    log = execute(setup, robot_cases.timed("left"), mon, block_steps=block)
    assert len(log.times) % block  # the last block is a partial one
    _assert_same(ref, ref_mon, log, mon)


def test_blocks_of_any_size_and_single_checks_interleave(setup, pressed_run):
    # the monitor's state (running extremes, the previous step's tip and contact, buffered presses)
    # carries across blocks of irregular size and across check() calls in between
    ref, ref_mon = pressed_run
    mon = _monitor(setup, robot_cases.planning_head(0))
    n = len(ref.times)
    a, sizes = 0, itertools.cycle([1, 2, 200, 5, 64, 3, 129])
    while a < n:
        b = min(a + next(sizes), n)
        if b - a == 1:
            assert mon.check(a, float(ref.times[a]), ref.q[a], ref.world_T_tip_mm[a], ref.qd[a]) is None
        else:
            assert mon.check_steps(np.arange(a, b), ref.times[a:b], ref.q[a:b], ref.world_T_tip_mm[a:b],
                                   ref.qd[a:b]) is None
        a = b
    assert mon.contact_stats() == ref_mon.contact_stats()
    c = mon.contact_points()
    for k in c.ARRAYS:
        assert np.array_equal(getattr(c, k), getattr(ref.contact, k)), k
    assert mon.check_steps(np.zeros(0, int), np.zeros(0), np.zeros((0, 7)), np.zeros((0, 4, 4))) is None


def test_an_injected_push_stops_at_the_same_step_mid_block(setup):
    # the tube nose on the demo head's left nostril, the scope pushed 2 mm sideways into the septum at depth
    head, T = _tube(2.0, 3.0)
    poses = [_pose(T, y) for y in (5.0, -10.0, -20.0)] + [_pose(T, -20.0, x=2.0)]
    traj = time_parameterize(setup, solve_trajectory(setup, densify(poses)[0]).q)
    ref_mon = _monitor(setup, head, scope=SCOPE, safety_model=DEFAULT_SAFETY)
    ref = _stepwise(setup, traj, ref_mon)
    stop = ref.stop
    assert stop is not None and stop.check == "indentation" and stop.step == len(ref.times) - 1
    assert ref_mon.contact_stats()["steps"] == stop.step + 1 and ref_mon.contact_stats()["steps_in_contact"] > 0
    # blocks that put the breach neither first nor last in its block, nor in the first block
    blocks = [b for b in (64, 100, 128, 150, 200, 256) if 0 < stop.step % b < b - 1 and stop.step >= b]
    assert len(blocks) >= 2
    for block in blocks[:2]:
        mon = _monitor(setup, head, scope=SCOPE, safety_model=DEFAULT_SAFETY)
        log = execute(setup, traj, mon, block_steps=block)
        _assert_same(ref, ref_mon, log, mon)


def test_a_clearance_stop_of_the_plain_monitor_is_the_same_in_blocks(setup):
    # no tissue model: the insertion is stopped where the floor passage narrows past the valve; the tip
    # starts outside the nose (face checks) and enters through the nostril (rim checks)
    traj = robot_cases.timed("right")
    ref_mon = _monitor(setup, robot_cases.phantom_head(0), "right")
    ref = _stepwise(setup, traj, ref_mon)
    assert ref.stop is not None and ref.stop.check == "shaft_clearance" and not ref_mon.tissue
    block = 64
    assert 0 < ref.stop.step % block < block - 1
    mon = _monitor(setup, robot_cases.phantom_head(0), "right")
    _assert_same(ref, ref_mon, execute(setup, traj, mon, block_steps=block), mon)


def test_a_joint_limit_stop_is_the_same_in_blocks(robot):
    times = np.arange(0, 1001) * 0.01
    q = np.tile(robot.q_home, (len(times), 1))
    q[:, 0] = robot.q_upper[0] - 0.0505 + 0.01 * times  # crosses the limit at t = 5.05 s, step 506
    qd = np.zeros_like(q)
    qd[:, 0] = 0.01
    traj = JointTrajectory(times, q, qd, tuple(robot.joint_names))
    ref_mon = _monitor(robot, robot_cases.phantom_head(0))
    ref = _stepwise(robot, traj, ref_mon)
    assert ref.stop.check == "joint_limit" and ref.stop.step == 506
    mon = _monitor(robot, robot_cases.phantom_head(0))
    _assert_same(ref, ref_mon, execute(robot, traj, mon), mon)  # 506 = 3 · 128 + 122


def test_row_dots_and_cell_groups_are_those_of_the_step_by_step_code():
    # what bit-identity rests on: the batched dot is the 1-D one (a written-out sum is not), and the
    # integer cell key groups the pressed samples as the row-wise unique does
    rng = np.random.default_rng(3)
    a = rng.normal(size=(20_000, 3)) * rng.uniform(1.0, 300.0, (20_000, 1))
    b = rng.normal(size=(20_000, 3))
    assert np.array_equal(monitor_module._rowdot(a, b), [x @ y for x, y in zip(a, b)])
    assert np.array_equal(monitor_module._rowdot(a, b[0]), [x @ b[0] for x in a])
    assert np.array_equal(monitor_module._rownorm(a), [np.linalg.norm(x) for x in a])
    cell = np.floor(a / monitor_module.AXIS_CELL_MM).astype(np.int64) // 50  # repeated cells, negative ones
    expected = np.unique(cell, axis=0, return_inverse=True)[1].ravel()
    assert len(np.unique(expected)) < len(cell) and np.array_equal(monitor_module._cell_groups(cell), expected)
