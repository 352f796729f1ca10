import numpy as np
from hypothesis import given, settings, strategies as st

from endonav.endoscope.scope import ScopePose, world_T_cameras

vec = st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(vec, vec, vec, st.sampled_from([0.0, 30.0])), min_size=1, max_size=6))
def test_batched_camera_frames_equal_one_by_one(rows):
    poses = [ScopePose.from_axis(p, a, u, o) for p, a, u, o in rows]
    assert np.allclose(world_T_cameras(poses), np.stack([p.world_T_camera for p in poses]), atol=1e-12)


def test_no_poses_gives_no_frames():
    assert world_T_cameras([]).shape == (0, 4, 4)
