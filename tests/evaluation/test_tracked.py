"""Tracked-examination import: make tracker data from a known examination and recover it."""

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from tests.transforms import rigid
from endonav.errors import EndoNavError
from endonav.evaluation.registration import fit_fiducials
from endonav.evaluation.tracked import import_tracked, read_marker_poses, write_marker_poses


@pytest.fixture(scope="module")
def surface():
    # A bumpy closed tube: ICP needs shape, not a featureless cylinder.
    tube = trimesh.creation.cylinder(radius=8.0, height=60.0, sections=64)
    tube = tube.subdivide().subdivide()
    v = tube.vertices.copy()
    v[:, :2] *= (1 + 0.15 * np.sin(v[:, 2] / 4.0) * np.cos(3 * np.arctan2(v[:, 1], v[:, 0])))[:, None]
    return trimesh.Trimesh(v, tube.faces)


def make_tracked(tmp_path, surface, noise_mm=0.2, seed=0):
    rng = np.random.default_rng(seed)
    anatomy_T_tracker = rigid([10, -20, 35], [120.0, -40.0, 300.0])
    marker_T_camera = rigid([0, 90, 0], [0.0, 15.0, 180.0])
    # Known examination: cameras along the tube axis, looking along +z.
    anatomy_T_camera = np.stack([rigid([0, 0, 5 * i], [0.5 * np.sin(i), 0.3, -20 + 2.0 * i]) for i in range(20)])
    tracker_T_marker = np.linalg.inv(anatomy_T_tracker)[None] @ anatomy_T_camera @ np.linalg.inv(marker_T_camera)[None]
    times = np.arange(20) * 0.1
    write_marker_poses(tmp_path / "poses.csv", times, tracker_T_marker)
    (tmp_path / "hand_eye.json").write_text(json.dumps({"matrix": marker_T_camera.tolist()}))
    fid_ct = np.array([[30.0, 0, -25], [-30, 10, -10], [0, 30, 20], [10, -30, 28], [25, 25, 0]])
    fid_tracker = trimesh.transform_points(fid_ct, np.linalg.inv(anatomy_T_tracker))
    fid_tracker += rng.normal(0, noise_mm, fid_tracker.shape)  # localisation error of the tracker
    (tmp_path / "fiducials.json").write_text(json.dumps({"tracker_mm": fid_tracker.tolist(),
                                                         "ct_mm": fid_ct.tolist()}))
    pts_ct, _ = trimesh.sample.sample_surface(surface, 4000, seed=seed)
    pts_tracker = trimesh.transform_points(pts_ct, np.linalg.inv(anatomy_T_tracker))
    np.save(tmp_path / "points.npy", pts_tracker + rng.normal(0, 0.05, pts_tracker.shape))
    return anatomy_T_tracker, anatomy_T_camera


def test_marker_csv_round_trip(tmp_path):
    T = np.stack([rigid([5, 10 * i, 0], [i, 2.0 * i, 3]) for i in range(5)])
    write_marker_poses(tmp_path / "p.csv", np.arange(5.0), T)
    t, back = read_marker_poses(tmp_path / "p.csv")
    assert np.allclose(t, np.arange(5)) and np.allclose(back, T, atol=1e-6)


def test_recovers_known_examination(tmp_path, surface):
    A_T_T, A_T_C = make_tracked(tmp_path, surface)
    exam = import_tracked(surface, tmp_path / "poses.csv", tmp_path / "hand_eye.json",
                          tmp_path / "fiducials.json", tmp_path / "points.npy")
    assert exam.anatomy_T_camera.shape == (20, 4, 4)
    err_fid = np.linalg.norm(exam.fiducial_fit.target_T_source[:3, 3] - A_T_T[:3, 3])
    pos_err = np.linalg.norm(exam.anatomy_T_camera[:, :3, 3] - A_T_C[:, :3, 3], axis=1)
    rot_err = np.degrees([np.linalg.norm(Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).as_rotvec())
                          for a, b in zip(exam.anatomy_T_camera, A_T_C)])
    assert pos_err.max() < 1.0 and rot_err.max() < 0.5
    assert exam.refined.rms_mm < 0.3
    assert exam.fiducial_fit.rms_mm < 1.0 and err_fid < 5.0


def test_fiducial_fit_exact_without_noise():
    T = rigid([30, 0, -10], [5, 6, 7])
    a = np.random.default_rng(1).normal(size=(6, 3)) * 40
    fit = fit_fiducials(a, trimesh.transform_points(a, T))
    assert np.allclose(fit.target_T_source, T, atol=1e-9) and fit.rms_mm < 1e-9


@pytest.mark.parametrize("content, match", [
    ("time_s,x_mm\n0,1\n", "missing columns"),
    ("time_s,x_mm,y_mm,z_mm,qw,qx,qy,qz\n0,1,2,3,a,0,0,0\n", "not a number"),
    ("time_s,x_mm,y_mm,z_mm,qw,qx,qy,qz\n0,1,2,3,0,0,0,0\n", "quaternion is zero"),
])
def test_bad_pose_files(tmp_path, content, match):
    (tmp_path / "p.csv").write_text(content)
    with pytest.raises(EndoNavError, match=match):
        read_marker_poses(tmp_path / "p.csv")


def test_collinear_fiducials_rejected():
    a = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    with pytest.raises(EndoNavError, match="non-collinear"):
        fit_fiducials(a, a)
