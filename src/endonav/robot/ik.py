"""Inverse kinematics of the scope tip: damped least squares on the full 6-D pose.

The roll about the shaft is part of the target (it turns a 30° scope's view
and the image), so every solve matches position, shaft axis and roll.

One solve iterates the Gauss-Newton step of pinocchio's ``log6`` error with
Levenberg damping; joints are clamped inside their limits (minus a small
margin) and a joint pressed against a limit is removed from the step
(active set), while the redundant degree of freedom drifts away from the
limits through the null space. Along a trajectory each solve is warm-started
from the previous solution, and large pose steps are split into sub-steps, so
consecutive configurations stay close. A joint step over
:data:`MAX_JOINT_STEP_RAD` between neighbouring poses that finer sub-steps do
not remove is the IK changing branch, which the timed joint spline would
execute off the planned path: :func:`step_to` reports it and neither execution
(:func:`solve_trajectory`) nor planning (:func:`endonav.robot.reach.follow_poses`)
follows it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv

from endonav.endoscope.scope import ScopePose
from endonav.errors import EndoNavError
from endonav.robot.model import MM_PER_M, RobotSetup, world_poses_to_base_m

#: Largest joint step between neighbouring poses (at most 1 mm / 1° apart, as ``reach.DENSIFY_MM`` /
#: ``DENSIFY_DEG`` densify them) that still follows the path; normal steps are under 0.1 rad. A larger one
#: is the IK changing branch, which the timed joint spline executes off the planned (checked) path: seen
#: 0.70 rad, the tip 1.8 mm off it for 8 s. Poses farther apart are allowed as much per mm and per degree.
MAX_JOINT_STEP_RAD = 0.2
#: Substeps tried between two neighbouring poses before a step that large is taken as a branch change, mm and deg.
FINE_SUBSTEP = 0.1


@dataclass(frozen=True)
class IKOptions:
    """Tolerances and gains of the DLS solver.

    Attributes
    ----------
    tol_mm, tol_deg : float
        Convergence: tip position and orientation residuals.
    max_iterations : int
        Per solve (per sub-step along a trajectory).
    damping : float
        Levenberg damping (m^2, rad^2) of ``J J^T + damping I``.
    limit_margin_rad : float
        Solutions stay this far inside the joint limits.
    nullspace_gain : float
        Gain of the null-space motion toward mid-range of the joints.
    max_substep_mm, max_substep_deg : float
        Along a trajectory, pose steps larger than this are split.
    restarts : int
        Extra seeds (random, seeded) tried for a cold start.
    """

    tol_mm: float = 0.01
    tol_deg: float = 0.01
    max_iterations: int = 100
    damping: float = 1e-10
    limit_margin_rad: float = 0.02
    nullspace_gain: float = 0.05
    max_substep_mm: float = 2.0
    max_substep_deg: float = 2.0
    restarts: int = 12


@dataclass(frozen=True)
class IKResult:
    """Outcome of one solve.

    Attributes
    ----------
    q : ndarray, shape (nq,)
    converged : bool
    iterations : int
    error_mm, error_deg : float
        Residual tip position / orientation error.
    """

    q: np.ndarray
    converged: bool
    iterations: int
    error_mm: float
    error_deg: float

    def to_json(self) -> dict:
        return {"q": self.q.tolist(), "converged": self.converged, "iterations": self.iterations,
                "error_mm": self.error_mm, "error_deg": self.error_deg}


@dataclass(frozen=True)
class IKTrajectory:
    """Joint solutions along a pose trajectory.

    Attributes
    ----------
    q : ndarray, shape (N, nq)
        One configuration per pose.
    iterations : ndarray of int, shape (N,)
        DLS iterations spent on each pose (all sub-steps).
    error_mm, error_deg : ndarray, shape (N,)
        Residuals at each pose.
    """

    q: np.ndarray
    iterations: np.ndarray
    error_mm: np.ndarray
    error_deg: np.ndarray

    def max_joint_step(self) -> float:
        """Largest joint change between consecutive poses (rad)."""
        return float(np.abs(np.diff(self.q, axis=0)).max()) if len(self.q) > 1 else 0.0

    def to_json(self) -> dict:
        return {"q": self.q.tolist(), "iterations": self.iterations.tolist(),
                "max_error_mm": float(self.error_mm.max()), "max_error_deg": float(self.error_deg.max()),
                "max_joint_step_rad": self.max_joint_step()}


class UnreachablePose(EndoNavError):
    """A pose of a trajectory IK cannot reach; ``index`` is its position, ``reason`` the rest of the message."""

    def __init__(self, index: int, reason: str):
        super().__init__(f"pose {index} {reason}")
        self.index, self.reason = index, reason


def _limits(setup: RobotSetup, margin: float) -> tuple[np.ndarray, np.ndarray]:
    return setup.q_lower + margin, setup.q_upper - margin


def _solver_constants(setup: RobotSetup, margin: float) -> tuple:
    """What every solve with this arm and limit margin needs, computed once per arm (its kinematic cache).

    Returns ``(tip frame id, lower, upper, mid-range, half range, lower + 1e-9, upper - 1e-9)``; the arrays
    of shape (nq,). A solve iterates in Python around pinocchio's calls, so these few array operations
    per call were a fair share of its time.
    """
    key = ("ik_constants", margin)
    cache = setup.kinematic_cache  # the limits are the model's: shared by every placement of the arm
    if key not in cache:
        lo, hi = _limits(setup, margin)
        cache[key] = (setup.tip_frame_id, lo, hi, 0.5 * (lo + hi), 0.5 * (hi - lo), lo + 1e-9, hi - 1e-9)
    return cache[key]


def _norm3(v: np.ndarray) -> float:
    """Euclidean norm of a 3-vector: ``np.linalg.norm``'s value (sqrt of the dot), without its checks."""
    return math.sqrt(float(v @ v))


def _spd_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``A⁻¹ b`` for a symmetric positive definite ``A`` (6, 6) by LAPACK's Cholesky solve; least squares if it is not."""
    _, x, info = dposv(A, b)
    return x if info == 0 else np.linalg.lstsq(A, b, rcond=None)[0]


def solve_ik(setup: RobotSetup, target_m: pin.SE3, q0: np.ndarray, options: IKOptions = IKOptions(),
             data: pin.Data | None = None) -> IKResult:
    """Solve for joint positions placing the scope tip at ``target_m`` (base frame, metres).

    Parameters
    ----------
    setup : RobotSetup
    target_m : pinocchio.SE3
        Desired tip frame in the robot base frame (see :func:`world_pose_to_base_m`).
    q0 : ndarray, shape (nq,)
        Initial guess (the previous solution along a trajectory).
    options : IKOptions
    data : pinocchio.Data, optional
        Reused across calls for speed.
    """
    model = setup.model
    data = data or model.createData()
    fid, lo, hi, mid, half_range, lo_edge, hi_edge = _solver_constants(setup, options.limit_margin_rad)
    tol_m, tol_rad = options.tol_mm / MM_PER_M, math.radians(options.tol_deg)
    # np.clip's value (min of max), without its wrappers: a solve is called per pose of every leg
    q = np.minimum(np.maximum(np.asarray(q0, dtype=float), lo), hi)
    err_p = err_r = np.inf
    best_err, best_it = np.inf, 0
    for it in range(options.max_iterations + 1):
        pin.forwardKinematics(model, data, q)
        tip_M_target = pin.updateFramePlacement(model, data, fid).actInv(target_m)
        err = pin.log6(tip_M_target).vector  # (v, w) in the tip frame
        e0, e1, e2, e3, e4, e5 = err.tolist()  # the two norms from Python floats: faster than on the array
        err_p, err_r = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2), math.sqrt(e3 * e3 + e4 * e4 + e5 * e5)
        if err_p < tol_m and err_r < tol_rad:
            return IKResult(q, True, it, err_p * MM_PER_M, math.degrees(err_r))
        # Give up when the error has stopped shrinking (stuck at a limit or out of reach).
        e = err_p + 0.1 * err_r
        if e < 0.99 * best_err:
            best_err, best_it = e, it
        if it == options.max_iterations or it - best_it > 15:
            break
        J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL)
        J = pin.Jlog6(tip_M_target.inverse()) @ J
        # Joints pressed against a limit and pushed outward drop out of the step. Only a joint at a limit
        # can be, so a configuration clear of every limit takes the step once, with every joint.
        at_limit = ((q <= lo_edge) | (q >= hi_edge)).any()
        lam = options.damping + 1e-3 * min(err_p ** 2 + err_r ** 2, 1e-4)
        far = err_p > 10 * tol_m or err_r > 10 * tol_rad
        Ja, active = J, None  # active None: every joint (J * 1, exactly J)
        for _ in range(3):
            # The damped pseudo-inverse Jaᵀ (Ja Jaᵀ + λI)⁻¹ applied by a Cholesky solve (the matrix is
            # positive definite for λ > 0): a third of the time of forming the inverse.
            A = Ja @ Ja.T
            A.flat[::7] += lam
            if far:
                # Null space: move the redundancy toward mid-range, harder the closer a joint is to a limit.
                # (Only while far from converged: damping leaks a little of it into the task.)
                z = -options.nullspace_gain * ((q - mid) / half_range) ** 3
                if active is not None:
                    z = z * active
                x = _spd_solve(A, np.stack([err, Ja @ z], axis=1))
                dq = Ja.T @ (x[:, 0] - x[:, 1]) + z
            else:
                dq = Ja.T @ _spd_solve(A, err)
            if not at_limit:
                break
            if active is None:
                active = np.ones(model.nv)
            blocked = (((q <= lo_edge) & (dq < 0)) | ((q >= hi_edge) & (dq > 0))) & (active > 0)
            if not blocked.any():
                break
            active[blocked] = 0.0
            Ja = J * active
        # Keep each Newton step modest, so the solve stays on the current IK branch.
        step = np.abs(dq).max()
        if step > 0.3:
            dq *= 0.3 / step
        q = np.minimum(np.maximum(pin.integrate(model, q, dq), lo), hi)
    return IKResult(q, False, it, err_p * MM_PER_M, math.degrees(err_r))


def joint_margin(setup: RobotSetup, q: np.ndarray) -> float:
    """Smallest distance to a joint limit as a fraction of the joint's range."""
    lower, upper, rng = _range(setup)
    return float(np.min(np.minimum(q - lower, upper - q) / rng))


def _range(setup: RobotSetup) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The joint limits and ranges, shape (nq,) each, kept in the arm's kinematic cache (asked per pose)."""
    cache = setup.kinematic_cache
    if "joint_range" not in cache:
        lower, upper = setup.q_lower, setup.q_upper
        cache["joint_range"] = (lower, upper, upper - lower)
    return cache["joint_range"]


def flange_reach_m(setup: RobotSetup, samples: int = 3000) -> tuple[np.ndarray, float]:
    """Shoulder point (base frame, m) and the largest flange distance from it over random configurations.

    The shoulder is the origin of the second joint (on the first joint's axis
    for the usual arms); a flange farther than the reach cannot be placed.
    """
    key = ("flange_reach", samples)
    cache = setup.kinematic_cache  # shared by every placement of this arm: the same kinematics
    if key not in cache:
        model, data = setup.model, setup.model.createData()
        fid = model.getFrameId(setup.flange_frame)
        rng = np.random.default_rng(0)
        pin.framesForwardKinematics(model, data, setup.q_home)
        shoulder = data.oMi[min(2, model.njoints - 1)].translation.copy()
        reach = 0.0
        for q in setup.q_lower + rng.random((samples, model.nq)) * (setup.q_upper - setup.q_lower):
            pin.framesForwardKinematics(model, data, q)
            reach = max(reach, float(np.linalg.norm(data.oMf[fid].translation - shoulder)))
        cache[key] = (shoulder, reach)
    return cache[key]


def solve_ik_cold(setup: RobotSetup, target_m: pin.SE3, options: IKOptions = IKOptions(),
                  data: pin.Data | None = None, seed: int = 0, q_seeds: list | None = None) -> IKResult:
    """Solve without a previous solution: try ``q_home`` and seeded random starts.

    Returns the converged solution with the largest joint-limit margin (or the
    best failure).
    """
    data = data or setup.model.createData()
    shoulder, reach = flange_reach_m(setup)
    flange_m = target_m * tip_T_flange_m(setup)
    beyond_m = np.linalg.norm(flange_m.translation - shoulder) - reach
    if beyond_m > 0:  # hopeless: report how far out of reach instead of iterating
        q = setup.q_home.copy()
        r = solve_ik(setup, target_m, q, dataclasses.replace(options, max_iterations=0), data)
        return IKResult(q, False, 0, max(r.error_mm, beyond_m * MM_PER_M), r.error_deg)
    rng = np.random.default_rng(seed)
    lo, hi = _limits(setup, options.limit_margin_rad)
    # The home configuration, also turned about the first joint to face the target.
    facing = setup.q_home.copy()
    facing[0] = np.clip(np.arctan2(target_m.translation[1], target_m.translation[0]), lo[0], hi[0])
    seeds = [q for q in (q_seeds or []) if q is not None] + [facing, setup.q_home]
    seeds += [lo + rng.random(len(lo)) * (hi - lo) for _ in range(options.restarts)]
    best, best_key = None, None
    for q0 in seeds:
        r = solve_ik(setup, target_m, q0, options, data)
        key = (r.converged, joint_margin(setup, r.q) if r.converged else -r.error_mm - r.error_deg)
        if best_key is None or key > best_key:
            best, best_key = r, key
        if r.converged and key[1] > 0.15:  # comfortably inside the limits: good enough
            break
    return best


def interpolate_se3(a: pin.SE3, b: pin.SE3, n: int, d: np.ndarray | None = None) -> list[pin.SE3]:
    """``n`` poses from ``a`` to ``b`` (excluding ``a``, ending exactly at ``b``): geodesic on SE(3).

    ``d``, shape (6,): ``log6(a⁻¹ b)`` when the caller has it.
    """
    if n <= 1:
        return [b]
    if d is None:
        d = pin.log6(a.actInv(b)).vector
    return [a * pin.exp6(d * (k / n)) for k in range(1, n)] + [b]


def substeps(a: pin.SE3, b: pin.SE3, max_step_mm: float, max_step_deg: float,
             d: np.ndarray | None = None) -> list[pin.SE3]:
    """The geodesic from ``a`` to ``b`` split so no step exceeds ``max_step_mm`` / ``max_step_deg``
    (excluding ``a``, ending exactly at ``b``); ``d`` as in :func:`interpolate_se3`."""
    if d is None:
        d = pin.log6(a.actInv(b)).vector
    n = max(1, int(np.ceil(max(_norm3(d[:3]) * MM_PER_M / max_step_mm, math.degrees(_norm3(d[3:])) / max_step_deg))))
    return interpolate_se3(a, b, n, d)


def tip_T_flange_m(setup: RobotSetup) -> pin.SE3:
    """The inverse of the scope mount as an SE(3) (metres): ``target * tip_T_flange`` is the flange."""
    return pin.SE3(setup.flange_T_tip_m[:3, :3].copy(), setup.flange_T_tip_m[:3, 3].copy()).inverse()


@dataclass(frozen=True)
class IKStep:
    """Sequential IK from the solution of one pose to the next pose (:func:`step_to`).

    Attributes
    ----------
    result : IKResult
        The solution at the next pose (its last substep); ``iterations`` counts every substep tried.
    joint_step_rad : float
        Largest joint change from the previous solution.
    joint : int
        Index of the joint that changes most.
    limit_rad : float
        The largest joint change that follows the pose step: :data:`MAX_JOINT_STEP_RAD` between
        poses at most 1 mm / 1° apart, as much per mm and degree between poses farther apart.
    """

    result: IKResult
    joint_step_rad: float
    joint: int
    limit_rad: float

    @property
    def branch_change(self) -> bool:
        """The step exceeds ``limit_rad`` even in fine substeps: the arm would change configuration."""
        return self.joint_step_rad > self.limit_rad


def step_to(setup: RobotSetup, q: np.ndarray, a_m: pin.SE3, b_m: pin.SE3, options: IKOptions,
            data: pin.Data) -> IKStep:
    """Warm-started IK from ``q`` (the solution at ``a_m``) to ``b_m`` along substeps, with the branch guard.

    The geodesic from ``a_m`` to ``b_m`` is split into ``options.max_substep_mm`` /
    ``max_substep_deg`` substeps; when the converged result is farther from ``q``
    in some joint than the pose step allows (:attr:`IKStep.limit_rad`), the step
    is tried again from ``q`` in :data:`FINE_SUBSTEP` substeps (creeping may stay
    on the branch).

    Parameters
    ----------
    setup : RobotSetup
    q : ndarray, shape (nq,)
        The solution at ``a_m``.
    a_m, b_m : pinocchio.SE3
        Neighbouring tip targets (base frame, metres).
    options : IKOptions
    data : pinocchio.Data

    Returns
    -------
    IKStep
        Whether it converged is ``result.converged``; whether it changes branch, ``branch_change``.
    """
    d = pin.log6(a_m.actInv(b_m)).vector
    limit = MAX_JOINT_STEP_RAD * max(1.0, _norm3(d[:3]) * MM_PER_M, math.degrees(_norm3(d[3:])))
    spent = 0
    for size_mm, size_deg in ((options.max_substep_mm, options.max_substep_deg), (FINE_SUBSTEP, FINE_SUBSTEP)):
        q_k = q
        for sub in substeps(a_m, b_m, size_mm, size_deg, d):
            r = solve_ik(setup, sub, q_k, options, data)
            q_k, spent = r.q, spent + r.iterations
        dq = np.abs(q_k - q)
        j = int(np.argmax(dq))
        if not r.converged or dq[j] <= limit:
            break
    return IKStep(IKResult(r.q, r.converged, spent, r.error_mm, r.error_deg), float(dq[j]), j, float(limit))


def solve_trajectory(setup: RobotSetup, poses: list[ScopePose], q_start: np.ndarray | None = None,
                     options: IKOptions = IKOptions()) -> IKTrajectory:
    """Sequential IK along a pose trajectory, warm-started from the previous solution.

    Parameters
    ----------
    setup : RobotSetup
    poses : list of ScopePose
        World poses (mm), consecutive poses close to each other.
    q_start : ndarray, shape (nq,), optional
        Seed for the first pose (default: multi-start from ``q_home``).
    options : IKOptions

    Raises
    ------
    UnreachablePose
        When a pose cannot be reached, naming its index and the residual, or only with a joint
        step over :data:`MAX_JOINT_STEP_RAD` from the previous pose's solution (a change of
        configuration, which the timed joint spline would execute off the path; poses more than
        1 mm / 1° apart are allowed as much per mm and degree), naming the joint.
    """
    if len(poses) == 0:
        raise EndoNavError("pose trajectory is empty; expected at least one pose")
    data = setup.model.createData()
    targets = world_poses_to_base_m(setup, poses)
    first = solve_ik(setup, targets[0], q_start, options, data) if q_start is not None else None
    if first is None or not first.converged:
        first = solve_ik_cold(setup, targets[0], options, data)
    if not first.converged:
        raise UnreachablePose(0, f"is out of the robot's reach: residual {first.error_mm:.2f} mm, "
                                 f"{first.error_deg:.2f}°; move the robot base or the plan")
    qs, iters, e_mm, e_deg = [first.q], [first.iterations], [first.error_mm], [first.error_deg]
    for i in range(1, len(targets)):
        step = step_to(setup, qs[-1], targets[i - 1], targets[i], options, data)
        r = step.result
        if not r.converged:
            raise UnreachablePose(i, f"is unreachable: residual {r.error_mm:.2f} mm, {r.error_deg:.2f}° "
                                     f"(joint limits or reach); move the robot base or the plan")
        if step.branch_change:
            raise UnreachablePose(i, f"needs a {step.joint_step_rad:.2f} rad step of joint "
                                     f"{setup.joint_names[step.joint]} between neighbouring poses (limit "
                                     f"{step.limit_rad:.2g} rad): the arm would change configuration")
        qs.append(r.q)
        iters.append(r.iterations)
        e_mm.append(r.error_mm)
        e_deg.append(r.error_deg)
    return IKTrajectory(np.array(qs), np.array(iters), np.array(e_mm), np.array(e_deg))
