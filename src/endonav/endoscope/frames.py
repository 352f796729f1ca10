"""Frame math of a rigid scope, written once: rotation about an axis, optics tilt, roll.

Every stage that turns a shaft axis and a roll into view directions (the
scope pose, the viewpoint candidates, the planner's orientation choice, the
robot's test passes) uses these functions, so the conventions of
:mod:`endonav.endoscope.scope` cannot drift apart.

Conventions
-----------
* ``shaft_axis`` (``z_tip``): unit, pointing distally (nostril → tip).
* ``roll_up``: unit, perpendicular to the shaft; the side of the shaft the
  image's up points to (an angled scope looks toward it).
* optical forward = ``cos(a) · shaft_axis + sin(a) · roll_up`` and image up =
  ``−sin(a) · shaft_axis + cos(a) · roll_up``, with ``a`` the optics angle.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ROOF_UP", "optics_forward", "optics_up", "roll_candidates", "roll_for", "rotate_about"]

ROOF_UP = np.array([0.0, 0.0, 1.0])  # RAS superior: the image-up convention's reference


def rotate_about(v: np.ndarray, axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues rotation of ``v`` (3,) about unit ``axis`` (3,) by ``angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return v * c + np.cross(axis, v) * s + axis * (axis @ v) * (1 - c)


def _cos_sin(optics_deg):
    """cos and sin of the optics angle: scalars for one angle, columns (K, 1) for one per row."""
    if np.ndim(optics_deg) == 0:
        a = math.radians(float(optics_deg))
        return math.cos(a), math.sin(a)
    a = np.deg2rad(np.asarray(optics_deg, dtype=float))[:, None]
    return np.cos(a), np.sin(a)


def optics_forward(shaft_axis: np.ndarray, roll_up: np.ndarray, optics_deg: float) -> np.ndarray:
    """Optical forward: the shaft axis tilted by the optics angle toward ``roll_up``.

    Parameters
    ----------
    shaft_axis, roll_up : ndarray, shape (3,) or (K, 3)
    optics_deg : float or ndarray, shape (K,)
        One angle for all, or one per row.

    Returns
    -------
    ndarray, same shape as ``shaft_axis``
    """
    c, s = _cos_sin(optics_deg)
    return c * shaft_axis + s * roll_up


def optics_up(shaft_axis: np.ndarray, roll_up: np.ndarray, optics_deg: float) -> np.ndarray:
    """Image up, perpendicular to :func:`optics_forward`; shapes as there."""
    c, s = _cos_sin(optics_deg)
    return -s * shaft_axis + c * roll_up


def roll_for(shaft_axis: np.ndarray, prev_roll_up: np.ndarray | None = None,
             up: np.ndarray = ROOF_UP) -> np.ndarray:
    """``roll_up`` for a shaft: the previous one carried over (continuity), else image-up.

    Both are the reference projected onto the plane perpendicular to the shaft
    (the smallest roll change); a reference parallel to the shaft falls back
    to the other one, then to the anterior axis.
    """
    z = np.asarray(shaft_axis, dtype=float)
    for ref in ((prev_roll_up, up, np.array([0.0, 1.0, 0.0])) if prev_roll_up is not None
                else (up, np.array([0.0, 1.0, 0.0]))):
        if ref is None:
            continue
        r = np.asarray(ref, dtype=float) - (np.asarray(ref, dtype=float) @ z) * z
        n = np.linalg.norm(r)
        if n > 1e-6:
            return r / n
    x = np.cross(z, [1.0, 0.0, 0.0])
    return x / np.linalg.norm(x)


def roll_candidates(shaft_axes: np.ndarray, n_rolls: int = 1, prev_roll_up=None,
                    up=ROOF_UP) -> tuple[np.ndarray, np.ndarray]:
    """Shaft axes repeated per roll and their ``roll_up`` vectors, vectorized.

    Roll ``r`` of ``n_rolls`` is the reference roll (continuity or image-up,
    see :func:`roll_for`) turned by ``2π r / n_rolls`` about the shaft.

    Returns
    -------
    axes : ndarray, shape (K · n_rolls, 3)
    roll_up : ndarray, shape (K · n_rolls, 3)
        Grouped by shaft: rows ``k·n_rolls … k·n_rolls + n_rolls − 1`` belong to shaft ``k``.
    """
    z = np.asarray(shaft_axes, dtype=float).reshape(-1, 3)
    refs = [r for r in (prev_roll_up, up) if r is not None] + [np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])]
    base = np.zeros_like(z)
    todo = np.ones(len(z), dtype=bool)
    for ref in refs:
        ref = np.asarray(ref, dtype=float)
        r = ref[None] - (z @ ref)[:, None] * z
        n = np.linalg.norm(r, axis=1)
        ok = todo & (n > 1e-6)
        base[ok] = r[ok] / n[ok, None]
        todo &= ~ok
    if n_rolls <= 1:
        return z.copy(), base
    ang = 2 * np.pi * np.arange(n_rolls) / n_rolls
    c, s_ = np.cos(ang)[None, :, None], np.sin(ang)[None, :, None]
    side = np.cross(z, base)[:, None, :]  # rotation about z of a vector ⊥ z
    rolls = c * base[:, None, :] + s_ * side
    return np.repeat(z, n_rolls, axis=0), rolls.reshape(-1, 3)
