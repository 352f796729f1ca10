"""The Panda with a motorized scope-roll adapter: an 8th joint coaxial with the scope shaft."""

import dataclasses
import json

import numpy as np
import pinocchio as pin
import pytest

from endonav.errors import EndoNavError
from endonav.robot.ik import UnreachablePose, solve_ik_cold, solve_trajectory
from endonav.robot.model import (
    ARMS, PANDA_ACCELERATION_LIMITS, PANDA_READY, ROLL_ADAPTER_LIMITS, ROLL_JOINT, ROLL_LINK,
    base_m_to_world_pose, load_arm, load_robot, panda_urdf_path, roll_adapter_urdf)
from tests.robot import robot_cases

#: A bare-Panda configuration with joint 7 at 2.7 rad (its limit is 2.8973) and the flange at 99 % of
#: the arm's reach: stretched out, the other joints can hardly turn the scope about its shaft.
Q_STRETCHED = np.array([1.042, 1.231, 0.837, -0.368, 0.096, 2.22, 2.7])


@pytest.fixture(scope="module")
def bare():
    return robot_cases.robot()


@pytest.fixture(scope="module")
def rolled():
    return load_arm("panda+roll")


def _tip(setup, q) -> pin.SE3:
    data = setup.model.createData()
    pin.framesForwardKinematics(setup.model, data, np.asarray(q, dtype=float))
    return data.oMf[setup.tip_frame_id].copy()


def _roll(a_rad: float) -> pin.SE3:
    """A turn about the tip z axis, the shaft."""
    return pin.SE3(pin.utils.rotate("z", a_rad), np.zeros(3))


def test_adapter_is_an_eighth_joint_with_the_documented_limits(rolled):
    m = rolled.model
    assert m.nq == m.nv == 8
    assert rolled.joint_names == [f"panda_joint{i}" for i in range(1, 8)] + [ROLL_JOINT]
    assert m.names[m.njoints - 1] == "scope_roll"
    assert np.isclose(rolled.q_lower[-1], np.deg2rad(ROLL_ADAPTER_LIMITS["lower_deg"]))
    assert np.isclose(rolled.q_upper[-1], np.deg2rad(ROLL_ADAPTER_LIMITS["upper_deg"]))
    assert np.isclose(rolled.q_lower[-1], -np.pi) and np.isclose(rolled.q_upper[-1], np.pi)
    assert np.isclose(rolled.velocity_limit[-1], ROLL_ADAPTER_LIMITS["velocity_rad_s"])
    assert np.isclose(m.effortLimit[-1], ROLL_ADAPTER_LIMITS["effort_nm"])
    assert np.allclose(rolled.acceleration_limit,
                       np.append(PANDA_ACCELERATION_LIMITS, ROLL_ADAPTER_LIMITS["acceleration_rad_s2"]))
    assert np.array_equal(rolled.q_home, np.append(PANDA_READY, 0.0))
    assert rolled.flange_frame == ROLL_LINK == "scope_roll_link"
    assert rolled.urdf == f"{panda_urdf_path()} + scope roll adapter"
    # the Panda joints are untouched
    bare = load_arm("panda")
    assert np.array_equal(rolled.q_lower[:7], bare.q_lower) and np.array_equal(rolled.q_upper[:7], bare.q_upper)
    assert np.array_equal(rolled.velocity_limit[:7], bare.velocity_limit)


def test_arms_and_json(bare, rolled):
    assert ARMS == ("panda", "panda+roll")
    assert bare.arm == "panda" and rolled.arm == "panda+roll"
    d = json.loads(json.dumps(rolled.to_json()))
    assert d["arm"] == "panda+roll" and d["flange_frame"] == "scope_roll_link" and len(d["q_lower"]) == 8
    assert d["joint_names"][-1] == "scope_roll" and len(d["acceleration_limit"]) == 8
    b = bare.to_json()
    assert b["arm"] == "panda" and set(d) == set(b)


def test_roll_adapter_urdf_appends_a_revolute_joint_on_the_flange():
    text = panda_urdf_path().read_text()
    out = roll_adapter_urdf(text, lower_deg=-90, upper_deg=45, velocity_rad_s=1.0, effort=3.0)
    assert out.startswith(text[:text.rfind("</robot>")]) and out.rstrip().endswith("</robot>")
    m = pin.buildModelFromXML(out)
    j = m.getJointId("scope_roll")
    assert m.parents[j] == m.getJointId("panda_joint7")  # panda_link8 is fixed on joint 7
    assert np.allclose([m.lowerPositionLimit[m.idx_qs[j]], m.upperPositionLimit[m.idx_qs[j]]],
                       np.deg2rad([-90, 45]))
    assert np.isclose(m.velocityLimit[m.idx_vs[j]], 1.0) and np.isclose(m.effortLimit[m.idx_vs[j]], 3.0)
    with pytest.raises(EndoNavError, match="no link 'nope'"):
        roll_adapter_urdf(text, parent_link="nope")
    with pytest.raises(EndoNavError, match="already has"):
        roll_adapter_urdf(out)
    with pytest.raises(EndoNavError, match="lower < upper"):
        roll_adapter_urdf(text, lower_deg=10, upper_deg=-10)


def test_adapter_rolls_the_tip_about_the_shaft(bare, rolled):
    """FK: Panda joints equal, adapter at angle a == the bare arm's tip turned by a about tip z."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = bare.q_lower + rng.random(7) * (bare.q_upper - bare.q_lower)
        T_bare = _tip(bare, q)
        for a in (-np.pi, -2.0, -0.3, 0.0, 0.7, 2.5, np.pi):
            T = _tip(rolled, np.append(q, a))
            expected = T_bare * _roll(a)
            assert np.abs(T.homogeneous - expected.homogeneous).max() < 1e-9
            assert np.abs(T.translation - T_bare.translation).max() < 1e-9  # the tip stays on the axis
    # and the scope is mounted on the adapter link with the same default mount
    assert np.array_equal(rolled.flange_T_tip_m, bare.flange_T_tip_m)


def test_adapter_reaches_rolls_the_bare_arm_misses(bare, rolled):
    """A shaft pose near the reach boundary, joint 7 near its limit: 20 rolls about the shaft.

    The Panda's joint 7 is coaxial with the shaft and covers 332° of roll; the missing band lies just
    past its limit (here about +10°..+40° from q7 = 2.7 rad). Usually the other joints make up for it,
    but with the arm stretched out they cannot: the bare arm misses the 18° roll, the adapter reaches
    all 20.
    """
    T0 = _tip(bare, Q_STRETCHED)
    rolls = np.deg2rad(np.arange(20) * 18.0)
    bare_ok = [solve_ik_cold(bare, T0 * _roll(a)).converged for a in rolls]
    rolled_res = [solve_ik_cold(rolled, T0 * _roll(a)) for a in rolls]
    assert all(r.converged for r in rolled_res)
    for a, r in zip(rolls, rolled_res):  # converged means on the target; check FK independently
        assert np.abs((_tip(rolled, r.q).actInv(T0 * _roll(a))).homogeneous - np.eye(4)).max() < 1e-4
        assert np.all(r.q >= rolled.q_lower) and np.all(r.q <= rolled.q_upper)
    assert not all(bare_ok), "the adapter should reach a roll the bare arm cannot"
    assert sum(bare_ok) >= 15  # the bare arm is not hopeless: only rolls past joint 7's limit fail
    # The bare arm's miss is joint 7's limit, not the reach: with more travel on joint 7 it gets there.
    missed = rolls[bare_ok.index(False)]
    model = pin.Model(bare.model)
    upper = model.upperPositionLimit.copy()
    upper[6] = 2 * np.pi
    model.upperPositionLimit = upper
    wide = dataclasses.replace(bare, model=model, kinematic_cache={})
    assert solve_ik_cold(wide, T0 * _roll(missed)).converged


def test_trajectory_rolling_170_degrees_from_near_the_joint7_limit(bare, rolled):
    """Turning the image by 170° at a fixed shaft pose, starting with joint 7 at 2.7 rad.

    Along a trajectory the arm cannot wrap joint 7 the other way round; the bare arm's other joints
    run out on the way, the adapter takes the roll.
    """
    q0 = PANDA_READY.copy()
    q0[6] = 2.7
    T0 = _tip(bare, q0)
    poses = [base_m_to_world_pose(bare, T0 * _roll(np.deg2rad(a))) for a in np.linspace(0, 170, 35)]
    with pytest.raises(UnreachablePose):
        solve_trajectory(bare, poses, q_start=q0)
    tr = solve_trajectory(rolled, poses, q_start=np.append(q0, 0.0))
    assert tr.q.shape == (35, 8)
    assert tr.error_mm.max() < 0.01 and tr.error_deg.max() < 0.01
    assert tr.max_joint_step() < 0.2
    for a, q in zip(np.linspace(0, 170, 35), tr.q):
        assert np.abs(_tip(rolled, q).actInv(T0 * _roll(np.deg2rad(a))).homogeneous - np.eye(4)).max() < 1e-4


def test_adapter_arm_follows_the_demo_insertion(setup, rolled):
    """The placed insertion trajectory: the 8-joint arm follows it as the bare arm does."""
    poses = robot_cases.dense_insertion("left")
    tr = solve_trajectory(rolled.with_base(setup.world_T_base_mm), poses)
    assert tr.q.shape == (len(poses), 8)
    assert tr.error_mm.max() < 0.01 and tr.error_deg.max() < 0.01
    assert tr.max_joint_step() < 0.1


def test_bare_arm_is_unchanged(bare):
    again = load_robot(roll_adapter=False)
    assert again.model.nq == 7 and again.flange_frame == "panda_link8" and again.urdf == str(panda_urdf_path())
    assert np.array_equal(load_arm("panda").q_home, PANDA_READY)
    assert np.array_equal(_tip(again, PANDA_READY).homogeneous, _tip(bare, PANDA_READY).homogeneous)


def test_unknown_arm_is_a_user_error():
    with pytest.raises(EndoNavError) as err:
        load_arm("bogus")
    assert str(err.value) == "unknown arm 'bogus'; expected one of panda, panda+roll"
