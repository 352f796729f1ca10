"""Can the arm hold these poses? Reachability for the planner, warm-started and cached per side.

The planner chooses viewpoints, shaft orientations and rolls from the anatomy
alone; whether the arm can hold them depends on its joint limits, its base
placement and the scope mount. This module answers that question with the
same solver execution uses, so that a plan handed to execution carries the
joint trajectory that realises it:

* :func:`reach_pose` — one pose, cold (multi-start) IK, cached by pose: used
  to rank viewpoints and next-best views (a pose the arm cannot hold at all is
  replaced by the best one it can);
* :func:`follow_poses` — a whole pass: the poses densified as execution
  densifies them, then sequential IK warm-started from the previous solution,
  from several start configurations (the scope is outside the face at the
  start of a pass, where the arm may change configuration freely); the start
  whose path keeps the largest joint-limit margin wins. A pose that no start
  reaches raises :class:`UnreachablePose` naming the *planned* pose;
* :func:`refine_joint_path` — where the joint spline through the solutions (what the
  robot runs) takes the tip more than :data:`MAX_SPLINE_DEVIATION_MM` off the path
  (near a singular configuration), more solutions between them: the joint path a plan
  carries keeps to its poses as the execution check then verifies.

Planned configurations keep :attr:`ReachOptions.limit_margin_rad` from every
joint limit, wider than execution's own clamp, so execution of the planned
joint trajectory never presses against a limit.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from endonav.endoscope.scope import ScopePose
from endonav.errors import EndoNavError
from endonav.robot.ik import (
    MAX_JOINT_STEP_RAD,
    IKOptions,
    flange_reach_m,
    IKResult,
    IKTrajectory,
    UnreachablePose,
    joint_margin,
    solve_ik,
    solve_ik_cold,
    step_to,
)
from endonav.robot.model import (
    RobotSetup,
    forward_kinematics_mm,
    orthonormal,
    world_pose_to_base_m,
    world_poses_to_base_m,
)
from endonav.robot.timing import joint_spline

__all__ = ["ArmReach", "JointPath", "MAX_JOINT_STEP_RAD", "MAX_SPLINE_DEVIATION_MM", "ReachOptions", "SPLINE_CONTEXT",
           "UnreachablePose", "arm_reach", "densify", "extend_path", "follow_poses", "manipulability", "reach_pose",
           "refine_joint_path", "spline_deviation_mm"]

#: Pose trajectories are densified to at most this tip step / rotation step before IK.
DENSIFY_MM, DENSIFY_DEG = 1.0, 1.0

#: The joint spline through a joint path (what the robot runs, :func:`endonav.robot.timing.joint_spline`) keeps
#: its tip this close to the path of the poses solved for, mm (:func:`refine_joint_path`): half the execution
#: check's limit (:data:`endonav.sim.spline_check.MAX_DEVIATION_MM`, 0.5 mm), the rest left for what the
#: samples here miss. Most paths stay within 0.15 mm; near a singular configuration the joints turn far per
#: degree of the scope and the spline between two IK solutions strays (phantom 80: 0.73 mm between dense
#: poses 0.9° apart, the smallest singular value of the tip Jacobian a tenth of its neighbours').
MAX_SPLINE_DEVIATION_MM = 0.25
#: Points of the spline judged between two consecutive configurations (the execution check judges every
#: 100 Hz control step: 5 to 20 of them per dense step).
SPLINE_SAMPLES = 8
#: A dense step is halved at most this many times (to 1/64) before the spline is taken as unable to follow it.
MAX_HALVINGS = 6
#: Segments before the join judged again when a path is extended: the old end of the spline changes shape
#: there, the change fading about fourfold per knot.
REJUDGED_SEGMENTS = 4
#: Configurations before the first segment judged that the spline is fitted through (:func:`spline_deviation_mm`):
#: a cubic spline's dependence on a knot fades about fourfold per knot, so beyond 8 the stretch judged is the
#: whole path's spline to 1e-4 of the change (microns at the tip), and an extended path is judged in time
#: that does not grow with the length of the pass.
SPLINE_CONTEXT = 8


def _poses_between(world_R_a: np.ndarray, p_a_mm: np.ndarray, p_b_mm: np.ndarray, w: np.ndarray, t: np.ndarray,
                   optics_deg) -> list[ScopePose]:
    """Poses fractions ``t`` of the way from poses ``a`` to ``b``: tip linearly, orientation by slerp.

    The slerp is ``R_a · exp3(w t)`` (Rodrigues' formula, as pinocchio's ``exp3``), all at once.

    Parameters
    ----------
    world_R_a : ndarray, shape (K, 3, 3)
        The tip frames' rotations at ``a``.
    p_a_mm, p_b_mm : ndarray, shape (K, 3)
        The tips at ``a`` and ``b``.
    w : ndarray, shape (K, 3)
        The rotation from ``a`` to ``b`` (``log3``, in ``a``'s frame).
    t : ndarray, shape (K,)
    optics_deg : sequence of float, length K
        Each pose's optics (``b``'s).
    """
    angle = np.linalg.norm(w, axis=1)
    u = w / np.where(angle > 1e-12, angle, 1.0)[:, None]
    theta = angle * t
    K = np.zeros((len(t), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -u[:, 2], u[:, 1], -u[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = u[:, 2], -u[:, 1], u[:, 0]
    R = world_R_a @ (np.eye(3) + np.sin(theta)[:, None, None] * K + (1 - np.cos(theta))[:, None, None] * (K @ K))
    p_mm = (1 - t)[:, None] * p_a_mm + t[:, None] * p_b_mm
    # the tip frame's z is the shaft, its −y the roll reference (ScopePose.world_T_tip)
    return [ScopePose(p_mm[j], R[j, :, 2].copy(), -R[j, :, 1], float(optics_deg[j])) for j in range(len(t))]


def _pose_between(a: ScopePose, b: ScopePose, t: float) -> ScopePose:
    """The pose a fraction ``t`` of the way from ``a`` to ``b``, as :func:`densify` interpolates."""
    Ra = a.world_T_tip[:3, :3]
    w = pin.log3(orthonormal(Ra.T @ b.world_T_tip[:3, :3]))
    return _poses_between(Ra[None], a.position_mm[None], b.position_mm[None], w[None], np.array([t]),
                          [b.optics_deg])[0]


def densify(poses: list[ScopePose], max_step_mm: float = DENSIFY_MM,
            max_step_deg: float = DENSIFY_DEG) -> tuple[list[ScopePose], np.ndarray]:
    """Insert poses so consecutive ones differ by at most ``max_step_mm`` / ``max_step_deg``.

    Tip positions are interpolated linearly and orientations by slerp, so the
    shaft pivots smoothly between planned poses.

    Returns
    -------
    poses : list of ScopePose
    source_index : ndarray of int, shape (M,)
        For each dense pose, the planned pose it ends at (the planned poses
        themselves are kept).
    """
    if len(poses) < 2:
        return list(poses), np.zeros(len(poses), dtype=np.int64)
    frames = [p.world_T_tip for p in poses]
    world_R_tip = np.array([T[:3, :3] for T in frames])  # (P, 3, 3)
    p_mm = np.array([T[:3, 3] for T in frames])
    # per step: the rotation from one planned pose to the next (in the first's frame) and how many parts
    w = np.array([pin.log3(orthonormal(Ra.T @ Rb)) for Ra, Rb in zip(world_R_tip[:-1], world_R_tip[1:])])
    angle = np.linalg.norm(w, axis=1)
    n = np.ceil(np.maximum.reduce([np.linalg.norm(np.diff(p_mm, axis=0), axis=1) / max_step_mm,
                                   np.rad2deg(angle) / max_step_deg, np.ones(len(w))])).astype(np.int64)
    # the poses between, all steps at once: step i gets k / n_i for k = 1 … n_i − 1
    step = np.repeat(np.arange(len(w)), n - 1)
    k = np.arange(len(step)) - np.repeat(np.cumsum(n - 1) - (n - 1), n - 1) + 1
    t = k / n[step]
    between = _poses_between(world_R_tip[step], p_mm[step], p_mm[step + 1], w[step], t,
                             [poses[i + 1].optics_deg for i in step.tolist()])
    out, src, j = [poses[0]], [0], 0
    for i in range(1, len(poses)):
        out.extend(between[j:j + n[i - 1] - 1])
        j += n[i - 1] - 1
        out.append(poses[i])
        src.extend([i] * int(n[i - 1]))
    return out, np.array(src)


@dataclass(frozen=True)
class ReachOptions:
    """How hard reachability is looked for, and how far from the limits planned configurations stay.

    Attributes
    ----------
    limit_margin_rad : float
        Planned configurations stay this far inside every joint limit (execution
        clamps at ``IKOptions.limit_margin_rad``, 0.02 rad, so planning's is wider).
    n_starts : int
        Start configurations tried for a pass (the previous pass's end, then cold
        solutions of the first pose with the largest margins).
    good_margin : float
        A pass path whose smallest joint-limit margin (fraction of each joint's
        range) is at least this is taken without trying the other starts.
    probe_restarts : int
        Random restarts of the cold solve that answers "does the arm hold this pose?"
        (:func:`reach_pose`), after the home configuration turned to face the target and the
        home configuration itself. On the 1636 such questions of the arm-reach tests (two arms,
        a base placed badly on purpose) every pose the arm held was found from the first start,
        while the 12 restarts of the poses it did not hold took 70 % of all IK iterations. On
        arbitrary arm configurations the restarts do matter (12 of 150 found only by a restart),
        so the start configurations of a pass's joint path keep :class:`IKOptions`' 12.
    """

    limit_margin_rad: float = 0.05
    n_starts: int = 3
    good_margin: float = 0.05
    probe_restarts: int = 4

    def ik_options(self) -> IKOptions:
        return IKOptions(limit_margin_rad=self.limit_margin_rad)

    def probe_options(self) -> IKOptions:
        """The IK options of a reachability question (:attr:`probe_restarts` random restarts)."""
        return dataclasses.replace(self.ik_options(), restarts=self.probe_restarts)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(eq=False)
class ArmReach:
    """The arm as the planner asks it: a placed robot, options, and the answers so far.

    One per examination side (created by :func:`arm_reach`); the caches make the
    repeated questions of one side (the same viewpoint asked by the viewpoint
    stage and the planner, extra views around it) cost one solve.

    Attributes
    ----------
    setup : RobotSetup
        The arm, its base placed.
    options : ReachOptions
    poses : dict
        Cold IK results by rounded pose (:func:`reach_pose`).
    asked, refused : int
        Poses asked and found out of reach (for the report).
    """

    setup: RobotSetup
    options: ReachOptions = field(default_factory=ReachOptions)
    poses: dict = field(default_factory=dict, repr=False)
    asked: int = 0
    refused: int = 0

    def __post_init__(self) -> None:
        self.data = self.setup.model.createData()

    def reachable(self, pose: ScopePose) -> bool:
        """True when the arm holds ``pose`` with the planning margin (cold IK, cached)."""
        return reach_pose(self, pose).converged

    def flange_within_reach(self, p_tip_mm: np.ndarray, shaft_axes: np.ndarray, roll_up: np.ndarray) -> np.ndarray:
        """Whether the flange of each tip pose lies inside the arm's reach sphere (a necessary condition).

        The flange of a pose is the mount undone (``world_T_tip · tip_T_flange``); it must lie
        within the largest flange distance from the shoulder seen over random configurations
        (:func:`~endonav.robot.ik.flange_reach_m`, a lower bound of the true reach, so the test
        is conservative). Cheap and vectorized: the planner filters every orientation candidate
        with it; the joint limits are then judged by IK along the chosen path.

        Parameters
        ----------
        p_tip_mm, shaft_axes, roll_up : ndarray, shape (K, 3)
            Tip positions (world mm), shaft axes and roll references (unit).

        Returns
        -------
        ndarray of bool, shape (K,)
        """
        shoulder_m, reach_m = flange_reach_m(self.setup)
        W = self.setup.world_T_base_mm
        shoulder_w = W[:3, :3] @ (1000.0 * shoulder_m) + W[:3, 3]
        t_m = np.linalg.inv(self.setup.flange_T_tip_m)[:3, 3]  # the flange origin in the tip frame (m)
        z = np.asarray(shaft_axes, dtype=float)
        y = -np.asarray(roll_up, dtype=float)
        x = np.cross(y, z)
        flange_w = np.asarray(p_tip_mm, dtype=float) + 1000.0 * (t_m[0] * x + t_m[1] * y + t_m[2] * z)
        return np.linalg.norm(flange_w - shoulder_w, axis=1) <= 1000.0 * reach_m

    def to_json(self) -> dict:
        return {"options": self.options.to_json(), "asked": self.asked, "refused": self.refused}


def arm_reach(setup: RobotSetup, options: ReachOptions | None = None) -> ArmReach:
    """A fresh :class:`ArmReach` for ``setup``."""
    return ArmReach(setup, options or ReachOptions())


def pose_key(pose: ScopePose) -> tuple:
    """A tip pose as the arm sees it, as a cache key: its frame to 1e-6 mm (the optics do not move the arm)."""
    return tuple(np.round(pose.world_T_tip[:3, :].ravel(), 6))


_PLACEMENT_CACHE_MAX = 200_000
"""Cold solves kept per arm placement (under 1 kB each)."""


def _placement_solves(reach: ArmReach) -> dict:
    """Cold IK results by pose, shared by every :class:`ArmReach` of the same arm, mount, base and options.

    A cold solve depends on nothing else (its starts are the home configuration, also in the key, and
    seeded random ones), so a re-run, the viewer's plans and the planner asking again on the same placement
    need not solve a pose twice. Kept in the arm's ``kinematic_cache`` (shared by the copies
    ``with_base`` makes, and gone with them).
    """
    setup = reach.setup
    key = ("cold_ik", np.round(setup.world_T_base_mm, 9).tobytes(), np.round(setup.flange_T_tip_m, 12).tobytes(),
           np.asarray(setup.q_home, dtype=float).tobytes(), reach.options)
    store = setup.kinematic_cache.setdefault(key, {})
    if len(store) > _PLACEMENT_CACHE_MAX:
        store.clear()
    return store


def reach_pose(reach: ArmReach, pose: ScopePose) -> IKResult:
    """Cold IK of one pose with the planning margin (cached by pose); ``converged`` says whether it is held."""
    key = pose_key(pose)
    if key not in reach.poses:
        shared = _placement_solves(reach)
        r = shared.get(key)
        if r is None:
            r = solve_ik_cold(reach.setup, world_pose_to_base_m(reach.setup, pose), reach.options.probe_options(),
                              reach.data)
            shared[key] = r
        reach.poses[key] = r
        reach.asked += 1
        reach.refused += int(not r.converged)
    return reach.poses[key]


def manipulability(setup: RobotSetup, q: np.ndarray, data: pin.Data | None = None) -> float:
    """Yoshikawa's manipulability ``sqrt(det(J Jᵀ))`` of the tip at ``q`` (6-D, base-frame Jacobian)."""
    data = data or setup.model.createData()
    J = pin.computeFrameJacobian(setup.model, data, np.asarray(q, dtype=float), setup.tip_frame_id,
                                 pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))


def spline_deviation_mm(setup: RobotSetup, q: np.ndarray, p_path_mm: np.ndarray, first: int = 0,
                        data: pin.Data | None = None) -> np.ndarray:
    """How far the joint spline through ``q`` takes the tip from the path between consecutive configurations.

    The spline is the one the robot runs (:func:`endonav.robot.timing.joint_spline`); at
    :data:`SPLINE_SAMPLES` points between each two configurations its tip (forward kinematics)
    is measured from the segment of the path between their two poses. The distance from the
    whole path (what the execution check measures) is at most that.

    Parameters
    ----------
    setup : RobotSetup
    q : ndarray, shape (N, nq)
        Joint path, one configuration per pose.
    p_path_mm : ndarray, shape (N, 3)
        The tip positions of the poses ``q`` was solved for (world mm).
    first : int
        Segments before this one are not measured (their value is 0); the spline is fitted
        from :data:`SPLINE_CONTEXT` configurations before it on.
    data : pinocchio.Data, optional

    Returns
    -------
    ndarray, shape (N - 1,)
        Per segment (configuration ``i`` to ``i + 1``), the largest distance found, mm.
    """
    out = np.zeros(max(len(q) - 1, 0))
    lo = max(0, int(first) - SPLINE_CONTEXT)
    if lo:  # the spline through the stretch from SPLINE_CONTEXT knots before ``first`` on
        out[lo:] = spline_deviation_mm(setup, q[lo:], p_path_mm[lo:], first - lo, data)
        return out
    kept, u, spline = joint_spline(setup, q, data)
    if spline is None:
        return out
    # a waypoint that does not move is not a knot of the spline: the segment that moves ends at the next knot
    a, b = kept[:-1], kept[1:]
    judged = b > first
    a, b, u0, du = a[judged], b[judged], u[:-1][judged], np.diff(u)[judged]
    if not len(a):
        return out
    t = np.arange(1, SPLINE_SAMPLES + 1) / (SPLINE_SAMPLES + 1)
    p_mm = forward_kinematics_mm(setup, spline((u0[:, None] + t[None] * du[:, None]).ravel()), data)[:, :3, 3]
    p_mm = p_mm.reshape(len(a), SPLINE_SAMPLES, 3)
    start, chord = p_path_mm[a][:, None], (p_path_mm[b] - p_path_mm[a])[:, None]
    along = np.clip(np.sum((p_mm - start) * chord, axis=2) / np.maximum(np.sum(chord * chord, axis=2), 1e-12), 0, 1)
    out[b - 1] = np.linalg.norm(p_mm - (start + along[..., None] * chord), axis=2).max(axis=1)
    return out


def refine_joint_path(setup: RobotSetup, poses, source_index: np.ndarray, ik: IKTrajectory, options: IKOptions,
                      data: pin.Data | None = None, first: int = 0, tolerance_mm: float = MAX_SPLINE_DEVIATION_MM
                      ) -> tuple[list, np.ndarray, IKTrajectory, np.ndarray]:
    """The joint path with IK solutions added where its spline strays from the path of its poses.

    Poses 1 mm / 1° apart (:func:`densify`) are close enough for the joint spline almost
    everywhere, but near a singular configuration a degree of the scope turns the joints far
    and the spline between two solutions takes the tip off the path. Where
    :func:`spline_deviation_mm` exceeds ``tolerance_mm`` the step is halved: the pose halfway
    (as :func:`densify` interpolates) is solved from the configuration halfway in joint space,
    so the new solution lies between its neighbours, and the spline is judged again.

    Parameters
    ----------
    setup : RobotSetup
    poses : sequence of ScopePose
        The poses ``ik`` solved (densified), length N.
    source_index : ndarray of int, shape (N,)
        For each pose, the planned pose it ends at.
    ik : IKTrajectory
        One configuration per pose.
    options : IKOptions
        Of the solves that made ``ik`` (its joint-limit margin).
    data : pinocchio.Data, optional
    first : int
        Segments before this one were judged already (a path being extended): not judged again.
    tolerance_mm : float

    Returns
    -------
    poses : list of ScopePose
    source_index : ndarray of int
        A pose added ends at the planned pose its segment ends at.
    ik : IKTrajectory
    kept : ndarray of int, shape (N,)
        Where each given configuration is in the result (unchanged when nothing was added).

    Raises
    ------
    UnreachablePose
        The spline strays still with the step halved :data:`MAX_HALVINGS` times, or a pose halfway
        has no solution between its neighbours (``index``: the planned pose the segment ends at).
    """
    data = data or setup.model.createData()
    poses, src = list(poses), np.asarray(source_index)
    q, iters, e_mm, e_deg = ik.q, ik.iterations, ik.error_mm, ik.error_deg
    kept = np.arange(len(q))

    def strays(deviation_mm: float) -> str:
        return (f"cannot be followed by the arm's joint spline: it takes the tip {deviation_mm:.2f} mm off the path "
                f"(limit {tolerance_mm:.2f} mm)")

    for halving in range(MAX_HALVINGS + 1):
        dev = spline_deviation_mm(setup, q, np.array([p.position_mm for p in poses]), first, data)
        bad = np.flatnonzero(dev > tolerance_mm)
        if not len(bad):
            break
        worst = int(bad[np.argmax(dev[bad])])
        if halving == MAX_HALVINGS:
            raise UnreachablePose(int(src[worst + 1]), f"{strays(dev[worst])} with poses 1/{2 ** MAX_HALVINGS} of a "
                                                       f"dense step apart (manipulability "
                                                       f"{manipulability(setup, q[worst], data):.4f})")
        added = []
        for i in bad:
            mid = _pose_between(poses[i], poses[i + 1], 0.5)
            r = solve_ik(setup, world_pose_to_base_m(setup, mid), 0.5 * (q[i] + q[i + 1]), options, data)
            step = max(np.abs(r.q - q[i]).max(), np.abs(q[i + 1] - r.q).max())
            if not r.converged or step > MAX_JOINT_STEP_RAD:  # no solution between the two: not one branch
                raise UnreachablePose(int(src[i + 1]), f"{strays(dev[i])} and the pose halfway has no IK solution "
                                                       f"between its neighbours (residual {r.error_mm:.2f} mm, "
                                                       f"joint step {step:.2f} rad)")
            added.append((mid, r))
        at = bad + 1  # each new configuration goes before the end of its segment
        for i, (mid, _) in zip(at[::-1], added[::-1]):
            poses.insert(int(i), mid)
        src = np.insert(src, at, src[at])
        q = np.insert(q, at, [r.q for _, r in added], axis=0)
        iters = np.insert(iters, at, [r.iterations for _, r in added])
        e_mm = np.insert(e_mm, at, [r.error_mm for _, r in added])
        e_deg = np.insert(e_deg, at, [r.error_deg for _, r in added])
        kept = kept + np.searchsorted(at, kept, side="right")
    return poses, src, IKTrajectory(q, iters, e_mm, e_deg), kept


@dataclass(frozen=True, eq=False)
class JointPath:
    """The joint trajectory that realises a planned pose trajectory (what execution runs).

    Attributes
    ----------
    poses : tuple of ScopePose
        The planned poses densified (what IK solved), length M; more densely where the joint
        spline needed it (:func:`refine_joint_path`).
    source_index : ndarray of int, shape (M,)
        For each dense pose, the planned pose it ends at.
    ik : IKTrajectory
        One configuration per dense pose.
    min_margin : float
        Smallest joint-limit margin along it (fraction of each joint's range).
    min_manipulability : float
        Smallest manipulability along it (:func:`manipulability`, at every configuration).
    start : str
        Which start configuration it came from (``"previous pass"``, ``"cold k"``).
    time_s : float
        Wall time spent finding it (all starts tried).
    """

    poses: tuple
    source_index: np.ndarray
    ik: IKTrajectory
    min_margin: float
    min_manipulability: float
    start: str
    time_s: float = 0.0

    @property
    def q(self) -> np.ndarray:
        return self.ik.q

    def margins(self, setup: RobotSetup) -> np.ndarray:
        """Joint-limit margin at each planned pose's configuration, shape (N,)."""
        rng = setup.q_upper - setup.q_lower
        m = np.min(np.minimum(self.q - setup.q_lower, setup.q_upper - self.q) / rng, axis=1)
        out = np.full(int(self.source_index.max()) + 1, np.inf)
        np.minimum.at(out, self.source_index, m)
        return out

    def to_json(self) -> dict:
        return {"n_dense": len(self.poses), "min_joint_margin": round(self.min_margin, 4),
                "min_manipulability": round(self.min_manipulability, 6), "start": self.start,
                "time_s": round(self.time_s, 4), "max_joint_step_rad": self.ik.max_joint_step()}


def _follow_from(setup: RobotSetup, targets: list, q0: np.ndarray, options: IKOptions, data: pin.Data,
                 stop_below: float) -> tuple[int, list, float]:
    """Sequential IK from ``q0``: (poses reached, [(q, iterations, error mm, error deg)], smallest margin).

    Stops early at the first pose not reached or reached only by a change of configuration
    (:attr:`~endonav.robot.ik.IKStep.branch_change`), or once the margin falls below ``stop_below``
    (a start that is already worse than one tried before).
    """
    r = solve_ik(setup, targets[0], q0, options, data)
    if not r.converged:
        return 0, [], -1.0
    sols, margin = [(r.q, r.iterations, r.error_mm, r.error_deg)], joint_margin(setup, r.q)
    for i in range(1, len(targets)):
        step = step_to(setup, sols[-1][0], targets[i - 1], targets[i], options, data)
        r = step.result
        if not r.converged or step.branch_change:
            return i, sols, margin
        sols.append((r.q, r.iterations, r.error_mm, r.error_deg))
        margin = min(margin, joint_margin(setup, r.q))
        if margin < stop_below:
            return i + 1, sols, margin
    return len(targets), sols, margin


def follow_poses(reach: ArmReach, poses: list[ScopePose], q_start: np.ndarray | None = None) -> JointPath:
    """The joint trajectory of a pass: densified poses, sequential IK from the best start.

    Where the joint spline between two solutions strays from the path, solutions are added
    (:func:`refine_joint_path`), so the path may hold more poses than :func:`densify` gives.

    Parameters
    ----------
    reach : ArmReach
    poses : list of ScopePose
        The planned poses (world mm); the first outside the face, where the arm may
        change configuration (or the viewer's current pose with ``q_start`` its joints).
    q_start : ndarray, shape (nq,), optional
        Where the arm is: tried first.

    Returns
    -------
    JointPath

    Raises
    ------
    UnreachablePose
        No start reaches every pose; ``index`` is the first planned pose the best
        start missed.
    """
    import time

    if not poses:
        raise EndoNavError("pose trajectory is empty; expected at least one pose")
    t0 = time.perf_counter()
    setup, opts = reach.setup, reach.options
    ik_opts = opts.ik_options()
    dense, src = densify(list(poses))
    targets = world_poses_to_base_m(setup, dense)
    starts: list[tuple[str, np.ndarray]] = []
    if q_start is not None:
        starts.append(("previous pass", np.asarray(q_start, dtype=float)))
    # Cold starts: distinct solutions of the first pose (different redundancy), largest margin first.
    rng = np.random.default_rng(0)
    lo, hi = setup.q_lower + opts.limit_margin_rad, setup.q_upper - opts.limit_margin_rad
    cold = []
    first = solve_ik_cold(setup, targets[0], ik_opts, reach.data)
    if first.converged:
        cold.append(first.q)
    for _ in range(4 * opts.n_starts):
        if len(cold) >= opts.n_starts:
            break
        r = solve_ik(setup, targets[0], lo + rng.random(len(lo)) * (hi - lo), ik_opts, reach.data)
        if r.converged and all(np.abs(r.q - c).max() > 0.3 for c in cold):
            cold.append(r.q)
    cold.sort(key=lambda q: -joint_margin(setup, q))
    starts += [(f"cold {k}", q) for k, q in enumerate(cold)]
    best = None  # (reached, margin, qs, name)
    for name, q0 in starts:
        floor = best[1] if best is not None and best[0] == len(targets) else -np.inf
        n, qs, margin = _follow_from(setup, targets, q0, ik_opts, reach.data, floor)
        if best is None or (n, margin) > (best[0], best[1]):
            best = (n, margin, qs, name)
        if n == len(targets) and margin >= opts.good_margin:
            break
    if best is None:  # no configuration holds even the first pose
        raise UnreachablePose(0, f"is out of the arm's reach (no IK solution keeps the joint limits "
                                 f"{opts.limit_margin_rad:.2f} rad away)")
    n, margin, qs, name = best
    if n < len(targets):
        last = qs[-1][0] if qs else setup.q_home
        r = solve_ik(setup, targets[n], last, ik_opts, reach.data)
        raise UnreachablePose(int(src[n]), f"is out of the arm's reach from every start configuration tried "
                                           f"(residual {r.error_mm:.2f} mm, {r.error_deg:.2f}°; joint limits "
                                           f"kept {opts.limit_margin_rad:.2f} rad away)")
    ik = IKTrajectory(np.array([s[0] for s in qs]), np.array([s[1] for s in qs]), np.array([s[2] for s in qs]),
                      np.array([s[3] for s in qs]))
    dense, src, ik, _ = refine_joint_path(setup, dense, src, ik, ik_opts, reach.data)
    # every configuration: the least dexterous one is a single dense pose near a singular configuration
    manip = min(manipulability(setup, qi, reach.data) for qi in ik.q)
    return JointPath(tuple(dense), src, ik, float(margin), manip, name, time.perf_counter() - t0)


def _margins(setup: RobotSetup, q: np.ndarray) -> np.ndarray:
    """Joint-limit margin (fraction of each joint's range) of configurations ``q`` (M, nq), shape (M,)."""
    rng = setup.q_upper - setup.q_lower
    return np.min(np.minimum(q - setup.q_lower, setup.q_upper - q) / rng, axis=1)


def extend_path(reach: ArmReach, path: JointPath | None, poses: list[ScopePose],
                q_start: np.ndarray | None = None) -> tuple[JointPath, float]:
    """``path`` continued along ``poses`` (sequential IK from its last configuration), or a new path.

    ``poses[0]`` is dropped when its tip is where ``path`` ends, as
    :meth:`PoseTrajectory.concat` drops it, so the result is the joint path of the
    joined trajectory. Its spline is judged from :data:`REJUDGED_SEGMENTS` segments
    before the join on, solutions added where it strays (:func:`refine_joint_path`).

    Parameters
    ----------
    path : JointPath or None
        None: the first stretch of a pass, solved by :func:`follow_poses` (start chosen there).
    poses : list of ScopePose
    q_start : ndarray, optional
        With ``path`` None: where the arm is.

    Returns
    -------
    path : JointPath
        Over the joined planned poses.
    margin : float
        Smallest joint-limit margin of the new stretch alone.

    Raises
    ------
    UnreachablePose
        ``index`` into ``poses``.
    """
    import time

    if path is None:
        new = follow_poses(reach, poses, q_start)
        return new, new.min_margin
    t0 = time.perf_counter()
    setup, ik_opts = reach.setup, reach.options.ik_options()
    last = path.poses[-1]
    skip = 1 if np.allclose(poses[0].position_mm, last.position_mm) else 0
    dense, src = densify([last, *poses[skip:]])
    targets = world_poses_to_base_m(setup, dense)
    n, sols, _ = _follow_from(setup, targets, path.q[-1], ik_opts, reach.data, -np.inf)
    if n < len(targets):
        raise UnreachablePose(int(src[n]) - 1 + skip, "is out of the arm's reach along the path (joint limits "
                                                      f"kept {reach.options.limit_margin_rad:.2f} rad away, no "
                                                      f"joint step over {MAX_JOINT_STEP_RAD} rad)")
    ik = IKTrajectory(np.concatenate([path.q, [s[0] for s in sols[1:]]]),
                      np.concatenate([path.ik.iterations, [s[1] for s in sols[1:]]]),
                      np.concatenate([path.ik.error_mm, [s[2] for s in sols[1:]]]),
                      np.concatenate([path.ik.error_deg, [s[3] for s in sols[1:]]]))
    offset = int(path.source_index.max())
    n_before = len(path.q)
    try:
        poses_j, src_j, ik, kept = refine_joint_path(
            setup, path.poses + tuple(dense[1:]), np.concatenate([path.source_index, offset + src[1:]]), ik, ik_opts,
            reach.data, first=max(0, n_before - REJUDGED_SEGMENTS))
    except UnreachablePose as exc:  # name the pose of ``poses``
        raise UnreachablePose(max(0, exc.index - offset - 1 + skip), exc.reason) from None
    q = ik.q[kept[n_before - 1] + 1:]  # the new stretch, with what was added to its first segment
    margin = float(_margins(setup, q).min()) if len(q) else np.inf
    manip = min([path.min_manipulability] + [manipulability(setup, qi, reach.data) for qi in q])
    joined = JointPath(tuple(poses_j), src_j, ik, min(path.min_margin, margin), manip, path.start,
                       path.time_s + time.perf_counter() - t0)
    return joined, margin
