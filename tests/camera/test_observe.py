"""Observations of pose lists: only aperture pixels, right structures, round trips."""

import json

import numpy as np
import pytest
import trimesh

from endonav.camera.observe import Observations, observe
from endonav.camera.rays import RayCaster
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.scope import ScopePose

from tests.camera.camera_scenes import inward_sphere, two_boxes

K = CameraIntrinsics.default().scaled(0.5)


@pytest.fixture(scope="module")
def sphere():
    return RayCaster({"sphere": inward_sphere(10.0, 4)})


def random_poses(n, seed=0, spread=4.0):
    rng = np.random.default_rng(seed)
    return [ScopePose.looking_at(rng.uniform(-spread, spread, 3), rng.normal(size=3) * 10,
                                 roll_deg=rng.uniform(-180, 180), optics_deg=rng.choice([0.0, 30.0]))
            for _ in range(n)]


def test_points_outside_the_aperture_are_never_reported(sphere):
    poses = random_poses(6)
    obs = observe(sphere, poses, K)
    n_ap = int(K.aperture_mask.sum())
    # Inside a closed sphere every aperture pixel sees the wall, and nothing else is reported.
    assert len(obs) == n_ap * len(poses)
    assert np.bincount(obs.pose_index).tolist() == [n_ap] * len(poses)
    assert obs.radius_norm.max() <= 1.0
    for i, pose in enumerate(poses):
        rows = obs.of_pose(i)
        T = pose.world_T_camera
        p_cam = (obs.point_mm[rows] - T[:3, 3]) @ T[:3, :3]
        uv, inside = K.project(p_cam)
        assert inside.all()
        assert np.allclose(K.radius_norm(uv), obs.radius_norm[rows], atol=1e-3)
        assert np.allclose(p_cam[:, 2], obs.z_depth_mm[rows], atol=1e-3)
        assert np.allclose(np.linalg.norm(p_cam, axis=1), obs.depth_mm[rows], atol=1e-3)
    assert (obs.cos_incidence > 0).all() and (obs.cos_incidence <= 1 + 1e-6).all()


def test_structures_and_back_faces(sphere):
    boxes = RayCaster(two_boxes())
    obs = observe(boxes, [np.eye(4)], K)
    assert set(obs.pixel_counts()) == {"left_box", "right_box"}
    left = obs.of_structure("left_box")
    assert (obs.point_mm[left, 0] < 0).all() and (obs.point_mm[obs.of_structure("right_box"), 0] > 0).all()
    # A camera inside an outward-facing sphere sees only back faces: nothing observed (front_only).
    outward = RayCaster({"s": trimesh.creation.icosphere(subdivisions=3, radius=10.0)})
    assert len(observe(outward, [np.eye(4)], K)) == 0
    assert len(observe(outward, [np.eye(4)], K, front_only=False)) == K.aperture_mask.sum()
    near = observe(sphere, random_poses(2), K, max_depth_mm=12.0)
    assert 0 < len(near) < 2 * K.aperture_mask.sum() and near.depth_mm.max() <= 12.0


def test_save_load_json_and_concatenate(tmp_path, sphere):
    a = observe(sphere, random_poses(2, 1), K)
    b = observe(sphere, random_poses(1, 2), K)
    p = tmp_path / "obs.npz"
    a.save(p)
    back = Observations.load(p)
    assert back.keys == a.keys and np.array_equal(back.face, a.face) and back.intrinsics == a.intrinsics
    assert np.allclose(back.poses[1].forward, a.poses[1].forward)
    ab = a.concatenated(b)
    assert len(ab) == len(a) + len(b) and ab.pose_index.max() == 2
    js = json.loads(json.dumps(ab.to_json()))
    assert js["n_poses"] == 3 and js["pixels_per_structure"] == {"sphere": len(ab)}
