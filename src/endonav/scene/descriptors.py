"""The three descriptors of a structure in its cavity frame: location, facing, span.

Paper, Scene Graph Descriptor:

* **location** — the structure's surface point ``q`` closest to the cavity
  centre ``μ``; ``δ = q − μ`` projected on the labelled axes and divided by
  the cavity's semi-axes gives one signed normalized number per axis
  (positive toward the nasopharynx, the septum, the floor: see
  :data:`endonav.scene.buckets.AXES`);
* **facing** — the mean of the surface normals exposed to the cavity
  (:mod:`endonav.scene.exposure`), named by the closest of the six labelled
  directions;
* **span** — the two ends ``μ_i ± r_i a_i`` of the structure's longest
  principal axis, projected on EN (normalized like the location).
"""

from __future__ import annotations

import numpy as np

from endonav.scene.buckets import DIRECTIONS
from endonav.scene.ellipsoid import Ellipsoid
from endonav.scene.frames import AXIS_NAMES, CavityFrame


def closest_point(points_mm: np.ndarray, to_mm: np.ndarray) -> np.ndarray:
    """The point of a set nearest to ``to_mm``.

    Parameters
    ----------
    points_mm : ndarray, shape (N, 3)
    to_mm : ndarray, shape (3,)

    Returns
    -------
    ndarray, shape (3,)
    """
    p = np.asarray(points_mm, dtype=float)
    return p[np.argmin(np.einsum("ij,ij->i", p - to_mm, p - to_mm))]


def location(frame: CavityFrame, surface_mm: np.ndarray) -> tuple[dict[str, float], np.ndarray]:
    """Signed normalized location of a structure relative to the cavity centre.

    Parameters
    ----------
    frame : CavityFrame
    surface_mm : ndarray, shape (N, 3)
        Points on the structure's surface (mesh vertices).

    Returns
    -------
    location : dict of axis -> float
        ``δ · a_k / r_k`` for k in EN, LS, RF.
    q_mm : ndarray, shape (3,)
        The surface point closest to the cavity centre.
    """
    q = closest_point(surface_mm, frame.center_mm)
    u = frame.normalized(q)[0]
    return {k: float(u[i]) for i, k in enumerate(AXIS_NAMES)}, q


def facing_direction(frame: CavityFrame, g: np.ndarray) -> str:
    """Labelled direction (``"septal"``, ``"floor"``, ...) closest to a world vector ``g`` (3,)."""
    best, best_dot = None, -np.inf
    for name, (axis, sign) in DIRECTIONS.items():
        d = float(sign * (frame.axis(axis) @ g))
        if d > best_dot + 1e-12:
            best, best_dot = name, d
    return best


def span_axis(frame: CavityFrame, ellipsoid: Ellipsoid, rtol: float = 1e-6) -> np.ndarray:
    """The longest principal axis, unit (3,).

    When the two (or three) largest radii are equal (a body of revolution),
    the longest axis is any direction of their plane; we then take the one
    closest to EN, which is the only choice that does not depend on how the
    head is posed.
    """
    r, A = ellipsoid.radii_mm, ellipsoid.axes
    tied = A[np.abs(r - r[0]) <= rtol * max(r[0], 1e-12)]
    if len(tied) == 1:
        return A[0]
    en = frame.axis("EN")
    d = tied.T @ (tied @ en)  # EN projected on the tied eigenspace
    n = np.linalg.norm(d)
    return d / n if n > 1e-9 else A[0]


def span(frame: CavityFrame, ellipsoid: Ellipsoid) -> tuple[float, float]:
    """Normalized EN coordinates of the ends ``μ ± r₀ a₀`` of the longest principal axis, entry-most first."""
    d = ellipsoid.radii_mm[0] * span_axis(frame, ellipsoid)
    ends_mm = np.stack([ellipsoid.center_mm - d, ellipsoid.center_mm + d])
    ends = frame.normalized(ends_mm)[:, AXIS_NAMES.index("EN")]
    lo, hi = sorted(float(v) for v in ends)
    return lo, hi

