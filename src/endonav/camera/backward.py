"""The backward-facing depth camera: what a tip position sees toward the nostril.

A rigid straight shaft with its tip at ``p`` must leave the nose through the
nostril. Looking *back* from ``p`` toward the nostril centre with a wide-angle
depth camera, every pixel whose ray crosses the nostril plane inside the
opening before it meets tissue is a direction along which a straight shaft
from ``p`` can reach the nostril: the shaft axis (distal, nostril → tip) is
minus that ray direction. The viewpoint and planning stages back-project
these pixels into candidate shaft orientations (the paper's nostril-
constrained orientation generation); this module is only the camera.

The camera is an equidistant fisheye (angle from the optical axis
proportional to the distance from the image centre), so fields of view of
120–170° stay evenly sampled. Its optical axis points from the tip toward the
nostril centre.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from endonav.anatomy.ontology import Side
from endonav.camera.rays import caster_for
from endonav.endoscope.scope import _frame
from endonav.errors import EndoNavError


@lru_cache(maxsize=16)
def fisheye_rays(fov_deg: float, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """Equidistant fisheye rays in the camera frame (OpenCV axes).

    Returns
    -------
    valid : ndarray of bool, shape (R, R)
        Pixels inside the image circle.
    rays_cam : ndarray, shape (M, 3)
        Unit directions of the valid pixels (row-major order), read-only.
    """
    c = 0.5 * (resolution - 1)
    row, col = np.mgrid[0:resolution, 0:resolution].astype(float)
    a, b = (col - c) / (0.5 * resolution), (row - c) / (0.5 * resolution)
    rho = np.hypot(a, b)
    valid = rho <= 1.0
    theta = rho[valid] * np.deg2rad(0.5 * fov_deg)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(rho[valid] > 0, np.sin(theta) / rho[valid], 0.0)
    rays = np.stack([s * a[valid], s * b[valid], np.cos(theta)], axis=1)
    valid.setflags(write=False)
    rays.setflags(write=False)
    return valid, rays


def backward_camera_frame(p_tip_mm: np.ndarray, nostril_center_mm: np.ndarray) -> np.ndarray:
    """4×4 ``world_T_camera`` at the tip with z toward the nostril centre (OpenCV axes, y down ≈ inferior)."""
    p = np.asarray(p_tip_mm, dtype=float).reshape(3)
    z = np.asarray(nostril_center_mm, dtype=float).reshape(3) - p
    n = np.linalg.norm(z)
    if n < 1e-9:
        raise EndoNavError("the tip is at the nostril centre; a backward view needs the tip inside the nose")
    z /= n
    down = np.array([0.0, 0.0, -1.0])
    if abs(down @ z) > 0.95:
        down = np.array([0.0, -1.0, 0.0])
    y = down - (down @ z) * z
    return _frame(y / np.linalg.norm(y), z, p)


@dataclass(frozen=True, eq=False)
class NostrilView:
    """A backward depth image from a tip position toward a nostril.

    Attributes
    ----------
    p_tip_mm : ndarray, shape (3,)
    side : str
        Nostril side.
    world_T_camera : ndarray, shape (4, 4)
        Camera at the tip, z toward the nostril centre.
    fov_deg : float
    valid : ndarray of bool, shape (R, R)
        Pixels inside the fisheye circle.
    directions : ndarray, shape (R, R, 3)
        Unit world ray direction per pixel (NaN outside ``valid``).
    depth_mm : ndarray, shape (R, R)
        Distance to the first tissue hit (``inf``: no hit; NaN outside ``valid``).
    structure : ndarray of int, shape (R, R)
        Index into ``keys`` of the structure hit (−1: none / invalid).
    nostril_distance_mm : ndarray, shape (R, R)
        Distance along the ray to the nostril plane (NaN where the ray does not cross it ahead).
    through_nostril : ndarray of bool, shape (R, R)
        The ray crosses the nostril plane inside the outline (by ``margin_mm``)
        before hitting tissue.
    keys : tuple of str
    margin_mm : float
    """

    p_tip_mm: np.ndarray
    side: Side
    world_T_camera: np.ndarray
    fov_deg: float
    valid: np.ndarray
    directions: np.ndarray
    depth_mm: np.ndarray
    structure: np.ndarray
    nostril_distance_mm: np.ndarray
    through_nostril: np.ndarray
    keys: tuple[str, ...]
    margin_mm: float

    def shaft_axes(self) -> np.ndarray:
        """Distal shaft axes (nostril → tip) of the rays through the nostril, unit, shape (K, 3)."""
        return -self.directions[self.through_nostril]

    def crossings_mm(self) -> np.ndarray:
        """Where the rays through the nostril cross its plane (same order as :meth:`shaft_axes`), shape (K, 3)."""
        m = self.through_nostril
        return self.p_tip_mm[None] + self.nostril_distance_mm[m][:, None] * self.directions[m]

    @property
    def open_fraction(self) -> float:
        """Fraction of the fisheye pixels that see out through the nostril."""
        return float(self.through_nostril.sum()) / max(1, int(self.valid.sum()))

    def to_json(self) -> dict:
        axes = self.shaft_axes()
        mean = axes.mean(0) if len(axes) else None
        return {
            "p_tip_mm": [float(v) for v in self.p_tip_mm],
            "side": self.side,
            "fov_deg": self.fov_deg,
            "resolution": int(self.valid.shape[0]),
            "margin_mm": self.margin_mm,
            "n_through_nostril": int(self.through_nostril.sum()),
            "open_fraction": round(self.open_fraction, 5),
            "mean_shaft_axis": None if mean is None else [float(v) for v in mean / np.linalg.norm(mean)],
        }

    def save_png(self, path) -> None:
        """Depth image (grey, near = bright) with the through-nostril pixels tinted green."""
        from PIL import Image

        d = np.where(np.isfinite(self.depth_mm), self.depth_mm, np.nan)
        top = float(np.nanpercentile(d, 95)) if np.isfinite(d).any() else 1.0
        g = 1.0 - np.clip(np.nan_to_num(d, nan=top) / max(top, 1e-6), 0, 1)
        rgb = np.stack([g, g, g], -1) * 0.8
        rgb[self.through_nostril] = [0.2, 0.9, 0.3]
        rgb[~self.valid] = 0
        Image.fromarray((rgb * 255).astype(np.uint8)).save(path)


def backward_view(scene, p_tip_mm, nostril, fov_deg: float = 150.0, resolution: int = 96,
                  margin_mm: float = 0.0, tolerance_mm: float = 1.0) -> NostrilView:
    """Backward depth camera at a tip position, looking at a nostril.

    Parameters
    ----------
    scene : RayCaster, Anatomy, AirwayWall or mesh
        Occluding surface (an anatomy: its airway wall).
    p_tip_mm : array-like, shape (3,)
        Tip position (world mm), inside the airway.
    nostril : Nostril
        The opening the shaft must pass (``center_mm``, ``normal``, ``outline_mm``, ``contains``).
    fov_deg : float
        Full field of view of the fisheye (< 180°).
    resolution : int
        Image is ``resolution × resolution`` pixels.
    margin_mm : float
        Required clearance of the crossing point from the nostril rim
        (e.g. the shaft radius).
    tolerance_mm : float
        A tissue hit up to this distance *before* the nostril plane still
        counts as passing: the airway wall may close the opening right at the
        plane, and the rim is fuzzy at voxel scale.

    Returns
    -------
    NostrilView
    """
    if not (0 < fov_deg < 180):
        raise EndoNavError(f"backward camera field of view {fov_deg}° must be in (0, 180)")
    if resolution < 4:
        raise EndoNavError(f"backward camera resolution {resolution} is too small; expected >= 4")
    caster = caster_for(scene)
    p = np.asarray(p_tip_mm, dtype=float).reshape(3)
    T = backward_camera_frame(p, nostril.center_mm)
    valid, rays_cam = fisheye_rays(float(fov_deg), int(resolution))
    _, d, fh = caster.camera_hits(T, rays_cam)
    m = len(d)
    depth = np.full(m, np.inf)
    depth[fh.ray] = fh.distance_mm
    struct = np.full(m, -1, dtype=np.int64)
    struct[fh.ray] = caster.face_structure[fh.face]
    # Where each ray meets the nostril plane (only ahead of the tip).
    n = np.asarray(nostril.normal, dtype=float)
    denom = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        s = ((np.asarray(nostril.center_mm) - p) @ n) / denom
    ahead = np.isfinite(s) & (s > 0)
    s = np.where(ahead, s, np.nan)
    through = np.zeros(m, dtype=bool)
    cand = np.flatnonzero(ahead & (depth >= np.nan_to_num(s, nan=np.inf) - tolerance_mm))
    if len(cand):
        through[cand] = nostril.contains(p + s[cand, None] * d[cand], margin_mm=margin_mm)

    R = valid.shape[0]

    def image(vals, fill, dtype=float):
        out = np.full((R, R) + vals.shape[1:], fill, dtype=dtype)
        out[valid] = vals
        return out

    return NostrilView(p, getattr(nostril, "side", "?"), T, float(fov_deg), valid, image(d, np.nan),
                       image(depth, np.nan), image(struct, -1, np.int64), image(s, np.nan),
                       image(through, False, bool), tuple(caster.keys), float(margin_mm))
