"""From a plan to an executed, monitored, observed run: IK → TOPP-RA → execution check → execution → camera.

:func:`run_pass` does one pose trajectory (the timed joint spline is checked before
it runs, :func:`endonav.sim.spline_check.check_spline`); :func:`execute_plan` a whole plan
(base placement once for both nostrils, then every pass in order, each pass
warm-started from where the last one ended) and writes the results.

Output directory layout (``execute_plan(..., out_dir)``)::

    report.json                  placement, robot, per-pass summaries, total time
    pass_<k>/joint_trajectory.json   timed joint trajectory (times, q, qd)
    pass_<k>/execution.npz|.json     executed joint states, FK tip frames, times; summary
    pass_<k>/execution.png           tip / rotation speed and joint positions against the limits
    pass_<k>/observations.npz        camera observations along the run (if observed)
    pass_<k>/frames/frame_<step>.png rendered frames (with ``frames=True``)
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from endonav.anatomy.contact import SafetyModel
from endonav.anatomy.ontology import Side
from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import EndoNavError, InternalCheckError, PassInfeasible
from endonav.robot.ik import IKOptions, IKTrajectory, UnreachablePose, solve_trajectory
from endonav.robot.model import RobotSetup, load_robot
from endonav.robot.placement import BasePlacement, place_base
from endonav.robot.reach import (  # noqa: F401  (densify: re-exported)
    DENSIFY_DEG,
    DENSIFY_MM,
    JointPath,
    densify,
    refine_joint_path,
)
from endonav.robot.timing import JointTrajectory, SpeedLimits, time_parameterize
from endonav.robot.trajectory import load_plan
from endonav.sim.execute import DEFAULT_RATE_HZ, ExecutionLog, execute
from endonav.sim.monitor import SafetyLimits, SafetyMonitor
from endonav.sim.spline_check import SplineCheck, check_spline


@dataclass(frozen=True, eq=False)
class PassResult:
    """One executed pass.

    Attributes
    ----------
    name, side : str
    n_poses, n_dense : int
        Planned poses / poses after densification (what IK solved).
    ik : IKTrajectory
        Joint solutions of the dense poses.
    ik_time_s : float
        Wall time of the IK.
    trajectory : JointTrajectory
        The timed trajectory; its duration is the pass's execution time.
    log : ExecutionLog
    observations : Observations or None
    contact : dict or None
        Tissue mode: the monitor's contact statistics over the run
        (:meth:`SafetyMonitor.contact_stats`); None without a safety model.
    safety_model : dict or None
        Tissue mode: the safety model the run was monitored with (its ``to_json``).
    execution_check : SplineCheck or None
        The check of the timed joint spline before it ran: its largest tip deviation from
        the plan, least hard clearance and largest indentation.
    """

    name: str
    side: Side
    n_poses: int
    n_dense: int
    ik: IKTrajectory
    ik_time_s: float
    trajectory: JointTrajectory
    log: ExecutionLog
    observations: object = None
    contact: dict | None = None
    safety_model: dict | None = None
    execution_check: SplineCheck | None = None

    @property
    def completed(self) -> bool:
        return self.log.completed

    def to_json(self) -> dict:
        out = {
            "name": self.name, "side": self.side, "poses": self.n_poses, "dense_poses": self.n_dense,
            "ik": {"time_s": self.ik_time_s, "time_per_pose_ms": 1e3 * self.ik_time_s / max(self.n_dense, 1),
                   "mean_iterations": float(self.ik.iterations.mean()),
                   "max_error_mm": float(self.ik.error_mm.max()), "max_error_deg": float(self.ik.error_deg.max()),
                   "max_joint_step_rad": self.ik.max_joint_step()},
            "execution_time_s": self.trajectory.duration,
            "timing": self.trajectory.stats,
            "execution_check": None if self.execution_check is None else self.execution_check.to_json(),
            "execution": self.log.to_json(),
            "observations": None if self.observations is None else {
                "frames": len(self.observations.poses), "pixels": len(self.observations),
                "pixels_per_structure": self.observations.pixel_counts()},
        }
        if self.safety_model is not None:  # tissue mode only: a plain run's record stays as it was
            out["safety_model"] = self.safety_model
            out["contact"] = self.contact
        return out


def run_pass(setup: RobotSetup, anatomy, poses: list[ScopePose], side: Side, *, name: str = "",
             endoscope: Endoscope | None = None, q_start: np.ndarray | None = None,
             limits: SpeedLimits = SpeedLimits(), safety: SafetyLimits = SafetyLimits(),
             rate_hz: float = DEFAULT_RATE_HZ, ik_options: IKOptions = IKOptions(),
             observe_fps: float | None = None, intrinsics=None, frames_dir=None,
             safety_model: SafetyModel | None = None, joint_path: JointPath | None = None) -> PassResult:
    """IK, time parameterization, monitored execution and (optionally) observation of one pass.

    Parameters
    ----------
    setup : RobotSetup
    anatomy : Anatomy
    poses : list of ScopePose
        Planned poses (world mm).
    side : {"left", "right"}
    endoscope : Endoscope, optional
        The scope of this pass (default the mounted one).
    q_start : ndarray, shape (nq,), optional
        Where the robot is (warm start of the first IK solve).
    observe_fps : float, optional
        Render observations along the executed run at this rate (None: do not).
    safety_model : SafetyModel, optional
        Monitor in tissue mode with these limits (default: the model of a tissue
        view, ``anatomy.tissue_of``, else none); the result then carries the
        contact statistics and the model.
    joint_path : JointPath, optional
        The joint trajectory planning found for these poses
        (:func:`endonav.robot.reach.follow_poses`): executed as planned, no IK here. Without it the
        densified poses are solved here, with solutions added where the joint spline strays from
        the path, as planning adds them (:func:`endonav.robot.reach.refine_joint_path`).

    Raises
    ------
    EndoNavError
        When the anatomy has no ``side`` nostril.
    PassInfeasible
        When IK cannot reach a pose or only by changing the arm's configuration, or the joint spline
        cannot follow the path even with more solutions (stage ``"ik"``; names the planned pose index
        and the residual, the joint step or the spline's distance from the path), or when the timed joint
        spline leaves the planned path or breaks the safety limits (stage ``"execution check"``,
        raised before anything moves; names the time, the distance from the plan and the margin).
    """
    scope = endoscope or setup.endoscope
    # built first: it checks the side has a nostril before any IK is spent on the pass
    monitor = SafetyMonitor(anatomy, side, scope, setup.q_lower, setup.q_upper, setup.velocity_limit,
                            setup.joint_names, safety, safety_model=safety_model)
    t0 = time.perf_counter()
    if joint_path is not None:  # planning solved it already, with its own margin from the limits
        if int(joint_path.source_index.max()) + 1 != len(poses):
            raise EndoNavError(f"the joint path is of {int(joint_path.source_index.max()) + 1} planned poses, "
                               f"not {len(poses)}; expected the path planned for these poses")
        dense, ik, ik_time = list(joint_path.poses), joint_path.ik, joint_path.time_s
    else:
        dense, src = densify(list(poses))
        try:
            ik = solve_trajectory(setup, dense, q_start, ik_options)
        except UnreachablePose as exc:  # name the planned pose, not the dense one
            reason = f"planned pose {src[exc.index]} {exc.reason}"
            raise PassInfeasible(f"{name or side + ' pass'}: {reason}", "ik", reason) from None
        try:
            # more solutions where the joint spline between two would take the tip off the path (as planning does)
            dense, src, ik, _ = refine_joint_path(setup, dense, src, ik, ik_options)
        except UnreachablePose as exc:  # it names the planned pose
            reason = f"planned pose {exc.index} {exc.reason}"
            raise PassInfeasible(f"{name or side + ' pass'}: {reason}", "ik", reason) from None
        ik_time = time.perf_counter() - t0
    nostril = monitor.nostril
    traj = time_parameterize(setup, ik.q, limits, rate_hz,
                             inside=lambda p_mm: (p_mm - nostril.center_mm) @ nostril.normal < 0)
    check = check_spline(setup, anatomy, side, scope, traj, dense, rate_hz, safety, monitor.safety_model)
    if not check.ok:  # what would run is not what was checked: nothing moves
        raise PassInfeasible(f"{name or side + ' pass'}: {check.reason}", "execution check", check.reason)
    log = execute(setup, traj, monitor, rate_hz=rate_hz, name=name, side=side, optics_deg=scope.optics_deg)
    obs = None
    if observe_fps:
        from endonav.sim.render import observe_execution

        obs = observe_execution(anatomy, log, observe_fps, intrinsics=intrinsics, frames_dir=frames_dir)
    if monitor.tissue:
        return PassResult(name, side, len(poses), len(dense), ik, ik_time, traj, log, obs,
                          monitor.contact_stats(), monitor.safety_model.to_json(), check)
    return PassResult(name, side, len(poses), len(dense), ik, ik_time, traj, log, obs, execution_check=check)


@dataclass(frozen=True, eq=False)
class ExecutionReport:
    """A whole executed plan.

    Attributes
    ----------
    setup : RobotSetup
    placement : BasePlacement
    passes : list of PassResult
    failures : list of dict
        Passes that could not be executed (IK failure), with the reason.
    """

    setup: RobotSetup
    placement: BasePlacement
    passes: list
    failures: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failures and all(p.completed for p in self.passes)

    def to_json(self) -> dict:
        return {
            "ok": self.ok,
            "robot": self.setup.to_json(),
            "placement": self.placement.to_json(),
            "passes": [p.to_json() for p in self.passes],
            "failures": self.failures,
            "execution_time_s": {p.name: p.trajectory.duration for p in self.passes},
            "total_execution_time_s": float(sum(p.trajectory.duration for p in self.passes)),
        }


def execute_plan(anatomy, plan, out_dir: Path | str | None = None, *, setup: RobotSetup | None = None,
                 world_T_base_mm: np.ndarray | None = None, patient_position: str = "supine",
                 limits: SpeedLimits = SpeedLimits(), safety: SafetyLimits = SafetyLimits(),
                 rate_hz: float = DEFAULT_RATE_HZ, observe_fps: float | None = 2.0, frames: bool = False,
                 intrinsics=None, progress=None, safety_model: SafetyModel | None = None,
                 joint_paths=None) -> ExecutionReport:
    """Execute every pass of a plan on the simulated robot, monitored, and save the results.

    Parameters
    ----------
    anatomy : Anatomy
    plan : path, JSON text, dict, list, PoseTrajectory or plan object
        See :func:`endonav.robot.trajectory.load_plan`.
    out_dir : path, optional
        Where to write the results (nothing is written when None).
    setup : RobotSetup, optional
        Robot (default the Panda holding the plan's scope).
    world_T_base_mm : ndarray, shape (4, 4), optional
        User-given base pose; default chosen by :func:`endonav.robot.placement.place_base`.
    patient_position : {"supine", "upright"}
        For the automatic placement.
    limits, safety : SpeedLimits, SafetyLimits
    rate_hz : float
        Control rate.
    observe_fps : float or None
        Camera frame rate along the executed runs (None: no observations).
    frames : bool
        Also save rendered PNG frames (needs ``out_dir`` and ``observe_fps``).
    progress : callable(str), optional
        Called with a line of text as each stage proceeds.
    safety_model : SafetyModel, optional
        Monitor every pass in tissue mode (see :func:`run_pass`).
    joint_paths : sequence of JointPath or None, optional
        Per pass, the joint trajectory planning solved for ``setup`` at
        ``world_T_base_mm`` (:attr:`~endonav.planning.pass_plan.PassPlan.joints`):
        executed as planned instead of solving IK again.

    Returns
    -------
    ExecutionReport
    """
    passes = load_plan(plan)
    if not passes:
        raise EndoNavError("the plan has no passes")
    joint_paths = list(joint_paths) if joint_paths is not None else [None] * len(passes)
    if len(joint_paths) != len(passes):
        raise InternalCheckError(f"{len(joint_paths)} joint paths for {len(passes)} passes")
    say = progress or (lambda msg: None)
    first_scope = passes[0][1].scope
    if setup is None:
        setup = load_robot(endoscope=first_scope)
    sides = tuple(s for s in ("left", "right") if s in anatomy.nostrils)
    say("choosing the robot base" if world_T_base_mm is None else "checking the given robot base")
    setup, placement = place_base(setup, anatomy, sides=sides, patient_position=patient_position,
                                  world_T_base_mm=world_T_base_mm)
    say(f"base: {placement.description} (reaches {placement.reached}/{placement.total} test poses, "
        f"joint margin {100 * placement.min_margin:.0f}%)")
    out = Path(out_dir) if out_dir is not None else None
    results, failures, q = [], [], None
    for k, (name, traj) in enumerate(passes, start=1):
        say(f"pass {k}/{len(passes)} ({name}): IK, timing, execution")
        frames_dir = out / f"pass_{k}" / "frames" if (out is not None and frames) else None
        try:
            r = run_pass(setup, anatomy, list(traj.poses), traj.side, name=name, endoscope=traj.scope,
                         q_start=q, limits=limits, safety=safety, rate_hz=rate_hz, observe_fps=observe_fps,
                         intrinsics=intrinsics, frames_dir=frames_dir, safety_model=safety_model,
                         joint_path=joint_paths[k - 1])
        except EndoNavError as exc:
            failures.append({"pass": k, "name": name, "side": traj.side, "reason": str(exc)})
            say(f"pass {k} failed: {exc}")
            continue
        results.append(r)
        q = r.log.q[-1]
        status = "done" if r.completed else r.log.stop.message()
        say(f"pass {k}: {r.trajectory.duration:.1f} s, {status}")
        if out is not None:
            d = out / f"pass_{k}"
            d.mkdir(parents=True, exist_ok=True)
            (d / "joint_trajectory.json").write_text(json.dumps(r.trajectory.to_json()))
            r.log.save(d)
            from endonav.sim.plot import plot_execution

            plot_execution(r.log, setup.q_lower, setup.q_upper, d / "execution.png", limits.tip_mm_s,
                           limits.angular_deg_s, setup.joint_names)
            if r.observations is not None:
                r.observations.save(d / "observations.npz")
    report = ExecutionReport(setup, placement, results, failures)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "report.json").write_text(json.dumps(report.to_json(), indent=1))
    return report
