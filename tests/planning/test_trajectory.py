import json

import numpy as np
import pytest

from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import EndoNavError
from endonav.planning.trajectory import PoseTrajectory


def _traj():
    poses = [ScopePose.from_axis([0, 10 - i, 0], [0.1 * i, -1, 0.05], optics_deg=30) for i in range(5)]
    return PoseTrajectory(tuple(poses), "left", 30.0, ("entry",) * 2 + ("to:x",) * 3, Endoscope(optics_deg=30))


def test_json_round_trip(tmp_path):
    t = _traj()
    d = json.loads(json.dumps(t.to_json()))
    u = PoseTrajectory.from_json(d)
    assert u.labels == t.labels and u.side == "left" and u.scope.optics_deg == 30
    assert np.allclose(u.positions_mm, t.positions_mm)
    assert np.allclose(u.forwards, t.forwards)
    assert t.segments() == [("entry", 0, 1), ("to:x", 2, 4)]
    path = t.save(tmp_path / "t.json")
    assert np.allclose(PoseTrajectory.load(path).shaft_axes, t.shaft_axes)


def test_bad_files_are_user_errors(tmp_path):
    with pytest.raises(EndoNavError, match="does not exist"):
        PoseTrajectory.load(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(EndoNavError, match="not valid JSON"):
        PoseTrajectory.load(tmp_path / "bad.json")
    with pytest.raises(EndoNavError, match="malformed"):
        PoseTrajectory.from_json({"poses": []})
