"""Independent safety check of a scope pose trajectory.

This module deliberately shares no code with the planner (it imports neither
the free-space graph, the smoother, the orientation proposals nor the
trajectory type): it re-derives every margin from the anatomy alone
(``Anatomy.sdf_at``, ``Anatomy.label_at``, the nostril outline), so a
planner bug cannot hide itself.

Between consecutive poses the tip is interpolated linearly and the shaft
direction by slerp, finely (``position_step_mm``, ``angle_step_deg``). At
every sample it measures

* tip clearance: the trilinear SDF at the tip;
* shaft clearance: the SDF along the shaft from the tip back to where it
  crosses the nostril plane (the part inside the anatomy), every ``shaft_step_mm``;
* nostril excess: how far the shaft's surface reaches past the nostril
  opening's rim at the crossing, ``radius − (signed distance of the crossing
  inside the outline polygon)``; ≤ 0 means inside with the radius to spare;
* face clearance: the SDF along the first ``face_check_mm`` of shaft outside
  the nostril plane (from the crossing, or from a tip still outside), where
  the anatomy labels the air in front of the face (``exterior``): the outer
  shaft of a tilted scope must not lie on the nose tip or the lip;

and between consecutive poses the orientation step (rotation angle between
the tip frames, so roll counts too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from endonav.anatomy.ontology import Side
from endonav.errors import EndoNavError


@dataclass(frozen=True)
class SafetyReport:
    """Margins of a pose trajectory; ``ok`` when every one is respected.

    Attributes
    ----------
    ok : bool
    required_clearance_mm : float
        ``d_min`` the tip and the shaft must keep.
    min_tip_clearance_mm, min_shaft_clearance_mm : float
    min_face_clearance_mm : float
        Along the outer shaft (``inf`` when the anatomy labels no exterior air).
    max_nostril_excess_mm : float
        ≤ 0: the shaft passes inside the opening with its radius to spare.
    max_orientation_step_deg, allowed_orientation_step_deg : float
    tip_in_side_airway : bool
        Every tip sample lies in the approach side's airway labels.
    n_poses, n_samples : int
    worst : dict
        Index of the pose segment where each margin is worst.
    failures : tuple of str
        One line per violated margin.
    tolerance_mm : float
        Numerical tolerance the clearances and the nostril excess were judged with.
    """

    ok: bool
    required_clearance_mm: float
    min_tip_clearance_mm: float
    min_shaft_clearance_mm: float
    max_nostril_excess_mm: float
    max_orientation_step_deg: float
    allowed_orientation_step_deg: float
    tip_in_side_airway: bool
    n_poses: int
    n_samples: int
    worst: dict
    failures: tuple[str, ...]
    tolerance_mm: float = 0.0
    min_face_clearance_mm: float = math.inf

    def to_json(self) -> dict:
        def f(x):
            return float(x) if np.isfinite(x) else (1e9 if x > 0 else -1e9)

        return {
            "ok": self.ok,
            "required_clearance_mm": f(self.required_clearance_mm),
            "min_tip_clearance_mm": f(self.min_tip_clearance_mm),
            "min_shaft_clearance_mm": f(self.min_shaft_clearance_mm),
            "min_face_clearance_mm": f(self.min_face_clearance_mm),
            "max_nostril_excess_mm": f(self.max_nostril_excess_mm),
            "max_orientation_step_deg": f(self.max_orientation_step_deg),
            "allowed_orientation_step_deg": f(self.allowed_orientation_step_deg),
            "tip_in_side_airway": self.tip_in_side_airway,
            "n_poses": self.n_poses,
            "n_samples": self.n_samples,
            "worst": {k: int(v) for k, v in self.worst.items()},
            "failures": list(self.failures),
            "tolerance_mm": self.tolerance_mm,
        }

    def summary(self) -> str:
        face = f", face ≥ {self.min_face_clearance_mm:.2f} mm" if math.isfinite(self.min_face_clearance_mm) else ""
        return (f"tip ≥ {self.min_tip_clearance_mm:.2f} mm, shaft ≥ {self.min_shaft_clearance_mm:.2f} mm{face} "
                f"(need {self.required_clearance_mm:.2f}), nostril excess {self.max_nostril_excess_mm:+.2f} mm, "
                f"largest orientation step {self.max_orientation_step_deg:.1f}°")


class UnsafePlanError(EndoNavError):
    """A plan failed the independent safety check; it carries the report."""

    def __init__(self, report: SafetyReport, what: str = "plan"):
        self.report = report
        super().__init__(f"{what} failed the safety check ({'; '.join(report.failures)}); nothing was returned")


def _slerp_rows(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Slerp between unit vectors a, b (3,) at t (M,), shape (M, 3)."""
    cos = float(np.clip(a @ b, -1.0, 1.0))
    om = math.acos(cos)
    if om < 1e-9:
        v = np.repeat(a[None], len(t), 0)
    elif math.pi - om < 1e-6:  # opposite: any great circle (a planner never does this; it will show as a big step)
        p = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        p /= np.linalg.norm(p)
        v = np.cos(math.pi * t)[:, None] * a + np.sin(math.pi * t)[:, None] * p
    else:
        v = (np.sin((1 - t) * om)[:, None] * a + np.sin(t * om)[:, None] * b) / math.sin(om)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _rim_signed_distance(nostril, pts: np.ndarray) -> np.ndarray:
    """Signed distance of plane points to the outline polygon: + inside, − outside, shape (N,)."""
    from matplotlib.path import Path

    e1, e2 = nostril.plane_basis()
    c = np.asarray(nostril.center_mm, dtype=float)
    rim = np.asarray(nostril.outline_mm, dtype=float) - c
    poly = np.stack([rim @ e1, rim @ e2], axis=1)
    q = np.stack([(pts - c) @ e1, (pts - c) @ e2], axis=1)
    inside = Path(poly).contains_points(q)
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    dist = np.full(len(q), np.inf)
    for s in range(len(a)):  # segment by segment keeps memory flat for long trajectories
        t = np.clip(((q - a[s]) @ ab[s]) / max(float(ab[s] @ ab[s]), 1e-12), 0.0, 1.0)
        dist = np.minimum(dist, np.linalg.norm(q - (a[s] + t[:, None] * ab[s]), axis=1))
    return np.where(inside, dist, -dist)


def _face_clearance(anatomy, side: Side, T: np.ndarray, X: np.ndarray, h: np.ndarray, s_cross: np.ndarray,
                    exits: np.ndarray, length_mm: float, step_mm: float) -> np.ndarray:
    """Smallest SDF on the outer shaft of each tip sample, shape (N,) (``inf`` where nothing is judged).

    The outer shaft starts at the crossing (a tip inside) or at the tip (a tip
    outside the plane) and runs ``length_mm`` back along ``−axis``; samples
    beyond the volume are away from the head and skipped, and without an
    ``exterior`` label the outside reads as tissue, so nothing is judged.
    """
    out = np.full(len(T), np.inf)
    judged = exits | (h >= 0)
    if length_mm <= 0 or not anatomy.has("exterior", side) or not judged.any():
        return out
    start = np.where(exits, s_cross, 0.0)[judged]
    s = np.arange(step_mm, length_mm + 1e-9, step_mm)
    pts = T[judged][:, None, :] - (start[:, None] + s[None, :])[..., None] * X[judged][:, None, :]
    lo, hi = anatomy.bounds_mm()
    in_vol = np.all((pts >= lo) & (pts <= hi), axis=2)
    phi = np.full(in_vol.shape, np.inf)
    phi[in_vol] = anatomy.sdf_at(pts[in_vol])
    out[judged] = phi.min(axis=1)
    return out


def check_trajectory(anatomy, side: Side, poses, scope, clearance_mm: float, *,
                     position_step_mm: float = 0.2, angle_step_deg: float = 0.5, shaft_step_mm: float = 0.25,
                     max_orientation_step_deg: float = 15.0, tolerance_mm: float = 0.01,
                     face_check_mm: float = 20.0) -> SafetyReport:
    """Check a pose trajectory against the anatomy; see the module docstring.

    Parameters
    ----------
    anatomy : Anatomy
    side : {"left", "right"}
        The nostril the shaft must pass.
    poses : sequence of ScopePose (or an object with ``.poses``)
    scope : Endoscope
        Its radius is the nostril margin.
    clearance_mm : float
        ``d_min`` required at the tip and along the shaft (inside, and the
        outer ``face_check_mm`` against the face).
    tolerance_mm : float
        Numerical tolerance on sampled clearances: a trilinear SDF sampled
        every ¼ voxel is only known to a few hundredths of a mm between
        samples, so ``d_min − tolerance`` passes (the physical margin beyond
        the scope radius is ``d_min − radius − tolerance``).

    Returns
    -------
    SafetyReport
    """
    poses = list(getattr(poses, "poses", poses))
    if not poses:
        raise EndoNavError("cannot check an empty trajectory")
    if side not in anatomy.nostrils:
        raise EndoNavError(f"this anatomy has no {side} nostril")
    nostril = anatomy.nostrils[side]
    n_out = np.asarray(nostril.normal, dtype=float)
    c = np.asarray(nostril.center_mm, dtype=float)

    P = np.array([p.position_mm for p in poses], dtype=float).reshape(-1, 3)
    A = np.array([p.shaft_axis for p in poses], dtype=float).reshape(-1, 3)
    tips, axes, seg_of = [P[:1]], [A[:1]], [np.zeros(1, dtype=int)]
    steps = [0.0]
    for i in range(len(poses) - 1):
        d = float(np.linalg.norm(P[i + 1] - P[i]))
        ang = math.degrees(math.acos(float(np.clip(A[i] @ A[i + 1], -1, 1))))
        m = max(1, math.ceil(d / position_step_mm), math.ceil(ang / angle_step_deg))
        t = np.arange(1, m + 1) / m
        tips.append(P[i] + t[:, None] * (P[i + 1] - P[i]))
        axes.append(_slerp_rows(A[i], A[i + 1], t))
        seg_of.append(np.full(m, i))
        R = poses[i].world_T_tip[:3, :3].T @ poses[i + 1].world_T_tip[:3, :3]
        steps.append(math.degrees(math.acos(float(np.clip((np.trace(R) - 1) / 2, -1, 1)))))
    T = np.concatenate(tips)
    X = np.concatenate(axes)
    seg = np.concatenate(seg_of)

    phi_tip = anatomy.sdf_at(T)
    side_air = [e.id for e in anatomy.label_table if e.kind == "air" and e.side in (side, None)]
    in_airway = bool(np.isin(anatomy.label_at(T), side_air).all())

    # Shaft from the tip back to the nostril plane, for tips inside the plane.
    h = (T - c) @ n_out
    an = X @ n_out
    inside_tip = h < 0
    exits = inside_tip & (an < -1e-9)
    never_exits = inside_tip & ~exits  # shaft runs deeper instead of back out of the nostril
    s_cross = np.where(exits, h / np.where(exits, an, -1.0), 0.0)
    k = np.where(exits, np.ceil(s_cross / shaft_step_mm).astype(int), 0)
    sh_min = np.full(len(T), np.inf)
    if k.sum():
        owner = np.repeat(np.arange(len(T)), k + 1)
        first = np.concatenate([[0], np.cumsum(k + 1)[:-1]])
        frac = (np.arange(len(owner)) - first[owner]) / np.maximum(k[owner], 1)
        pts = T[owner] - (frac * s_cross[owner])[:, None] * X[owner]
        per_tip = np.minimum.reduceat(anatomy.sdf_at(pts), first)  # one contiguous run per tip sample
        sh_min[exits] = per_tip[exits]
    sh_min = np.where(exits, sh_min, np.where(never_exits, -np.inf, np.inf))
    crossing = T - s_cross[:, None] * X
    excess = np.full(len(T), -np.inf)
    if exits.any():
        excess[exits] = scope.radius_mm - _rim_signed_distance(nostril, crossing[exits])
    excess[never_exits] = np.inf

    face_min = _face_clearance(anatomy, side, T, X, h, s_cross, exits, face_check_mm, shaft_step_mm)

    min_tip = float(phi_tip.min())
    min_shaft = float(sh_min.min())  # inf when every tip is outside the nostril plane
    max_exc = float(excess.max())
    max_step = float(max(steps))
    failures = []
    need = clearance_mm - tolerance_mm
    if min_tip < need:
        failures.append(f"tip clearance {min_tip:.2f} mm < {clearance_mm:.2f} mm near pose {int(seg[np.argmin(phi_tip)])}")
    if min_shaft < need:
        failures.append(f"shaft clearance {min_shaft:.2f} mm < {clearance_mm:.2f} mm near pose {int(seg[np.argmin(sh_min)])}")
    if face_min.min() < need:
        failures.append(f"outer shaft {face_min.min():.2f} mm from the face < {clearance_mm:.2f} mm near pose "
                        f"{int(seg[np.argmin(face_min)])}")
    if max_exc > tolerance_mm:
        failures.append(f"shaft leaves the {side} nostril opening by {max_exc:.2f} mm near pose {int(seg[np.argmax(excess)])}")
    if max_step > max_orientation_step_deg:
        failures.append(f"orientation step {max_step:.1f}° > {max_orientation_step_deg:.1f}° at pose {int(np.argmax(steps))}")
    if not in_airway:
        failures.append(f"tip leaves the {side} airway")
    worst = {"tip": int(seg[np.argmin(phi_tip)]), "shaft": int(seg[np.argmin(sh_min)]),
             "nostril": int(seg[np.argmax(excess)]), "face": int(seg[np.argmin(face_min)]),
             "orientation_step": int(np.argmax(steps))}
    return SafetyReport(not failures, float(clearance_mm), min_tip, min_shaft, max_exc, max_step,
                        float(max_orientation_step_deg), in_airway, len(poses), int(len(T)), worst, tuple(failures),
                        float(tolerance_mm), float(face_min.min()))
