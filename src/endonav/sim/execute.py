"""Kinematic execution of a timed joint trajectory at a fixed control rate.

The simulated arm tracks the commanded joint positions exactly (kinematic
simulation); what is logged is the robot's own state, and the tip pose is
computed from it by forward kinematics, not copied from the plan. A
:class:`~endonav.sim.monitor.SafetyMonitor` checks every step and the run
stops at the first violation; a monitor in tissue mode also records where the
scope pressed the wall (:class:`~endonav.sim.monitor.ContactPoints`), which the
log keeps and saves beside the run as ``contact_map.npz``.

The steps are computed and checked in blocks of :data:`BLOCK_STEPS`
(forward kinematics of the block, then
:meth:`~endonav.sim.monitor.SafetyMonitor.check_steps`); the log is the same as
one step at a time, stopping at the first violation with that step logged.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from endonav.anatomy.ontology import Side
from endonav.endoscope.scope import ScopePose
from endonav.errors import EndoNavError
from endonav.robot.model import RobotSetup, forward_kinematics_mm
from endonav.robot.timing import JointTrajectory
from endonav.sim.monitor import ContactPoints, SafetyMonitor, SafetyViolation

#: The file :meth:`ExecutionLog.save` writes the contact points to (with the default stem).
CONTACT_MAP_FILE = "contact_map.npz"

DEFAULT_RATE_HZ = 100.0

#: Control steps computed and checked together (1.28 s at 100 Hz): the monitor's per-call overhead is
#: shared by the block; a stop wastes at most the rest of one block of forward kinematics.
BLOCK_STEPS = 128


@dataclass(frozen=True, eq=False)
class ExecutionLog:
    """What the robot did during one pass.

    Attributes
    ----------
    name : str
        Pass name.
    side : str
    times : ndarray, shape (T,)
        Control step times (s).
    q, qd : ndarray, shape (T, nq)
        Joint positions / velocities reached.
    world_T_tip_mm : ndarray, shape (T, 4, 4)
        Tip frames by forward kinematics (world mm).
    optics_deg : float
    rate_hz : float
    planned_duration_s : float
        Duration of the commanded trajectory.
    stop : SafetyViolation or None
        Why the run stopped early, if it did.
    contact : ContactPoints or None
        Where the scope pressed the wall (a monitor in tissue mode; empty when it touched nothing);
        None when no tissue model watched the run.
    """

    name: str
    side: Side
    times: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    world_T_tip_mm: np.ndarray
    optics_deg: float
    rate_hz: float
    planned_duration_s: float
    stop: SafetyViolation | None = None
    contact: ContactPoints | None = None

    @property
    def completed(self) -> bool:
        return self.stop is None

    @property
    def duration_s(self) -> float:
        return float(self.times[-1] - self.times[0]) if len(self.times) else 0.0

    @property
    def p_tip_mm(self) -> np.ndarray:
        """Tip positions, shape (T, 3)."""
        return self.world_T_tip_mm[:, :3, 3]

    def poses(self, every: int = 1) -> list[ScopePose]:
        """Executed scope poses (every ``every``-th step)."""
        return [ScopePose.from_matrix(T, self.optics_deg) for T in self.world_T_tip_mm[::every]]

    def tip_speed_mm_s(self) -> np.ndarray:
        """Tip speed between steps, shape (T-1,)."""
        return np.linalg.norm(np.diff(self.p_tip_mm, axis=0), axis=1) / np.diff(self.times)

    def to_json(self) -> dict:
        """Summary (the arrays go to the ``.npz``)."""
        v = self.tip_speed_mm_s() if len(self.times) > 1 else np.zeros(1)
        return {
            "name": self.name, "side": self.side, "completed": self.completed,
            "steps": int(len(self.times)), "rate_hz": self.rate_hz,
            "executed_duration_s": self.duration_s, "planned_duration_s": self.planned_duration_s,
            "tip_path_length_mm": float(np.linalg.norm(np.diff(self.p_tip_mm, axis=0), axis=1).sum()),
            "max_tip_speed_mm_s": float(v.max()),
            "start_tip_mm": self.p_tip_mm[0].tolist(), "end_tip_mm": self.p_tip_mm[-1].tolist(),
            "stop": self.stop.to_json() if self.stop else None,
            **({"contact_map": self.contact.to_json()} if self.contact is not None else {}),
        }

    def save(self, out_dir: Path | str, stem: str = "execution") -> tuple[Path, Path]:
        """Write ``<stem>.npz`` (times, q, qd, world_T_tip_mm) and ``<stem>.json`` (summary).

        With contact points (tissue mode) also :data:`CONTACT_MAP_FILE` (``<stem>_contact_map.npz``
        for another stem; :meth:`ContactPoints.load` reads it), even when empty: "no contact" is recorded.
        Returns the two execution files.
        """
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        npz = out / f"{stem}.npz"
        np.savez_compressed(npz, times=self.times, q=self.q, qd=self.qd, world_T_tip_mm=self.world_T_tip_mm)
        js = out / f"{stem}.json"
        js.write_text(json.dumps(self.to_json(), indent=1))
        if self.contact is not None:
            self.contact.save(out / contact_map_name(stem))
        return npz, js


def contact_map_name(stem: str = "execution") -> str:
    """Name of the contact points file :meth:`ExecutionLog.save` writes with ``stem``."""
    return CONTACT_MAP_FILE if stem == "execution" else f"{stem}_{CONTACT_MAP_FILE}"


def control_times(duration_s: float, rate_hz: float) -> np.ndarray:
    """The control step times of a run of ``duration_s`` at ``rate_hz``, the end included, shape (T,)."""
    dt = 1.0 / rate_hz
    times = np.arange(int(np.floor(duration_s / dt + 1e-9)) + 1) * dt
    return np.append(times, duration_s) if times[-1] < duration_s - 1e-9 else times


def execute(setup: RobotSetup, trajectory: JointTrajectory, monitor: SafetyMonitor | None = None, *,
            rate_hz: float = DEFAULT_RATE_HZ, name: str = "", side: Side = "", optics_deg: float = 0.0,
            block_steps: int = BLOCK_STEPS) -> ExecutionLog:
    """Run a joint trajectory kinematically, checking every control step.

    Parameters
    ----------
    setup : RobotSetup
    trajectory : JointTrajectory
    monitor : SafetyMonitor, optional
        Stops the run at its first violation (the violating step is logged). In tissue mode the
        log carries its :meth:`~endonav.sim.monitor.SafetyMonitor.contact_points`.
    rate_hz : float
        Control rate.
    block_steps : int
        Steps computed and checked at a time (the log does not depend on it).

    Returns
    -------
    ExecutionLog
    """
    times = control_times(trajectory.duration, rate_hz)
    q_cmd, qd_cmd = trajectory.sample(times)
    q_cmd, qd_cmd = np.atleast_2d(q_cmd), np.atleast_2d(qd_cmd)
    if block_steps < 1:
        raise EndoNavError(f"block_steps must be an integer ≥ 1, got {block_steps!r}")
    data = setup.model.createData()
    tips = np.empty((len(times), 4, 4))
    stop = None
    last = len(times) - 1
    for a in range(0, len(times), block_steps):
        b = min(a + block_steps, len(times))
        # Kinematic simulation: the arm reaches the commanded state; the tip comes from its FK.
        tips[a:b] = forward_kinematics_mm(setup, q_cmd[a:b], data)
        if monitor is not None:
            hit = monitor.check_steps(np.arange(a, b), times[a:b], q_cmd[a:b], tips[a:b], qd_cmd[a:b])
            if hit is not None:
                last, stop = a + hit[0], hit[1]
                break
    sl = slice(0, last + 1)
    # the monitor's contact since its last reset, as its contact_stats (a new monitor: this run's)
    contact = monitor.contact_points() if monitor is not None and monitor.tissue else None
    return ExecutionLog(name, side, times[sl], q_cmd[sl], qd_cmd[sl], tips[sl], optics_deg, rate_hz,
                        trajectory.duration, stop, contact)
