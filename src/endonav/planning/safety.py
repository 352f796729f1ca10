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

Tissue-aware mode
-----------------
With a :class:`~endonav.anatomy.contact.SafetyModel` (``safety=``, or the
model a planner's *tissue view* carries in ``tissue_of``), the scope may
indent mucosa within the model's limits instead of keeping ``d_min`` from
every wall. Everything is then measured on the *base* anatomy (a tissue
view's navigable ``sdf`` is never read) and the tip and shaft clearance
requirement is replaced, at every tip sample, by the contact limits of
:func:`~endonav.anatomy.contact.shaft_contact` on the shaft from the tip to
the nostril plane (a tip outside the plane: the tip alone):

* indentation ``max(0, r − sdf)`` ≤ ``min(max_indentation_mm, mucosa −
  hard_clearance_mm)``;
* hard clearance (distance from the shaft's surface to bone, cartilage or
  other non-mucosal tissue, from ``anatomy.layers``) ≥ ``hard_clearance_mm``;
* estimated contact force of the shaft ≤ ``max_force_n``.

The face clearance, the nostril rim and the orientation step are judged as
without a model; the tip may lie in tissue (it is the contact limits' to
judge) but not in air of another side. Tip and shaft air clearances are still
measured and reported.

The planner judges its own plans with :data:`PLANNER_TOLERANCE_MM` (none):
the ``tolerance_mm`` slack is for the checks that come after it (the timed
spline, the execution monitor), which sample the motion differently; a
plan whose sampled margins sit inside a limit by less than the tolerance is
the planner's to refuse, not theirs to accept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from endonav.anatomy.contact import SafetyModel, shaft_contact, tissue_base
from endonav.anatomy.ontology import Side
from endonav.errors import EndoNavError

#: The tolerance the planner's own check of a plan allows (mm): none; see the module docstring.
PLANNER_TOLERANCE_MM = 0.0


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
    max_indentation_mm, min_hard_clearance_mm : float
        Tissue mode: the deepest indentation and the least hard clearance of the
        shaft's surface over all samples (0 and ``inf`` without a model).
    peak_force_n : float
        Tissue mode: the largest estimated contact force of one pose sample's shaft.
    contact_length_mm : float
        Tissue mode: tip travel while any part of the shaft indents tissue (a
        step between two tip samples counts half for each end in contact).
    max_shaft_contact_mm : float
        Tissue mode: the longest stretch of shaft in contact at one pose sample.
    structures_touched : tuple of str
        Tissue mode: structure keys of the tissue indented.
    safety_model : dict or None
        The model's ``to_json`` in tissue mode, None without a model.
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
    max_indentation_mm: float = 0.0
    min_hard_clearance_mm: float = math.inf
    peak_force_n: float = 0.0
    contact_length_mm: float = 0.0
    max_shaft_contact_mm: float = 0.0
    structures_touched: tuple[str, ...] = ()
    safety_model: dict | None = None

    @property
    def tissue(self) -> bool:
        """Judged with a tissue safety model (contact limits instead of tip/shaft clearance)."""
        return self.safety_model is not None

    def to_json(self) -> dict:
        def f(x):
            return float(x) if np.isfinite(x) else (1e9 if x > 0 else -1e9)

        out = {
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
        if self.tissue:  # keys only in tissue mode: the report of a plain check stays as it was
            out.update({
                "max_indentation_mm": f(self.max_indentation_mm),
                "min_hard_clearance_mm": f(self.min_hard_clearance_mm),
                "peak_force_n": f(self.peak_force_n),
                "contact_length_mm": f(self.contact_length_mm),
                "max_shaft_contact_mm": f(self.max_shaft_contact_mm),
                "structures_touched": list(self.structures_touched),
                "safety_model": self.safety_model,
            })
        return out

    def summary(self) -> str:
        face = f", face ≥ {self.min_face_clearance_mm:.2f} mm" if math.isfinite(self.min_face_clearance_mm) else ""
        if self.tissue:
            m = self.safety_model
            touched = ", ".join(self.structures_touched) or "nothing"
            return (f"indentation ≤ {self.max_indentation_mm:.2f} mm (limit {m['max_indentation_mm']:.2f}), "
                    f"hard clearance ≥ {self.min_hard_clearance_mm:.2f} mm (need {m['hard_clearance_mm']:.2f}), "
                    f"force ≤ {self.peak_force_n:.2f} N (limit {m['max_force_n']:.2f}), "
                    f"{self.contact_length_mm:.1f} mm of travel in contact (touching {touched}){face}, "
                    f"nostril excess {self.max_nostril_excess_mm:+.2f} mm, "
                    f"largest orientation step {self.max_orientation_step_deg:.1f}°")
        return (f"tip ≥ {self.min_tip_clearance_mm:.2f} mm, shaft ≥ {self.min_shaft_clearance_mm:.2f} mm{face} "
                f"(need {self.required_clearance_mm:.2f}), nostril excess {self.max_nostril_excess_mm:+.2f} mm, "
                f"largest orientation step {self.max_orientation_step_deg:.1f}°")


class UnsafePlanError(EndoNavError):
    """A plan failed the independent safety check; it carries the report."""

    def __init__(self, report: SafetyReport, what: str = "plan"):
        self.report = report
        super().__init__(f"{what} failed the safety check ({'; '.join(report.failures)}); nothing was returned")


def _slerp_rows(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Slerp from unit vector ``a[k]`` to ``b[k]`` at ``t[k]``; a, b shape (M, 3), t shape (M,); shape (M, 3)."""
    om = np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0))
    v = a.copy()
    # opposite: any great circle (a planner never does this; it will show as a big step)
    opposite = math.pi - om < 1e-6
    general = (om >= 1e-9) & ~opposite
    o, tg = om[general], t[general]
    v[general] = (np.sin((1 - tg) * o)[:, None] * a[general] + np.sin(tg * o)[:, None] * b[general]) / np.sin(o)[:, None]
    if opposite.any():
        ao = a[opposite]
        p = np.cross(ao, np.where(np.abs(ao[:, :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
        p /= np.linalg.norm(p, axis=1, keepdims=True)
        to = t[opposite][:, None]
        v[opposite] = np.cos(math.pi * to) * ao + np.sin(math.pi * to) * p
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
                     face_check_mm: float = 20.0, safety: SafetyModel | None = None) -> SafetyReport:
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
        the scope radius is ``d_min − radius − tolerance``). In tissue mode the
        same slack applies to the indentation and hard-clearance limits.
    safety : SafetyModel, optional
        Judge in tissue mode with these limits (module docstring). Default:
        the model of a tissue view (``anatomy.tissue_of``), else no model (the
        clearance check). Either way a tissue view is measured on its base.

    Returns
    -------
    SafetyReport
    """
    anatomy, view_model = tissue_base(anatomy)  # never the view's navigable sdf
    model = safety or view_model
    if model is not None and not isinstance(model, SafetyModel):
        raise EndoNavError(f"safety must be a SafetyModel, got {type(model).__name__}")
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
    # the tip frames' y axes (−roll_up); x = y × z is formed for all poses at once below
    Y = -np.array([p.roll_up for p in poses], dtype=float).reshape(-1, 3)
    # m_i samples on segment i (poses i → i+1) at t = 1/m_i … 1, all segments at once
    d = np.linalg.norm(np.diff(P, axis=0), axis=1)
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", A[:-1], A[1:]), -1, 1)))
    m = np.maximum(1, np.maximum(np.ceil(d / position_step_mm), np.ceil(ang / angle_step_deg))).astype(int)
    seg_s = np.repeat(np.arange(len(m)), m)
    t = (np.arange(len(seg_s)) - (np.cumsum(m) - m)[seg_s] + 1) / m[seg_s]
    T = np.concatenate([P[:1], P[seg_s] + t[:, None] * (P[seg_s + 1] - P[seg_s])])
    X = np.concatenate([A[:1], _slerp_rows(A[seg_s], A[seg_s + 1], t)])
    seg = np.concatenate([np.zeros(1, dtype=int), seg_s])
    # rotation angle between consecutive tip frames R = [x y z]: trace(R_iᵀ R_i+1) = x_i·x_i+1 + y_i·y_i+1 + z_i·z_i+1
    Xf = np.cross(Y, A)
    trace = np.einsum("ij,ij->i", Xf[:-1], Xf[1:]) + np.einsum("ij,ij->i", Y[:-1], Y[1:]) \
        + np.einsum("ij,ij->i", A[:-1], A[1:])
    cos_step = (trace - 1) / 2
    steps = np.concatenate([[0.0], np.degrees(np.arccos(np.clip(cos_step, -1, 1)))])

    phi_tip = anatomy.sdf_at(T)
    side_air = [e.id for e in anatomy.label_table if e.kind == "air" and e.side in (side, None)]
    tip_labels = anatomy.label_at(T)
    if model is None:
        in_airway = bool(np.isin(tip_labels, side_air).all())
    else:  # a tip pressing into the wall is the contact limits' to judge; air of another side is not allowed
        tissue_ids = [0] + [e.id for e in anatomy.label_table if e.kind == "tissue"]
        in_airway = bool(np.isin(tip_labels, side_air + tissue_ids).all())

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
    max_step = float(steps.max())
    failures = []
    need = clearance_mm - tolerance_mm
    tissue = None
    if model is not None:
        tissue = _tissue_contact(anatomy, model, T, X, seg, exits, s_cross, k, scope.radius_mm, tolerance_mm)
        failures += tissue["failures"]
    else:
        if min_tip < need:
            failures.append(f"tip clearance {min_tip:.2f} mm < {clearance_mm:.2f} mm near pose "
                            f"{int(seg[np.argmin(phi_tip)])}")
        if min_shaft < need:
            failures.append(f"shaft clearance {min_shaft:.2f} mm < {clearance_mm:.2f} mm near pose "
                            f"{int(seg[np.argmin(sh_min)])}")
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
    extra = {}
    if tissue is not None:
        worst.update(tissue["worst"])
        extra = {k_: tissue[k_] for k_ in ("max_indentation_mm", "min_hard_clearance_mm", "peak_force_n",
                                           "contact_length_mm", "max_shaft_contact_mm", "structures_touched")}
        extra["safety_model"] = model.to_json()
    return SafetyReport(not failures, float(clearance_mm), min_tip, min_shaft, max_exc, max_step,
                        float(max_orientation_step_deg), in_airway, len(poses), int(len(T)), worst, tuple(failures),
                        float(tolerance_mm), float(face_min.min()), **extra)


def _tissue_contact(anatomy, model: SafetyModel, T: np.ndarray, X: np.ndarray, seg: np.ndarray, exits: np.ndarray,
                    s_cross: np.ndarray, k: np.ndarray, radius_mm: float, tolerance_mm: float) -> dict:
    """Contact limits of every tip sample's shaft (tissue mode of :func:`check_trajectory`).

    Parameters
    ----------
    anatomy : Anatomy
        The base anatomy (not a tissue view).
    T, X : ndarray, shape (N, 3)
        Tip samples and their shaft axes (world mm, unit).
    seg : ndarray of int, shape (N,)
        Pose segment of each tip sample.
    exits : ndarray of bool, shape (N,)
        The tip is inside and the shaft leaves through the nostril plane.
    s_cross : ndarray, shape (N,)
        Distance from the tip back to the nostril plane (where ``exits``).
    k : ndarray of int, shape (N,)
        Shaft intervals from the tip to the plane (the same samples as the clearance check).

    Returns
    -------
    dict
        ``failures`` (one line per violated limit), ``worst`` (pose segment per
        limit) and the report's contact figures.
    """
    # Samples s = 0 … s_cross along each inside shaft (trapezoid lengths); the tip alone where it does not exit.
    m = np.where(exits, k + 1, 1)
    owner = np.repeat(np.arange(len(T)), m)
    first = np.concatenate([[0], np.cumsum(m)[:-1]])
    idx = np.arange(len(owner)) - first[owner]
    ds = np.where(exits, s_cross / np.maximum(k, 1), 0.0)
    pts = T[owner] - (idx * ds[owner])[:, None] * X[owner]
    ends = (idx == 0) | (idx == m[owner] - 1)
    lengths = ds[owner] * np.where(ends, 0.5, 1.0)
    c = shaft_contact(anatomy, model, pts, radius_mm, lengths, shaft_index=owner, tolerance_mm=tolerance_mm)

    touching = np.zeros(len(T), bool)
    touching[owner[c.in_contact]] = True
    travel = np.linalg.norm(np.diff(T, axis=0), axis=1)
    half = 0.5 * (touching[1:].astype(float) + touching[:-1])
    where = {"indentation": int(seg[owner[c.worst["indentation"]]]),
             "hard_clearance": int(seg[owner[c.worst["hard_clearance"]]]),
             "force": int(seg[c.worst["force"]])}
    failures = [f"{line} near pose {where[kind]}" for kind, line in zip(c.violated, c.violations)]
    return {"failures": failures, "worst": where, "max_indentation_mm": c.max_indentation_mm,
            "min_hard_clearance_mm": c.min_hard_clearance_mm, "peak_force_n": c.force_n,
            "contact_length_mm": float((travel * half).sum()), "max_shaft_contact_mm": c.contact_length_mm,
            "structures_touched": c.structures_touched}
