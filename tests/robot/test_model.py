"""Robot model: Panda from example-robot-data, scope mount, the mm/m boundary."""

import numpy as np
import pinocchio as pin
import pytest

from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import EndoNavError
from endonav.robot.model import (
    PANDA_ACCELERATION_LIMITS, base_m_to_world_pose, forward_kinematics_mm, load_robot, panda_urdf_path,
    world_pose_to_base_m)


def test_panda_has_seven_arm_joints_and_fingers_locked(robot):
    assert robot.model.nq == 7
    assert robot.joint_names == [f"panda_joint{i}" for i in range(1, 8)]
    assert np.allclose(robot.velocity_limit, [2.175] * 4 + [2.61] * 3)
    assert np.allclose(robot.acceleration_limit, PANDA_ACCELERATION_LIMITS)


def test_tip_sits_holder_plus_working_length_along_flange_z(robot):
    data = robot.model.createData()
    q = robot.q_home
    pin.framesForwardKinematics(robot.model, data, q)
    flange = data.oMf[robot.model.getFrameId("panda_link8")]
    tip = data.oMf[robot.tip_frame_id]
    offset_m = flange.actInv(tip).translation
    assert np.allclose(offset_m, [0, 0, 0.050 + 0.175], atol=1e-12)
    # shaft axis (tip z) = flange z
    assert np.allclose(tip.rotation[:, 2], flange.rotation[:, 2])


def test_custom_mount_and_scope_length():
    T = np.eye(4)
    T[:3, 3] = [0.01, 0.0, 0.3]
    s = load_robot(flange_T_tip_m=T, endoscope=Endoscope(working_length_mm=120))
    full = load_robot(endoscope=Endoscope(working_length_mm=120), holder_offset_mm=0)
    data = s.model.createData()
    pin.framesForwardKinematics(s.model, data, s.q_home)
    flange = data.oMf[s.model.getFrameId("panda_link8")]
    assert np.allclose(flange.actInv(data.oMf[s.tip_frame_id]).translation, [0.01, 0, 0.3])
    assert np.isclose(full.flange_T_tip_m[2, 3], 0.120)


def test_world_base_boundary_round_trips_in_mm():
    base = np.eye(4)
    c, s_ = np.cos(0.7), np.sin(0.7)
    base[:3, :3] = [[c, -s_, 0], [s_, c, 0], [0, 0, 1]]
    base[:3, 3] = [-400.0, 120.0, -300.0]
    setup = load_robot(world_T_base_mm=base)
    pose = ScopePose.from_axis([10.0, -20.0, 5.0], [0.2, -1.0, 0.1], [0, 0, 1])
    target_m = world_pose_to_base_m(setup, pose)
    # metres inside the robot: the point is ~0.5 m from the base, not 500
    assert 0.3 < np.linalg.norm(target_m.translation) < 1.0
    back = base_m_to_world_pose(setup, target_m)
    assert np.allclose(back.position_mm, pose.position_mm, atol=1e-9)
    assert np.allclose(back.shaft_axis, pose.shaft_axis, atol=1e-9)
    assert np.allclose(back.roll_up, pose.roll_up, atol=1e-9)


def test_fk_many_equals_fk_one(robot):
    qs = np.stack([robot.q_home, robot.q_home + 0.1])
    many = forward_kinematics_mm(robot, qs)
    assert many.shape == (2, 4, 4)
    assert np.allclose(many[1], forward_kinematics_mm(robot, qs[1]))
    # home: tip 225 mm below the flange, flange ~590 mm above the base
    assert np.isclose(many[0][2, 3], 590.3 - 225.0, atol=1.0)


@pytest.mark.parametrize("arm", ["panda", "panda+roll"])
def test_fk_of_many_configurations_is_pinocchios_frame_by_frame(arm):
    """A batch of configurations (multiplied out together) gives each one's tip frame as pinocchio's own
    forward kinematics does, on a placed base, with the roll adapter's eighth joint too."""
    from endonav.robot.model import BATCH_FK_MIN, load_arm

    base = np.eye(4)
    c, s_ = np.cos(-0.4), np.sin(-0.4)
    base[:3, :3] = [[c, 0, s_], [0, 1, 0], [-s_, 0, c]]
    base[:3, 3] = [300.0, -450.0, -350.0]
    setup = load_arm(arm).with_base(base)
    rng = np.random.default_rng(3)
    qs = rng.uniform(setup.q_lower, setup.q_upper, (BATCH_FK_MIN + 5, setup.model.nq))
    batch = forward_kinematics_mm(setup, qs)
    data = setup.model.createData()
    for q, T in zip(qs, batch):
        pin.framesForwardKinematics(setup.model, data, q)
        want = data.oMf[setup.tip_frame_id].homogeneous
        want[:3, 3] *= 1000.0
        assert np.allclose(T, base @ want, rtol=0, atol=1e-9)


def test_bad_urdf_and_flange_are_user_errors(tmp_path):
    with pytest.raises(EndoNavError, match="does not exist"):
        load_robot(tmp_path / "nope.urdf")
    with pytest.raises(EndoNavError, match="flange frame"):
        load_robot(panda_urdf_path(), "no_such_frame")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/><joint")
    with pytest.raises(EndoNavError):
        load_robot(bad, "a")
    with pytest.raises(EndoNavError, match="rigid"):
        load_robot(world_T_base_mm=np.diag([2.0, 1, 1, 1]))


def test_to_json_is_serializable(robot):
    import json

    d = json.loads(json.dumps(robot.to_json()))
    assert d["flange_frame"] == "panda_link8" and len(d["q_lower"]) == 7
