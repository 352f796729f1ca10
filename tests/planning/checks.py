"""Independent checks of a pose trajectory for tests (own code: not the planner's, not safety.py's)."""

from __future__ import annotations

import numpy as np


def shaft_segment(anatomy, side, pose):
    """Tip and nostril-plane crossing of a pose's shaft (None when the tip is outside the plane)."""
    nos = anatomy.nostrils[side]
    h = float((pose.position_mm - nos.center_mm) @ nos.normal)
    if h >= 0:
        return None
    an = float(pose.shaft_axis @ nos.normal)
    assert an < 0, "shaft must run back out through the nostril plane"
    return pose.position_mm, pose.position_mm - (h / an) * pose.shaft_axis


def assert_trajectory_safe(anatomy, side, poses, radius_mm, d_min, step=0.1, sub=4):
    """Tip and shaft clearance (dense SDF sampling), crossings inside the outline by the radius.

    Checks every pose and ``sub`` linear/normalized-lerp poses between consecutive ones.
    """
    nos = anatomy.nostrils[side]
    P = np.array([p.position_mm for p in poses])
    A = np.array([p.shaft_axis for p in poses])
    ts = np.linspace(0, 1, sub + 1)[:-1]
    tips = np.concatenate([P[:-1, None] + ts[None, :, None] * (P[1:] - P[:-1])[:, None]] + []).reshape(-1, 3)
    axes = (A[:-1, None] + ts[None, :, None] * (A[1:] - A[:-1])[:, None]).reshape(-1, 3)
    tips = np.concatenate([tips, P[-1:]])
    axes = np.concatenate([axes, A[-1:]])
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    assert anatomy.sdf_at(tips).min() >= d_min - 0.05, "tip clearance"
    for p, a in zip(tips, axes):
        h = float((p - nos.center_mm) @ nos.normal)
        if h >= 0:
            continue
        an = float(a @ nos.normal)
        assert an < 0
        q = p - (h / an) * a
        n = max(2, int(np.ceil(np.linalg.norm(q - p) / step)))
        seg = p + np.linspace(0, 1, n + 1)[:, None] * (q - p)
        assert anatomy.sdf_at(seg).min() >= d_min - 0.05, f"shaft clearance at tip {p}"
        assert nos.contains(q[None], radius_mm - 0.05)[0], f"shaft crossing {q} outside the nostril opening"
