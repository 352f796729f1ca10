"""Scope model and pose frames: 30° optics, roll, JSON."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import EndoNavError


def angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


@settings(max_examples=60, deadline=None)
@given(st.floats(-180, 180), st.floats(-1, 1), st.floats(-1, 1), st.floats(0.1, 1))
def test_30_degree_view_is_30_from_shaft_and_turns_with_roll(roll, ax, ay, az):
    shaft = np.array([ax, ay, -az])
    base = ScopePose.looking_at([0, 0, 0], shaft, optics_deg=30)
    pose = base.rolled(roll)
    assert angle_deg(pose.forward, pose.shaft_axis) == pytest.approx(30.0, abs=1e-6)
    assert np.allclose(pose.shaft_axis, base.shaft_axis)
    # The view direction's azimuth about the shaft moves by exactly the roll.
    z = base.shaft_axis
    f0 = base.forward - (base.forward @ z) * z
    f1 = pose.forward - (pose.forward @ z) * z
    turned = np.degrees(np.arctan2(np.cross(f0, f1) @ z, f0 @ f1))
    assert ((turned - roll + 180) % 360 - 180) == pytest.approx(0.0, abs=1e-6)


def test_zero_degree_scope_looks_along_the_shaft_and_roll_turns_the_image():
    pose = ScopePose.looking_at([0, 10, 0], [0, -10, 0])
    assert np.allclose(pose.forward, [0, -1, 0])
    assert np.allclose(pose.up, [0, 0, 1])  # image up = superior at roll 0
    rolled = pose.rolled(90)
    assert np.allclose(rolled.forward, [0, -1, 0])
    assert angle_deg(rolled.up, pose.up) == pytest.approx(90)
    # Camera frame is right-handed with z = forward and y = image down.
    T = rolled.world_T_camera
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3)) and np.linalg.det(T[:3, :3]) == pytest.approx(1)
    assert np.allclose(T[:3, 2], rolled.forward) and np.allclose(T[:3, 1], -rolled.up)


def test_30_degree_tilt_is_toward_roll_up():
    pose = ScopePose.looking_at([0, 0, 0], [0, -1, 0], optics_deg=30)  # posterior, roll_up superior
    assert pose.forward[2] == pytest.approx(np.sin(np.deg2rad(30)))
    assert ScopePose.from_json(pose.to_json()).forward == pytest.approx(pose.forward)


def test_scope_json_and_errors(tmp_path):
    s = Endoscope(optics_deg=30)
    assert Endoscope.from_json(s.to_json()) == s
    p = tmp_path / "scope.json"
    p.write_text('{"scope": {"diameter_mm": 2.7}}')
    assert Endoscope.from_json(p).diameter_mm == 2.7
    with pytest.raises(EndoNavError, match="unknown scope keys"):
        Endoscope.from_json({"diamter_mm": 4})
    with pytest.raises(EndoNavError, match="coincides"):
        ScopePose.looking_at([1, 2, 3], [1, 2, 3])
