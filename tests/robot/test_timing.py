"""TOPP-RA timing: sampled trajectories obey tip, angular and joint limits."""

import json

import numpy as np
import pytest
from tests.robot import robot_cases

from endonav.errors import EndoNavError
from endonav.robot.model import forward_kinematics_mm
from endonav.robot.timing import JointTrajectory, SpeedLimits, time_parameterize, tip_speeds


def _rotation_rate_deg(T, dt):
    R = T[:, :3, :3]
    rel = np.einsum("nji,njk->nik", R[:-1], R[1:])
    return np.rad2deg(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))) / dt


@pytest.mark.parametrize("side", ["left", "right"])
def test_sampled_trajectory_respects_every_speed_limit(setup, side):
    traj = robot_cases.timed(side)
    # Sample between the stored samples too (sample() interpolates), at 250 Hz.
    t = np.arange(0.0, traj.duration, 0.004)
    q, qd = traj.sample(t)
    T = forward_kinematics_mm(setup, q)
    v = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1) / 0.004
    w = _rotation_rate_deg(T, 0.004)
    assert v.max() <= 5.0 * 1.01
    assert w.max() <= 10.0 * 1.01
    assert np.all(np.abs(qd) <= setup.velocity_limit * 1.001)
    qdd = np.diff(traj.qd, axis=0) / np.diff(traj.times)[:, None]
    assert np.all(np.abs(qdd) <= setup.acceleration_limit * 1.05)
    assert np.all(traj.q >= setup.q_lower) and np.all(traj.q <= setup.q_upper)


def test_duration_is_set_by_the_tip_and_angular_limits(setup):
    traj = robot_cases.timed("left")
    st = traj.stats
    lower_bound = st["path_length_mm"] / 5.0
    assert traj.duration >= lower_bound
    # translation and roll phases are sequential: about length/v + rotation/ω, little slack
    assert traj.duration <= 1.15 * (st["path_length_mm"] / 5.0 + st["rotation_deg"] / 10.0) + 1.0
    # the tip actually moves at the limit most of the time
    v, _ = tip_speeds(setup, traj.times, traj.q)
    assert np.median(v[v > 0.5]) > 4.5


def test_lower_tip_speed_slows_the_pass_down(setup):
    q = robot_cases.ik_solution("left").q[:60]  # straight insertion part only
    fast = time_parameterize(setup, q, SpeedLimits(tip_mm_s=5.0))
    slow = time_parameterize(setup, q, SpeedLimits(tip_mm_s=2.0))
    assert slow.duration == pytest.approx(fast.duration * 2.5, rel=0.1)
    v, _ = tip_speeds(setup, slow.times, slow.q)
    assert v.max() <= 2.0 * 1.01


def test_starts_and_ends_at_rest_on_the_path(setup):
    q_path = robot_cases.ik_solution("right").q
    traj = robot_cases.timed("right")
    assert np.allclose(traj.qd[0], 0, atol=1e-6) and np.allclose(traj.qd[-1], 0, atol=1e-6)
    assert np.allclose(traj.q[0], q_path[0], atol=1e-6) and np.allclose(traj.q[-1], q_path[-1], atol=1e-9)
    assert np.allclose(np.diff(traj.times), 0.01)


def test_sample_and_json_round_trip():
    traj = robot_cases.timed("left")
    back = JointTrajectory.from_json(json.loads(json.dumps(traj.to_json())))
    q, qd = back.sample(traj.times[100])
    assert np.allclose(q, traj.q[100], atol=1e-6) and np.allclose(qd, traj.qd[100], atol=1e-6)
    q_end, _ = back.sample(1e9)  # clamped
    assert np.allclose(q_end, traj.q[-1], atol=1e-6)
    assert back.duration == pytest.approx(traj.duration)


def test_bad_limits_are_user_errors():
    with pytest.raises(EndoNavError, match="tip_mm_s"):
        SpeedLimits(tip_mm_s=0)
    with pytest.raises(EndoNavError, match="at most 1"):
        SpeedLimits(joint_velocity_scale=1.5)


def test_faster_outside_the_nose_only_outside(setup):
    head = robot_cases.phantom_head(0)
    n = head.nostrils["left"]
    q = robot_cases.ik_solution("left").q[:60]  # from 10 mm outside to ~40 mm inside

    def inside(p):
        return (p - n.center_mm) @ n.normal < 0

    slow = time_parameterize(setup, q, SpeedLimits(tip_mm_s=5.0))
    mixed = time_parameterize(setup, q, SpeedLimits(tip_mm_s=5.0, outside_tip_mm_s=20.0), inside=inside)
    assert mixed.duration < slow.duration - 1.0
    T = forward_kinematics_mm(setup, mixed.q)
    v = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1) / np.diff(mixed.times)
    mid_inside = inside(0.5 * (T[1:, :3, 3] + T[:-1, :3, 3]))
    assert v[mid_inside].max() <= 5.0 * 1.01
    assert v[~mid_inside].max() > 8.0


def test_the_vectorised_timing_is_toppras_constant_acceleration_parametrization():
    # endonav evaluates TOPP-RA's solution for all samples at once; toppra's own ParametrizeConstAccel,
    # one sample at a time, is the reference, on a random path with random limits.
    import toppra
    import toppra.algorithm as algo
    import toppra.constraint as constraint
    from toppra.parametrizer import ParametrizeConstAccel

    from endonav.robot.timing import _ConstAccelTiming

    rng = np.random.default_rng(11)
    path = toppra.SplineInterpolator(np.linspace(0, 1, 6), rng.normal(size=(6, 3)))
    grid = np.linspace(0, 1, 201)
    vel = constraint.JointVelocityConstraint(rng.uniform(0.5, 2.0, 3))
    acc = constraint.JointAccelerationConstraint(rng.uniform(1.0, 5.0, 3))
    instance = algo.TOPPRA([vel, acc], path, gridpoints=grid, parametrizer="ParametrizeConstAccel")
    instance.compute_parameterization(0.0, 0.0)
    data = instance.problem_data
    ours = _ConstAccelTiming(path, data.gridpoints, data.sd_vec)
    ref = ParametrizeConstAccel(path, data.gridpoints, data.sd_vec)
    assert ours.duration == pytest.approx(ref.duration, rel=1e-12) and ours.duration > 0
    t = np.concatenate([np.linspace(0.0, ref.duration, 997), rng.uniform(0.0, ref.duration, 300)])
    for order in (0, 1):
        assert np.abs(ours(t, order) - ref(t, order)).max() < 1e-9
