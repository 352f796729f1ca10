"""Report pictures: coverage heatmaps on the anatomy, trajectories, endoscope frame strips.

All figures are matplotlib (Agg) PNGs in world RAS mm: sagittal panels look
at the side's lateral wall from the midline (y anterior to the right, z up),
axial panels from above (x across, y along).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from endonav.anatomy.ontology import STRUCTURES, Side, parse_structure_key  # noqa: E402


def coverage_heatmap(coverage_by_side: dict, out_png: Path, title: str = "Observed surface") -> Path:
    """Accumulated observation weight on the surface samples, per side.

    Parameters
    ----------
    coverage_by_side : dict of side -> CoverageMap
    out_png : Path
    """
    sides = list(coverage_by_side)
    fig, axes = plt.subplots(len(sides), 2, figsize=(13, 4.2 * len(sides)), squeeze=False,
                             gridspec_kw={"width_ratios": [2.2, 1]})
    for row, side in zip(axes, sides):
        cov = coverage_by_side[side]
        p = cov.samples.points_mm
        w = np.log1p(cov.weight / max(cov.weight.max(), 1e-12) * 50)
        seen = cov.observed
        order = np.argsort(p[:, 0] if side == "left" else -p[:, 0])  # draw the lateral wall last (nearest)
        for ax, (a, b), lab in ((row[0], (1, 2), ("y (mm, anterior →)", "z (mm)")),
                                (row[1], (0, 1), ("x (mm, right →)", "y (mm)"))):
            o = order if a == 1 else np.argsort(p[:, 2])
            ax.scatter(p[o, a][~seen[o]], p[o, b][~seen[o]], s=1.2, c="#b0b0b0", linewidths=0)
            sc = ax.scatter(p[o, a][seen[o]], p[o, b][seen[o]], s=1.6, c=w[o][seen[o]], cmap="jet", linewidths=0,
                            vmin=0, vmax=w.max() or 1)
            ax.set_aspect("equal")
            ax.set_xlabel(lab[0])
            ax.set_ylabel(lab[1])
        cv = cov.coverage()
        summary = ", ".join(f"{STRUCTURES[parse_structure_key(k)[0]].display} {v:.0f}%" for k, v in cv.items())
        row[0].set_title(f"{side} side, seen from the midline (grey: not observed)", fontsize=10)
        row[1].set_title("from above", fontsize=10)
        row[0].text(0.0, -0.22, summary, transform=row[0].transAxes, fontsize=8, wrap=True)
        fig.colorbar(sc, ax=row[1], shrink=0.8, label="observation weight (log)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return Path(out_png)


def trajectory_figure(anatomy, side: Side, planned: list[np.ndarray], executed: list[np.ndarray],
                      names: list[str], out_png: Path) -> Path:
    """Planned and executed tip paths of each pass over the side's airway wall (sagittal and axial).

    Parameters
    ----------
    planned, executed : list of ndarray, shape (N_i, 3)
        Tip positions of each pass.
    names : list of str
        Pass names.
    """
    wall = anatomy.wall
    keys = [k for k in wall.keys if parse_structure_key(k)[1] in (side, None) and not k.startswith("exterior")]
    faces = np.concatenate([wall.faces_of(k) for k in keys]) if keys else np.zeros(0, int)
    c = wall.mesh.triangles_center[faces]
    if len(c) > 40000:
        c = c[np.random.default_rng(0).choice(len(c), 40000, replace=False)]
    fig, axes = plt.subplots(1, 2, figsize=(14, 4.8), gridspec_kw={"width_ratios": [2.2, 1]})
    colors = plt.cm.tab10(np.arange(10))
    for ax, (a, b), lab in ((axes[0], (1, 2), ("y (mm, anterior →)", "z (mm)")),
                            (axes[1], (0, 1), ("x (mm, right →)", "y (mm)"))):
        ax.scatter(c[:, a], c[:, b], s=0.3, c="#c9b0a8", linewidths=0)
        for i, (pl, ex, name) in enumerate(zip(planned, executed, names)):
            col = colors[i % 10]
            ax.plot(pl[:, a], pl[:, b], "--", color=col, lw=1.2, label=f"{name} (planned)")
            ax.plot(ex[:, a], ex[:, b], "-", color=col, lw=2.0, alpha=0.7, label=f"{name} (executed)")
        ax.set_aspect("equal")
        ax.set_xlabel(lab[0])
        ax.set_ylabel(lab[1])
    nos = anatomy.nostrils[side].center_mm
    axes[0].plot(nos[1], nos[2], "k^", ms=8, label="nostril")
    axes[0].legend(fontsize=7, loc="upper left", ncol=2)
    axes[0].set_title(f"{side} side: tip trajectories (dashed planned, solid executed)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return Path(out_png)


def frame_strip(frame_pngs: list[Path], out_png: Path, title: str = "") -> Path:
    """Endoscope frames side by side in one PNG."""
    imgs = [plt.imread(str(p)) for p in frame_pngs]
    fig, axes = plt.subplots(1, len(imgs), figsize=(2.2 * len(imgs), 2.5), squeeze=False)
    for ax, im in zip(axes[0], imgs):
        ax.imshow(im)
        ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return Path(out_png)
