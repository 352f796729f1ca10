"""Time parameterization of a joint path: TOPP-RA under tip, angular and joint limits.

The joint path (IK solutions along a pose trajectory, a cubic spline over a
path parameter that grows with tip travel and rotation) is augmented with two
"virtual joints": the tip's arc length ``s`` (mm) and the tip frame's
accumulated rotation ``theta`` (deg). Their path derivatives come exactly from
the tip Jacobian (``|J_v q'|``, ``|J_w q'|``), so velocity limits on them make
TOPP-RA enforce ``|ds/dt| <= v_tip_max`` and ``|dtheta/dt| <= w_max`` together
with the URDF joint velocity limits and the joint acceleration limits (Franka's
datasheet values for the Panda, see :mod:`endonav.robot.model`).

TOPP-RA checks constraints at grid points only, so the result is sampled at
the control rate, interpolated 4x finer and checked by forward kinematics; if
it overshoots a limit anywhere, time is stretched uniformly until it does not
(``stats["time_stretch"]``, typically 1.00-1.05).

Timing sets how fast the joint spline is run, not where it goes: :func:`joint_spline`
is that spline, for judging where the tip goes between the waypoints before it is timed
(:func:`endonav.robot.reach.refine_joint_path`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from endonav.errors import EndoNavError
from endonav.robot.model import MM_PER_M, RobotSetup, forward_kinematics_mm

#: Fraction of the tip / angular limits given to TOPP-RA (it checks them at grid points only).
TOPPRA_SAFETY = 0.98


@dataclass(frozen=True)
class SpeedLimits:
    """Limits the timed trajectory obeys.

    Attributes
    ----------
    tip_mm_s : float
        Tip speed inside the nose (default 5 mm/s).
    outside_tip_mm_s : float or None
        Tip speed while the tip is outside the nose (None: ``tip_mm_s`` everywhere).
    angular_deg_s : float
        Rotation speed of the scope (default 10 °/s).
    joint_velocity_scale, joint_acceleration_scale : float
        Fractions of the robot's joint limits used (≤ 1).
    """

    tip_mm_s: float = 5.0
    angular_deg_s: float = 10.0
    joint_velocity_scale: float = 1.0
    joint_acceleration_scale: float = 1.0
    outside_tip_mm_s: float | None = None

    def __post_init__(self) -> None:
        names = ("tip_mm_s", "angular_deg_s", "joint_velocity_scale", "joint_acceleration_scale")
        for name in names + (("outside_tip_mm_s",) if self.outside_tip_mm_s is not None else ()):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise EndoNavError(f"speed limit {name}={v} must be a positive number")
        if self.joint_velocity_scale > 1 or self.joint_acceleration_scale > 1:
            raise EndoNavError("joint limit scales must be at most 1 (a fraction of the robot's limits)")

    def to_json(self) -> dict:
        return {"tip_mm_s": self.tip_mm_s, "outside_tip_mm_s": self.outside_tip_mm_s,
                "angular_deg_s": self.angular_deg_s,
                "joint_velocity_scale": self.joint_velocity_scale,
                "joint_acceleration_scale": self.joint_acceleration_scale}


@dataclass(frozen=True)
class JointTrajectory:
    """A timed joint trajectory sampled at a fixed rate.

    Attributes
    ----------
    times : ndarray, shape (T,)
        Seconds from the start, uniform step.
    q : ndarray, shape (T, nq)
        Joint positions (rad).
    qd : ndarray, shape (T, nq)
        Joint velocities (rad/s).
    joint_names : tuple of str
    stats : dict
        Peak speeds found when sampling, limits used, time stretch applied.
    """

    times: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    joint_names: tuple = ()
    stats: dict | None = None

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])

    def sample(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions and velocities at time(s) ``t`` (cubic Hermite between samples).

        Parameters
        ----------
        t : float or ndarray, shape (M,)
            Clamped to ``[0, duration]``.

        Returns
        -------
        q, qd : ndarray, shape (nq,) or (M, nq)
        """
        from scipy.interpolate import CubicHermiteSpline

        tt = np.clip(np.asarray(t, dtype=float), self.times[0], self.times[-1])
        if len(self.times) == 1:
            q = np.broadcast_to(self.q[0], tt.shape + self.q.shape[1:]).copy()
            return q, np.zeros_like(q)
        spline = CubicHermiteSpline(self.times, self.q, self.qd, axis=0)
        return spline(tt), spline(tt, 1)

    def to_json(self) -> dict:
        return {"type": "joint_trajectory", "duration_s": self.duration, "joint_names": list(self.joint_names),
                "times": np.round(self.times, 6).tolist(), "q": np.round(self.q, 7).tolist(),
                "qd": np.round(self.qd, 7).tolist(), "stats": self.stats or {}}

    @staticmethod
    def from_json(d: dict) -> "JointTrajectory":
        try:
            return JointTrajectory(np.asarray(d["times"], float), np.asarray(d["q"], float),
                                   np.asarray(d["qd"], float), tuple(d.get("joint_names", ())), d.get("stats"))
        except KeyError as exc:
            raise EndoNavError(f"joint trajectory lacks {exc.args[0]!r}; expected times, q, qd") from None


def _rotation_angles_deg(T: np.ndarray) -> np.ndarray:
    """Rotation angle between consecutive frames of ``T`` (N, 4, 4), shape (N-1,)."""
    R = T[:, :3, :3]
    rel = np.einsum("nji,njk->nik", R[:-1], R[1:])
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)
    return np.rad2deg(np.arccos(cos))


def tip_speeds(setup: RobotSetup, times: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tip speed (mm/s) and angular speed (°/s) between consecutive samples, by forward kinematics.

    Returns
    -------
    v_tip_mm_s, w_deg_s : ndarray, shape (T-1,)
    """
    T = forward_kinematics_mm(setup, q)
    dt = np.diff(times)
    return np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1) / dt, _rotation_angles_deg(T) / dt


def _spline_knots(world_T_tip_mm: np.ndarray, q_path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The waypoints the joint spline passes through and its path parameter there.

    Parameters
    ----------
    world_T_tip_mm : ndarray, shape (N, 4, 4)
        Tip frames of ``q_path`` (forward kinematics).
    q_path : ndarray, shape (N, nq)

    Returns
    -------
    kept : ndarray of int, shape (K,)
        The waypoints kept: those that do not move from the one before are dropped (TOPP-RA
        needs a strictly increasing path parameter); the first is always kept.
    u : ndarray, shape (K,)
        The path parameter at them, from 0 to 1 (``[0.0]`` for a single waypoint).
    """
    T = world_T_tip_mm
    ds = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    dth = _rotation_angles_deg(T) if len(T) > 1 else np.zeros(0)
    dq = np.abs(np.diff(q_path, axis=0)).max(axis=1) if len(q_path) > 1 else np.zeros(0)
    kept = np.flatnonzero(np.concatenate([[True], (ds > 1e-6) | (dth > 1e-5) | (dq > 1e-7)]))
    if len(kept) < 2:
        return kept, np.zeros(1)
    T, q = T[kept], q_path[kept]
    ds = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    # Path parameter: tip travel plus rotation (1 mm ~ 1°), plus a little joint motion so it always grows.
    u = np.concatenate([[0.0], np.cumsum(ds + _rotation_angles_deg(T) + 1e-3 * np.abs(np.diff(q, axis=0)).sum(1))])
    return kept, u / u[-1]


def joint_spline(setup: RobotSetup, q_path: np.ndarray, data: pin.Data | None = None):
    """The joint spline :func:`time_parameterize` times: where the robot's joints go between waypoints.

    Timing changes only how fast the spline is run, not where it goes, so the tip path of
    an executed trajectory is this spline's (its 100 Hz samples lie on it).

    Parameters
    ----------
    setup : RobotSetup
    q_path : ndarray, shape (N, nq)
        Joint waypoints (consecutive IK solutions).
    data : pinocchio.Data, optional

    Returns
    -------
    kept : ndarray of int, shape (K,)
        The waypoints the spline passes through, in order (a waypoint that does not move from the
        one before is dropped).
    u : ndarray, shape (K,)
        The path parameter at them, 0 to 1.
    spline : scipy.interpolate.CubicSpline or None
        ``q(u)``, shape (nq,) per value; None when fewer than two waypoints are kept.
    """
    from scipy.interpolate import CubicSpline

    q_path = np.atleast_2d(np.asarray(q_path, dtype=float))
    kept, u = _spline_knots(forward_kinematics_mm(setup, q_path, data), q_path)
    return kept, u, (CubicSpline(u, q_path[kept], axis=0) if len(kept) > 1 else None)


class _TipAugmentedPath:
    """Joint spline ``q(u)`` plus two virtual coordinates: tip arc length (mm) and rotation (deg).

    Their path derivatives are the exact tip speeds per unit ``u`` from the
    tip Jacobian, ``|J_v(q) q'(u)|`` and ``|J_w(q) q'(u)|``, so velocity limits
    on them are the tip and angular speed limits. Their values and second
    second derivatives are not needed (only velocity limits act on them); as
    values both return the path parameter ``u`` itself, so a timed trajectory
    tells where on the path it is.
    """

    def __init__(self, setup: RobotSetup, u: np.ndarray, q_path: np.ndarray) -> None:
        from scipy.interpolate import CubicSpline

        self.setup, self.data = setup, setup.model.createData()
        self.spline = CubicSpline(u, q_path, axis=0)
        self.nq = q_path.shape[1]
        self._u = u
        self._rates: dict[bytes, np.ndarray] = {}  # TOPP-RA asks again for the grid's rates on every re-solve
        #: False once solved: sampling the timed path reads joint velocities only (a Jacobian per sample saved)
        self.tip_rates = True

    @property
    def dof(self) -> int:
        return self.nq + 2

    @property
    def path_interval(self) -> np.ndarray:
        return np.array([self._u[0], self._u[-1]])

    @property
    def waypoints(self):
        return None

    def _tip_rates(self, uu: np.ndarray) -> np.ndarray:
        """|dp/du| (mm) and |dtheta/du| (deg) at path positions, shape (M, 2)."""
        key = uu.tobytes()
        if key not in self._rates:
            self._rates[key] = self._jacobian_rates(uu)
        return self._rates[key]

    def _jacobian_rates(self, uu: np.ndarray) -> np.ndarray:
        q, dq = self.spline(uu), self.spline(uu, 1)
        out = np.empty((len(uu), 2))
        model, fid = self.setup.model, self.setup.tip_frame_id
        for i in range(len(uu)):
            J = pin.computeFrameJacobian(model, self.data, q[i], fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            tw = J @ dq[i]
            out[i] = np.linalg.norm(tw[:3]) * MM_PER_M, np.rad2deg(np.linalg.norm(tw[3:]))
        return out

    def __call__(self, path_positions, order: int = 0) -> np.ndarray:
        uu = np.atleast_1d(np.asarray(path_positions, dtype=float))
        qs = self.spline(uu, order)
        if order == 0:
            extra = np.column_stack([uu, uu])
        else:
            extra = self._tip_rates(uu) if order == 1 and self.tip_rates else np.zeros((len(uu), 2))
        out = np.hstack([qs, extra])
        return out if np.ndim(path_positions) else out[0]

    def eval(self, ss):
        return self(ss, 0)

    def evald(self, ss):
        return self(ss, 1)

    def evaldd(self, ss):
        return self(ss, 2)


class _ConstAccelTiming:
    """The timed path of a TOPP-RA solution under constant path acceleration between grid points.

    What ``toppra``'s ``ParametrizeConstAccel`` computes from the solver's public output (grid points and
    path velocities), with its per-sample Python loop done for all samples at once: the suite and every
    examination evaluate it on tens of thousands of samples per pass. Between grid points ``s_i`` and
    ``s_(i+1)`` the path acceleration is ``(v_(i+1)^2 - v_i^2) / (2 (s_(i+1) - s_i))`` and the time taken
    ``2 (s_(i+1) - s_i) / (v_i + v_(i+1))``.

    Parameters
    ----------
    path : _TipAugmentedPath
    gridpoints, velocities : ndarray, shape (G,)
        Path positions and path velocities (ds/dt) of the solution.
    """

    def __init__(self, path: "_TipAugmentedPath", gridpoints: np.ndarray, velocities: np.ndarray) -> None:
        self._path = path
        self._s = np.asarray(gridpoints, dtype=float)
        self._v = np.asarray(velocities, dtype=float)
        ds = np.diff(self._s)
        self._a = 0.5 * np.diff(self._v ** 2) / ds
        self._t = np.concatenate([[0.0], np.cumsum(2.0 * ds / (self._v[:-1] + self._v[1:]))])

    @property
    def duration(self) -> float:
        return float(self._t[-1])

    def __call__(self, times: np.ndarray, order: int = 0) -> np.ndarray:
        """Path values (order 0) or their time derivatives (order 1) at ``times`` (M,), shape (M, dof)."""
        t = np.asarray(times, dtype=float)
        i = np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, len(self._a) - 1)
        dt = t - self._t[i]
        v = self._v[i] + dt * self._a[i]
        s = self._s[i] + dt * self._v[i] + 0.5 * dt ** 2 * self._a[i]
        if order == 0:
            return self._path(s)
        if order == 1:
            return self._path(s, 1) * v[:, None]
        raise ValueError(f"order {order} is not supported (0 or 1)")


def time_parameterize(setup: RobotSetup, q_path: np.ndarray, limits: SpeedLimits = SpeedLimits(),
                      rate_hz: float = 100.0, inside=None) -> JointTrajectory:
    """Fastest timing of a joint path within the tip, angular and joint limits (TOPP-RA).

    Parameters
    ----------
    setup : RobotSetup
    q_path : ndarray, shape (N, nq)
        Joint waypoints (consecutive IK solutions).
    limits : SpeedLimits
    rate_hz : float
        Sampling rate of the result (the controller's rate).
    inside : callable, optional
        ``inside(p_tip_mm (M, 3)) -> bool (M,)``: where the tip is inside the
        nose (``limits.outside_tip_mm_s`` applies elsewhere, when set).

    Returns
    -------
    JointTrajectory
        Starts and ends at rest; ``stats`` records the sampled peak speeds.
    """
    import toppra.algorithm as algo
    import toppra.constraint as constraint
    from toppra.algorithm.algorithm import ParameterizationReturnCode

    if rate_hz <= 0:
        raise EndoNavError(f"control rate {rate_hz} Hz must be positive")
    q_path = np.atleast_2d(np.asarray(q_path, dtype=float))
    T = forward_kinematics_mm(setup, q_path)
    kept, u = _spline_knots(T, q_path)
    q_path, T = q_path[kept], T[kept]
    names = tuple(setup.joint_names)
    if len(q_path) < 2:
        times = np.array([0.0])
        return JointTrajectory(times, q_path[:1], np.zeros_like(q_path[:1]), names,
                               {"duration_s": 0.0, "limits": limits.to_json()})
    ds = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    dth = _rotation_angles_deg(T)
    path = _TipAugmentedPath(setup, u, q_path)
    nq = q_path.shape[1]
    n_grid = int(np.clip(8 * len(u), 100, 8000))
    grid = np.linspace(0.0, 1.0, n_grid)

    # Tip speed limit along the path (inside / outside the nose).
    tip_grid = np.full(n_grid, limits.tip_mm_s)
    if inside is not None and limits.outside_tip_mm_s is not None:
        p_grid = forward_kinematics_mm(setup, path.spline(grid))[:, :3, 3]
        ins = np.asarray(inside(p_grid), bool)
        # TOPP-RA bounds the speed at grid points and the speed between two of them follows theirs: the
        # cell in which the tip crosses into (or out of) the nose takes the inside limit at both ends,
        # so the tip is at the inside speed already where it enters (not one cell later).
        ins_cell = ins.copy()
        ins_cell[1:] |= ins[:-1]
        ins_cell[:-1] |= ins[1:]
        tip_grid = np.where(ins_cell, limits.tip_mm_s, limits.outside_tip_mm_s)
    v_joint = setup.velocity_limit * limits.joint_velocity_scale
    amax = np.concatenate([setup.acceleration_limit * limits.joint_acceleration_scale, [1e9, 1e9]])
    pc_acc = constraint.JointAccelerationConstraint(np.column_stack([-amax, amax]))

    def overshoot(t_s, q, u_s):
        """Speed / limit between consecutive samples, and the path position there."""
        v, w = tip_speeds(setup, t_s, q)
        u_mid = 0.5 * (u_s[1:] + u_s[:-1])
        return np.maximum(v / np.interp(u_mid, grid, tip_grid), w / limits.angular_deg_s), u_mid, v, w

    # TOPP-RA enforces limits at grid points only; where the sampled motion still
    # overshoots (sharp corners of the path), lower the limits locally and re-solve.
    factor = np.ones(n_grid)
    for _ in range(4):
        lim = np.column_stack([TOPPRA_SAFETY * tip_grid * factor,
                               TOPPRA_SAFETY * limits.angular_deg_s * factor])

        # the (dof, 2) bounds at every grid point made at once: TOPP-RA asks for them one point at a time
        v = np.concatenate([np.broadcast_to(v_joint, (n_grid, len(v_joint))), lim], axis=1)
        table = np.stack([-v, v], axis=2)

        def vlim(s_, table=table):
            return table[min(max(int(round(float(s_) * (n_grid - 1))), 0), n_grid - 1)]

        pc_vel = constraint.JointVelocityConstraintVarying(vlim)
        instance = algo.TOPPRA([pc_vel, pc_acc], path, gridpoints=grid, parametrizer="ParametrizeConstAccel")
        instance.compute_parameterization(0.0, 0.0)
        solution = instance.problem_data
        if solution.return_code != ParameterizationReturnCode.Ok:
            raise EndoNavError("time parameterization failed: the path is infeasible under the joint limits")
        timed = _ConstAccelTiming(path, solution.gridpoints, solution.sd_vec)
        duration = timed.duration
        t_fine = np.linspace(0.0, duration, int(np.ceil(duration * rate_hz * 4)) + 2)
        vals = timed(t_fine)
        ratio, u_mid, _, _ = overshoot(t_fine, vals[:, :nq], vals[:, nq])
        over = ratio > 1.0
        if not over.any():
            break
        idx = np.rint(u_mid[over] * (n_grid - 1)).astype(int)
        for off in range(-4, 5):
            np.minimum.at(factor, np.clip(idx + off, 0, n_grid - 1), 1.0 / (1.02 * ratio[over]))

    dt = 1.0 / rate_hz
    stretch = 1.0
    path.tip_rates = False  # below, the timed path's velocities are read for the joints only
    for _ in range(5):
        # Sample on the uniform control grid; check what users sample (Hermite interpolation
        # of these samples, 4x finer) by forward kinematics; stretch time if anything overshoots.
        n = int(np.ceil(duration * stretch / dt)) + 1
        times = np.arange(n) * dt
        t_orig = np.minimum(times / stretch, duration)
        vals = timed(t_orig)
        q = vals[:, :nq]
        qd = timed(t_orig, 1)[:, :nq] / stretch
        q[-1], qd[-1] = q_path[-1], 0.0
        fine = np.linspace(0.0, times[-1], 4 * (len(times) - 1) + 1)
        u_fine = np.interp(fine, times, vals[:, nq])
        ratio, _, v_tip, w = overshoot(fine, JointTrajectory(times, q, qd).sample(fine)[0], u_fine)
        ratio = max(float(ratio.max()), float((np.abs(qd) / v_joint).max()))
        if ratio <= 1.0:
            break
        stretch *= ratio * 1.01
    stats = {
        "duration_s": float(times[-1]),
        "limits": limits.to_json(),
        "toppra_duration_s": duration,
        "time_stretch": stretch,
        "locally_slowed_fraction": float((factor < 1).mean()),
        "max_tip_speed_mm_s": float(v_tip.max()),
        "max_angular_speed_deg_s": float(w.max()),
        "max_joint_velocity_fraction": float((np.abs(qd) / setup.velocity_limit).max()),
        "path_length_mm": float(ds.sum()),
        "rotation_deg": float(dth.sum()),
        "rate_hz": rate_hz,
    }
    return JointTrajectory(times, q, qd, names, stats)

