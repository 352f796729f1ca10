"""An independent safety monitor for executed scope motion.

It re-checks, at every control step, what the planner is supposed to
guarantee, with its own code (it does not import :mod:`endonav.planning`), on
the pose the robot actually reaches (forward kinematics):

* ``shaft_clearance``: every point of the shaft inside the patient, from the
  tip back to where the shaft crosses the nostril plane, is at least
  ``radius + clearance_margin`` from tissue (anatomy SDF, sampled every
  ``shaft_step_mm``); a tip still outside the nostril plane must itself be
  clear (a tip beyond the scanned volume is away from the head: not checked);
* ``face_clearance``: the first ``external_check_mm`` of shaft outside the
  nostril plane does not touch the face (nose tip, lip), where the anatomy
  labels the air outside the face (``exterior``; skipped otherwise, since an
  unlabelled outside reads as tissue);
* ``nostril``: where the shaft crosses the nostril plane it lies inside the
  opening by at least the shaft radius (the nostril is the pivot), and the
  shaft does leave the nose through that plane;
* ``insertion_depth``: no more than the working length is inside;
* ``joint_limit`` / ``joint_velocity``: every joint within the robot's limits.

The first failed check stops the run; :class:`SafetyViolation` says where
(step, time, which check, the value and the limit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from endonav.anatomy.ontology import Side
from endonav.endoscope.scope import Endoscope
from endonav.errors import EndoNavError

#: A shaft crossing the nostril plane this close to the nostril centre is treated as inserted.
NEAR_NOSTRIL_MM = 30.0


@dataclass(frozen=True)
class SafetyLimits:
    """Thresholds of the monitor.

    Attributes
    ----------
    clearance_margin_mm : float
        Extra distance to tissue beyond the shaft radius (0: the shaft must not touch).
    nostril_margin_mm : float
        Extra distance to the nostril rim beyond the shaft radius.
    shaft_step_mm : float
        Spacing of the clearance samples along the shaft.
    joint_tolerance_rad : float
        Numerical slack on joint position limits.
    velocity_tolerance : float
        Allowed fraction over the joint velocity limits.
    external_check_mm : float
        Length of shaft outside the nostril plane checked against the face (0: off).
    """

    clearance_margin_mm: float = 0.0
    nostril_margin_mm: float = 0.0
    shaft_step_mm: float = 0.5
    joint_tolerance_rad: float = 1e-6
    velocity_tolerance: float = 0.01
    external_check_mm: float = 20.0

    def to_json(self) -> dict:
        return {"clearance_margin_mm": self.clearance_margin_mm, "nostril_margin_mm": self.nostril_margin_mm,
                "shaft_step_mm": self.shaft_step_mm, "joint_tolerance_rad": self.joint_tolerance_rad,
                "velocity_tolerance": self.velocity_tolerance, "external_check_mm": self.external_check_mm}


@dataclass(frozen=True)
class SafetyViolation:
    """Why and where the monitor stopped a run.

    Attributes
    ----------
    step : int
        Control step index.
    time_s : float
    check : str
        ``shaft_clearance``, ``face_clearance``, ``nostril``, ``insertion_depth``, ``joint_limit``
        or ``joint_velocity``.
    value, limit : float
        Measured value and the limit it broke (mm, rad or rad/s).
    detail : str
        Where on the shaft / which joint, in words.
    point_mm : list of float or None
        The offending point (clearance, nostril checks).
    """

    step: int
    time_s: float
    check: str
    value: float
    limit: float
    detail: str
    point_mm: list | None = None

    def message(self) -> str:
        return (f"safety stop at step {self.step} (t = {self.time_s:.2f} s): {self.check} "
                f"{self.value:.3f} vs limit {self.limit:.3f}; {self.detail}")

    def to_json(self) -> dict:
        return {"step": self.step, "time_s": self.time_s, "check": self.check, "value": self.value,
                "limit": self.limit, "detail": self.detail, "point_mm": self.point_mm, "message": self.message()}


class SafetyMonitor:
    """Checks each executed step of one pass through one nostril.

    Parameters
    ----------
    anatomy : Anatomy
    side : {"left", "right"}
        The nostril the shaft must pass.
    endoscope : Endoscope
    q_lower, q_upper, velocity_limit : ndarray, shape (nq,)
        Robot joint limits.
    joint_names : sequence of str
    limits : SafetyLimits
    """

    def __init__(self, anatomy, side: Side, endoscope: Endoscope, q_lower, q_upper, velocity_limit=None,
                 joint_names=(), limits: SafetyLimits = SafetyLimits()) -> None:
        if side not in anatomy.nostrils:
            raise EndoNavError(f"the anatomy has no {side} nostril; it has {sorted(anatomy.nostrils)}")
        self.anatomy, self.side, self.endoscope, self.limits = anatomy, side, endoscope, limits
        self.nostril = anatomy.nostrils[side]
        self.q_lower, self.q_upper = np.asarray(q_lower, float), np.asarray(q_upper, float)
        self.velocity_limit = None if velocity_limit is None else np.asarray(velocity_limit, float)
        self.joint_names = list(joint_names) or [f"joint {i + 1}" for i in range(len(self.q_lower))]
        self._bounds = anatomy.bounds_mm()
        self._check_face = limits.external_check_mm > 0 and anatomy.has("exterior", side)
        # The opening in its plane's 2-D coordinates, prepared once (same test as Nostril.contains).
        from matplotlib.path import Path as _Path

        self._u, self._v = self.nostril.plane_basis()
        rel = self.nostril.outline_mm - self.nostril.center_mm
        self._poly = np.stack([rel @ self._u, rel @ self._v], axis=1)
        self._poly_path = _Path(self._poly)
        self._seg_a = self._poly
        self._seg_ab = np.roll(self._poly, -1, axis=0) - self._poly
        self._seg_len2 = (self._seg_ab ** 2).sum(1)

    def to_json(self) -> dict:
        return {"side": self.side, "scope_radius_mm": self.endoscope.radius_mm, "limits": self.limits.to_json()}

    # ----------------------------------------------------------------- checks
    def check_joints(self, step: int, time_s: float, q: np.ndarray, qd: np.ndarray | None = None):
        """Joint position (and velocity) limits; a :class:`SafetyViolation` or None."""
        tol = self.limits.joint_tolerance_rad
        below, above = q < self.q_lower - tol, q > self.q_upper + tol
        if below.any() or above.any():
            j = int(np.argmax(below | above))
            lim = self.q_lower[j] if below[j] else self.q_upper[j]
            return SafetyViolation(step, time_s, "joint_limit", float(q[j]), float(lim),
                                   f"{self.joint_names[j]} {'below' if below[j] else 'above'} its limit")
        if qd is not None and self.velocity_limit is not None:
            ratio = np.abs(qd) / self.velocity_limit
            j = int(np.argmax(ratio))
            if ratio[j] > 1.0 + self.limits.velocity_tolerance:
                return SafetyViolation(step, time_s, "joint_velocity", float(abs(qd[j])),
                                       float(self.velocity_limit[j]), f"{self.joint_names[j]} too fast")
        return None

    def check_shaft(self, step: int, time_s: float, world_T_tip_mm: np.ndarray):
        """Shaft clearance, nostril pivot and insertion depth for a tip frame; a violation or None."""
        p_tip_mm = world_T_tip_mm[:3, 3]
        shaft = world_T_tip_mm[:3, 2] / np.linalg.norm(world_T_tip_mm[:3, 2])
        n = self.nostril
        radius = self.endoscope.radius_mm
        need = radius + self.limits.clearance_margin_mm
        height_mm = float((p_tip_mm - n.center_mm) @ n.normal)  # > 0: tip outside the nostril plane
        inside_volume = bool(np.all((p_tip_mm >= self._bounds[0]) & (p_tip_mm <= self._bounds[1])))
        if height_mm >= 0:  # tip in front of the nostril plane: only the tip and shaft can touch the face
            if inside_volume:
                phi = float(self.anatomy.sdf_at(p_tip_mm[None])[0])
                if phi < need:
                    return SafetyViolation(step, time_s, "shaft_clearance", phi, need,
                                           "the tip (outside the nostril) is too close to tissue",
                                           p_tip_mm.tolist())
            return self._check_face_clearance(step, time_s, p_tip_mm, shaft, 0.0)
        along = float(shaft @ n.normal)  # < 0 when the shaft points into the nose
        through_nose = along < -1e-6 and np.linalg.norm(
            p_tip_mm - (height_mm / along) * shaft - n.center_mm) < NEAR_NOSTRIL_MM
        if not inside_volume and not through_nose:
            return None  # behind the nostril plane but nowhere near the head
        if along > -1e-6:
            return SafetyViolation(step, time_s, "nostril", along, 0.0,
                                   "the tip is inside but the shaft does not leave through the nostril plane",
                                   p_tip_mm.tolist())
        s_cross = height_mm / along  # distance from the tip back to the nostril plane
        if s_cross > self.endoscope.working_length_mm:
            return SafetyViolation(step, time_s, "insertion_depth", s_cross, self.endoscope.working_length_mm,
                                   "more than the working length is inside the nose")
        s = np.append(np.arange(0.0, s_cross, self.limits.shaft_step_mm), s_cross)
        pts = p_tip_mm[None] - s[:, None] * shaft[None]
        phi = self.anatomy.sdf_at(pts)
        k = int(np.argmin(phi))
        if phi[k] < need:
            return SafetyViolation(step, time_s, "shaft_clearance", float(phi[k]), need,
                                   f"shaft {s[k]:.1f} mm behind the tip is too close to tissue", pts[k].tolist())
        crossing = pts[-1]
        rim_need = radius + self.limits.nostril_margin_mm
        rim = self._rim_distance(crossing)  # equivalent to n.contains(crossing, margin_mm=rim_need)
        if rim < rim_need:
            return SafetyViolation(step, time_s, "nostril", rim, rim_need,
                                   f"the shaft crosses the {self.side} nostril plane outside the opening "
                                   f"(less than {rim_need:.2f} mm inside the rim)", crossing.tolist())
        return self._check_face_clearance(step, time_s, p_tip_mm, shaft, s_cross)

    def _check_face_clearance(self, step, time_s, p_tip_mm, shaft, s_from_mm: float):
        """The shaft from ``s_from_mm`` behind the tip, for ``external_check_mm``, keeps a radius from tissue."""
        if not self._check_face:
            return None
        s = np.arange(s_from_mm + self.limits.shaft_step_mm, s_from_mm + self.limits.external_check_mm + 1e-9,
                      self.limits.shaft_step_mm)
        pts = p_tip_mm[None] - s[:, None] * shaft[None]
        pts = pts[np.all((pts >= self._bounds[0]) & (pts <= self._bounds[1]), axis=1)]
        if not len(pts):
            return None
        phi = self.anatomy.sdf_at(pts)
        k = int(np.argmin(phi))
        radius = self.endoscope.radius_mm
        if phi[k] < radius:
            return SafetyViolation(step, time_s, "face_clearance", float(phi[k]), radius,
                                   "the shaft outside the nose touches the face", pts[k].tolist())
        return None

    def _rim_distance(self, p_mm: np.ndarray) -> float:
        """Signed distance of a nostril-plane point to the rim (mm, positive inside the opening)."""
        rel = p_mm - self.nostril.center_mm
        q = np.array([rel @ self._u, rel @ self._v])
        a, ab = self._seg_a, self._seg_ab
        t = np.clip(((q - a) * ab).sum(1) / self._seg_len2, 0, 1)
        diff = q - (a + t[:, None] * ab)
        d = float(np.sqrt((diff ** 2).sum(1).min()))
        return d if bool(self._poly_path.contains_point(q)) else -d

    def check(self, step: int, time_s: float, q: np.ndarray, world_T_tip_mm: np.ndarray,
              qd: np.ndarray | None = None):
        """All checks for one control step; the first :class:`SafetyViolation` or None."""
        return self.check_joints(step, time_s, q, qd) or self.check_shaft(step, time_s, world_T_tip_mm)
