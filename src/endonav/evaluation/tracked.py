"""Import a tracked manual examination into the anatomy frame (paper, eq. for ᴬT_C).

Inputs a navigation system records:

* tracker poses of the scope's marker over time, ``ᵀT_M(t)``: a CSV with
  header ``time_s,x_mm,y_mm,z_mm,qw,qx,qy,qz`` (position and unit quaternion
  of the marker in the tracker frame);
* the hand–eye transform ``ᴹT_C`` (marker → camera, 4×4 JSON, mm);
* fiducial points measured in both frames (JSON
  ``{"tracker_mm": [[x,y,z],...], "ct_mm": [[x,y,z],...]}``);
* optionally, the examination's observed point cloud in the tracker frame
  (``.npy`` or CSV of x,y,z in mm), used to refine the fiducial fit by ICP
  against the anatomy surface.

Camera poses are ``ᴬT_C(t) = ᴬT_T · ᵀT_M(t) · ᴹT_C`` with ``ᴬT_T`` the
least-squares fiducial fit refined by ICP.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from endonav.errors import EndoNavError
from endonav.evaluation.registration import Registration, fit_fiducials, refine_icp

POSE_COLUMNS = ("time_s", "x_mm", "y_mm", "z_mm", "qw", "qx", "qy", "qz")


@dataclass(frozen=True)
class TrackedExamination:
    """A tracked examination expressed in the anatomy frame.

    Attributes
    ----------
    times_s : ndarray, shape (N,)
    anatomy_T_camera : ndarray, shape (N, 4, 4)
    fiducial_fit : Registration
        ᴬT_T from the fiducials alone.
    refined : Registration
        ᴬT_T after ICP (equal to ``fiducial_fit`` without a point cloud).
    """

    times_s: np.ndarray
    anatomy_T_camera: np.ndarray
    fiducial_fit: Registration
    refined: Registration

    def to_json(self) -> dict:
        return {"n_poses": int(len(self.times_s)), "duration_s": float(self.times_s[-1] - self.times_s[0]),
                "fiducial_fit": self.fiducial_fit.to_json(), "refined": self.refined.to_json()}


def read_marker_poses(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read ``time_s,x_mm,y_mm,z_mm,qw,qx,qy,qz`` rows → times (N,), tracker_T_marker (N, 4, 4)."""
    path = Path(path)
    if not path.is_file():
        raise EndoNavError(f"tracker pose file {path} does not exist")
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in POSE_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise EndoNavError(f"{path}: missing columns {', '.join(missing)}; expected {','.join(POSE_COLUMNS)}")
        rows = []
        for i, row in enumerate(reader, start=2):
            try:
                rows.append([float(row[c]) for c in POSE_COLUMNS])
            except (TypeError, ValueError):
                raise EndoNavError(f"{path}:{i}: not a number in {row}; expected {','.join(POSE_COLUMNS)}") from None
    if not rows:
        raise EndoNavError(f"{path}: no poses")
    a = np.array(rows)
    q = a[:, 4:8]
    norm = np.linalg.norm(q, axis=1)
    if np.any(norm < 1e-9):
        raise EndoNavError(f"{path}: a quaternion is zero; expected unit quaternions qw,qx,qy,qz")
    T = np.tile(np.eye(4), (len(a), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(q[:, [1, 2, 3, 0]] / norm[:, None]).as_matrix()
    T[:, :3, 3] = a[:, 1:4]
    return a[:, 0], T


def write_marker_poses(path: Path, times_s: np.ndarray, tracker_T_marker: np.ndarray) -> None:
    """Write marker poses in the CSV format :func:`read_marker_poses` reads."""
    q = Rotation.from_matrix(tracker_T_marker[:, :3, :3]).as_quat()  # x, y, z, w
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(POSE_COLUMNS)
        for t, T, qq in zip(times_s, tracker_T_marker, q):
            w.writerow([f"{t:.6f}", *(f"{v:.6f}" for v in T[:3, 3]), *(f"{v:.9f}" for v in (qq[3], *qq[:3]))])


def _read_matrix(path: Path, what: str) -> np.ndarray:
    try:
        d = json.loads(Path(path).read_text())
        M = np.asarray(d["matrix"] if isinstance(d, dict) else d, dtype=float)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise EndoNavError(f"cannot read {what} from {path} ({exc}); expected a 4x4 JSON matrix") from None
    if M.shape != (4, 4) or not np.allclose(M[:3, :3] @ M[:3, :3].T, np.eye(3), atol=1e-4):
        raise EndoNavError(f"{what} in {path} is not a 4x4 rigid transform")
    return M


def _read_fiducials(path: Path) -> tuple[np.ndarray, np.ndarray]:
    try:
        d = json.loads(Path(path).read_text())
        return np.asarray(d["tracker_mm"], float), np.asarray(d["ct_mm"], float)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise EndoNavError(
            f"cannot read fiducials from {path} ({exc}); expected {{\"tracker_mm\": [[x,y,z],...], \"ct_mm\": [...]}}"
        ) from None


def _read_points(path: Path) -> np.ndarray:
    path = Path(path)
    try:
        pts = np.load(path) if path.suffix == ".npy" else np.loadtxt(path, delimiter=",", ndmin=2)
    except (OSError, ValueError) as exc:
        raise EndoNavError(f"cannot read point cloud {path} ({exc}); expected .npy or x,y,z CSV in mm") from None
    pts = np.asarray(pts, float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise EndoNavError(f"point cloud {path} has shape {pts.shape}; expected (N, 3)")
    return pts


def import_tracked(surface, poses_csv: Path, hand_eye_json: Path, fiducials_json: Path,
                   points_tracker: Path | None = None, max_icp_points: int = 3000) -> TrackedExamination:
    """Camera poses of a tracked examination in the anatomy frame.

    Parameters
    ----------
    surface : trimesh.Trimesh
        The anatomy surface (airway wall) that the point cloud is refined against.
    poses_csv, hand_eye_json, fiducials_json : Path
        See the module docstring for formats.
    points_tracker : Path, optional
        Observed point cloud in the tracker frame, for ICP refinement.
    """
    times, tracker_T_marker = read_marker_poses(poses_csv)
    marker_T_camera = _read_matrix(hand_eye_json, "hand-eye transform")
    fid_tracker, fid_ct = _read_fiducials(fiducials_json)
    fit = fit_fiducials(fid_tracker, fid_ct)
    refined = fit
    if points_tracker is not None:
        pts = _read_points(points_tracker)
        if len(pts) > max_icp_points:
            pts = pts[np.random.default_rng(0).choice(len(pts), max_icp_points, replace=False)]
        refined = refine_icp(pts, surface, fit.target_T_source)
    anatomy_T_camera = refined.target_T_source[None] @ tracker_T_marker @ marker_T_camera[None]
    return TrackedExamination(times, anatomy_T_camera, fit, refined)
