"""The check of what actually runs, before it runs: the timed joint spline by forward kinematics.

The plan's poses pass the independent check
(:func:`endonav.planning.safety.check_trajectory`) and the joint path solved
for them keeps every joint step between neighbouring poses small
(:data:`endonav.robot.ik.MAX_JOINT_STEP_RAD`), but the robot executes the timed
joint spline through those configurations
(:func:`endonav.robot.timing.time_parameterize`), and between its knots the tip
goes where the joint interpolation takes it. :func:`check_spline` samples the
spline at the control steps :func:`~endonav.sim.execute.execute` runs, computes
the tip poses by forward kinematics and judges them:

* path deviation: every executed tip position lies within
  :data:`MAX_DEVIATION_MM` of the polyline of the (dense) poses the joint path
  was solved for. Normal passes stay within about 0.13 mm (the demo head's
  passes); the spline of a change of IK branch between two dense poses (phantom 91)
  goes 6.5 mm off (the monitor stopped it 1.8 mm off, 0.49 mm from bone), and near a
  singular configuration the spline between two dense solutions of one branch went
  0.73 mm off (phantom 80). Planning now keeps the spline within half this limit or
  refuses the leg (:func:`endonav.robot.reach.refine_joint_path`, its own measure);
  this check verifies it independently;
* safety: every control step is judged, as the monitor will judge it, by
  ``check_trajectory`` with the execution monitor's limits
  (:class:`~endonav.sim.monitor.SafetyLimits`): in tissue mode the contact
  limits of the safety model (indentation, hard clearance, force), else the
  shaft clearance; the nostril rim, the face and the side's airway as the
  check judges them (not the plan's orientation-step rule: a roll about the
  shaft between two control steps moves no part of it). The control steps
  used to be thinned to 0.5 mm / 1° of shaft: on phantom 72 that stepped over
  the step closest to bone (0.539 mm judged, 0.494 mm executed, the limit
  0.5 mm). Judging every step takes about 0.5 s for the 11 000 steps of a
  110 s pass (0.1 s thinned), less than the monitor's own run over them.
  In tissue mode the limits are judged exactly, without the monitor's
  ``contact_tolerance_mm``: that slack keeps a running pass from being stopped
  on a sampling difference, but before anything moves a pass that comes nearer
  than ``hard_clearance_mm`` to bone by the measure (phantom 72's 0.4947 mm)
  is refused, not run.

The measures are the check's own (no new geometry here); the monitor still
checks every control step while the pass runs.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass

import numpy as np

from endonav.anatomy.contact import SafetyModel, tissue_base
from endonav.anatomy.ontology import Side
from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.planning.safety import SafetyReport, check_trajectory
from endonav.robot.model import RobotSetup, forward_kinematics_mm
from endonav.robot.timing import JointTrajectory
from endonav.sim.execute import control_times
from endonav.sim.monitor import SafetyLimits

#: Largest distance of the executed tip from the planned path, mm.
MAX_DEVIATION_MM = 0.5
#: The planned polyline is resampled at this spacing (mm) to measure the deviation: the deviation found is
#: at most half of it more than the exact distance to the polyline (never less).
POLYLINE_STEP_MM = 0.02

#: How :func:`check_trajectory` names the pose of a failure: here a pose is a control step.
_POSE_REF = re.compile(r" (?:near|at) pose (\d+)")


@dataclass(frozen=True, eq=False)
class SplineCheck:
    """The pre-execution check of one timed joint trajectory (:func:`check_spline`).

    Attributes
    ----------
    ok : bool
        Within the deviation limit and the safety model.
    times_s : ndarray, shape (T,)
        The control step times (what :func:`~endonav.sim.execute.execute` runs).
    deviation_mm : ndarray, shape (T,)
        Distance of the tip at each control step from the planned path.
    deviation_limit_mm : float
    safety : SafetyReport
        :func:`~endonav.planning.safety.check_trajectory` of the tip poses of every control step.
    failures : tuple of str
        One line per failure, naming the time, the distance from the plan and the margin broken.
    time_s : float
        Wall time of the check.
    """

    ok: bool
    times_s: np.ndarray
    deviation_mm: np.ndarray
    deviation_limit_mm: float
    safety: SafetyReport
    failures: tuple[str, ...]
    time_s: float

    @property
    def max_deviation_mm(self) -> float:
        """Largest distance of the executed tip from the planned path."""
        return float(self.deviation_mm.max())

    @property
    def max_deviation_time_s(self) -> float:
        """When the tip is farthest from the planned path (s from the start)."""
        return float(self.times_s[int(np.argmax(self.deviation_mm))])

    @property
    def min_hard_clearance_mm(self) -> float:
        """Least hard clearance of the shaft along the spline (``inf`` without a safety model)."""
        return self.safety.min_hard_clearance_mm

    @property
    def max_indentation_mm(self) -> float:
        """Largest indentation of the shaft along the spline (0 without a safety model)."""
        return self.safety.max_indentation_mm

    @property
    def reason(self) -> str:
        """The first failure (empty when ok)."""
        return self.failures[0] if self.failures else ""

    def to_json(self) -> dict:
        s = self.safety.to_json()
        out = {"ok": self.ok, "max_deviation_mm": self.max_deviation_mm,
               "max_deviation_time_s": self.max_deviation_time_s, "deviation_limit_mm": self.deviation_limit_mm,
               "samples": int(len(self.times_s)),
               "min_shaft_clearance_mm": s["min_shaft_clearance_mm"],
               "max_nostril_excess_mm": s["max_nostril_excess_mm"], "failures": list(self.failures),
               "time_s": round(self.time_s, 4)}
        if self.safety.tissue:
            out.update({k: s[k] for k in ("min_hard_clearance_mm", "max_indentation_mm", "peak_force_n")})
        return out


def path_deviation_mm(p_tip_mm: np.ndarray, p_path_mm: np.ndarray) -> np.ndarray:
    """Distance of tip positions from a polyline, via its points every :data:`POLYLINE_STEP_MM` (k-d tree).

    Parameters
    ----------
    p_tip_mm : ndarray, shape (T, 3)
    p_path_mm : ndarray, shape (M, 3)
        The polyline's vertices, in order.

    Returns
    -------
    ndarray, shape (T,)
        At least the exact distance and at most ``POLYLINE_STEP_MM / 2`` more.
    """
    from scipy.spatial import cKDTree

    seg = np.diff(p_path_mm, axis=0)
    n = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / POLYLINE_STEP_MM)).astype(int)
    owner = np.repeat(np.arange(len(seg)), n)
    t = (np.arange(len(owner)) - (np.cumsum(n) - n)[owner]) / n[owner]
    p_line_mm = np.concatenate([p_path_mm[owner] + t[:, None] * seg[owner], p_path_mm[-1:]])
    return cKDTree(p_line_mm).query(p_tip_mm)[0]


def check_spline(setup: RobotSetup, anatomy, side: Side, scope: Endoscope, trajectory: JointTrajectory,
                 planned: list[ScopePose], rate_hz: float, limits: SafetyLimits = SafetyLimits(),
                 safety_model: SafetyModel | None = None) -> SplineCheck:
    """Judge the tip poses a timed joint trajectory will run, before it runs (module docstring).

    Parameters
    ----------
    setup : RobotSetup
    anatomy : Anatomy
        A tissue view is measured on its base (as the check and the monitor do).
    side : {"left", "right"}
    scope : Endoscope
    trajectory : JointTrajectory
    planned : list of ScopePose
        The poses the joint path was solved for (densified), in order: the planned path.
    rate_hz : float
        The control rate execution runs at.
    limits : SafetyLimits
        The monitor's limits (shaft sampling, clearance margin, face length; not its slack).
    safety_model : SafetyModel, optional
        Tissue mode with these limits (default: the model of a tissue view, else none).

    Returns
    -------
    SplineCheck
    """
    t0 = time.perf_counter()
    times_s = control_times(trajectory.duration, rate_hz)
    world_T_tip_mm = forward_kinematics_mm(setup, np.atleast_2d(trajectory.sample(times_s)[0]))
    deviation_mm = path_deviation_mm(world_T_tip_mm[:, :3, 3], np.array([p.position_mm for p in planned]))
    model = safety_model or tissue_base(anatomy)[1]
    # forward kinematics gives orthonormal frames: the poses are built without re-normalizing
    poses = [ScopePose(T[:3, 3], T[:3, 2], -T[:3, 1], scope.optics_deg) for T in world_T_tip_mm]
    report = check_trajectory(
        anatomy, side, poses, scope,
        scope.radius_mm + (0.0 if model is not None else limits.clearance_margin_mm),
        # a control step moves less than the check's interpolation steps (0.2 mm, 0.5°): none is subdivided
        shaft_step_mm=limits.shaft_step_mm,
        tolerance_mm=0.0,  # the limits exactly (module docstring); the monitor keeps its slack
        face_check_mm=limits.external_check_mm, safety=model,
        # The plan's smoothness rule (a frame step between planned poses) is not a measure of the executed
        # shaft: a roll about the shaft (an angled scope turned on its adapter) moves no part of it.
        max_orientation_step_deg=np.inf)
    failures = []
    k = int(np.argmax(deviation_mm))
    if deviation_mm[k] > MAX_DEVIATION_MM:
        failures.append(f"at t = {times_s[k]:.2f} s the executed tip is {deviation_mm[k]:.2f} mm from the "
                        f"planned path (limit {MAX_DEVIATION_MM:.2f} mm)")
    for line in report.failures:
        ref = _POSE_REF.search(line)
        if ref is None:  # not located (the tip leaving the airway)
            failures.append(f"the executed scope fails the safety check: {line}")
            continue
        i = min(int(ref.group(1)), len(times_s) - 1)
        failures.append(f"at t = {times_s[i]:.2f} s, {deviation_mm[i]:.2f} mm from the planned path, the "
                        f"executed scope fails the safety check: {_POSE_REF.sub('', line)}")
    return SplineCheck(not failures, times_s, deviation_mm, MAX_DEVIATION_MM, report, tuple(failures),
                       time.perf_counter() - t0)
