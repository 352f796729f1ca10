"""A picture of an executed pass: tip speed, rotation speed and joint positions against their limits."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from endonav.sim.execute import ExecutionLog


def plot_execution(log: ExecutionLog, q_lower: np.ndarray, q_upper: np.ndarray, path: Path | str,
                   tip_limit_mm_s: float | None = None, angular_limit_deg_s: float | None = None,
                   joint_names=()) -> Path:
    """Write a three-panel PNG of one executed pass and return its path.

    Parameters
    ----------
    log : ExecutionLog
    q_lower, q_upper : ndarray, shape (nq,)
        Joint limits (positions are drawn as a fraction of each joint's range).
    path : path
    tip_limit_mm_s, angular_limit_deg_s : float, optional
        Drawn as dashed lines.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = log.times
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    if len(t) > 1:
        dt = np.diff(t)
        v = np.linalg.norm(np.diff(log.p_tip_mm, axis=0), axis=1) / dt
        R = log.world_T_tip_mm[:, :3, :3]
        rel = np.einsum("nji,njk->nik", R[:-1], R[1:])
        w = np.rad2deg(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))) / dt
        ax[0].plot(t[1:], v, lw=1)
        ax[1].plot(t[1:], w, lw=1, color="tab:orange")
    if tip_limit_mm_s:
        ax[0].axhline(tip_limit_mm_s, ls="--", color="k", lw=0.8)
    if angular_limit_deg_s:
        ax[1].axhline(angular_limit_deg_s, ls="--", color="k", lw=0.8)
    ax[0].set_ylabel("tip speed (mm/s)")
    ax[1].set_ylabel("rotation (°/s)")
    frac = (log.q - q_lower) / (q_upper - q_lower)
    names = list(joint_names) or [f"joint {i + 1}" for i in range(log.q.shape[1])]
    for j in range(log.q.shape[1]):
        ax[2].plot(t, frac[:, j], lw=1, label=names[j].replace("panda_", ""))
    ax[2].axhline(0, color="k", lw=0.8)
    ax[2].axhline(1, color="k", lw=0.8)
    ax[2].set_ylim(-0.05, 1.05)
    ax[2].set_ylabel("joint position\n(fraction of range)")
    ax[2].set_xlabel("time (s)")
    ax[2].legend(fontsize=7, ncol=4, loc="upper right")
    title = f"{log.name or 'pass'} ({log.side}): {log.duration_s:.1f} s"
    if log.stop is not None:
        title += f" — STOPPED: {log.stop.check} at step {log.stop.step}"
        for a in ax:
            a.axvline(log.stop.time_s, color="r", lw=1)
    ax[0].set_title(title)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
