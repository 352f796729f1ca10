"""Report pictures: coverage heatmaps and contact maps on the anatomy, trajectories, endoscope frame strips.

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


#: Colour map of the contact map (dark violet: a light touch, yellow: the model's limit); no grey in it.
CONTACT_CMAP = "plasma"
#: The wall where the scope did not press.
NO_CONTACT_GREY = "#b0b0b0"


def side_wall_points(anatomy, side: Side) -> np.ndarray:
    """Vertices of the side's airway wall (its own structures and the shared ones, not the face), shape (V, 3)."""
    wall = anatomy.wall
    keys = [k for k in wall.keys if parse_structure_key(k)[1] in (side, None) and not k.startswith("exterior")]
    if not keys:
        return np.zeros((0, 3))
    faces = np.concatenate([wall.faces_of(k) for k in keys])
    return np.asarray(wall.mesh.vertices)[np.unique(wall.mesh.faces[faces])]


def wall_indentation(wall_points_mm, contact_points_mm, indentation_mm, within_mm: float = 1.0) -> np.ndarray:
    """Per wall point, the largest indentation of the contact points within ``within_mm`` (0: none), shape (V,)."""
    from scipy.spatial import cKDTree

    w = np.asarray(wall_points_mm, float).reshape(-1, 3)
    c = np.asarray(contact_points_mm, float).reshape(-1, 3)
    d = np.asarray(indentation_mm, float).reshape(-1)
    out = np.zeros(len(w))
    if not len(w) or not len(c):
        return out
    near = cKDTree(w).query_ball_point(c, r=within_mm)
    lengths = np.fromiter((len(n) for n in near), int, len(near))
    if lengths.sum():
        np.maximum.at(out, np.concatenate([np.asarray(n, int) for n in near]), np.repeat(d, lengths))
    return out


def contact_map(wall_points_mm, contact_points_mm, indentation_mm, side: Side, out_png: Path, *,
                max_indentation_mm: float = 1.0, within_mm: float = 1.0, summary: str = "",
                no_contact: str = "no contact") -> Path:
    """Where the scope pressed one side's wall: the wall coloured by the largest indentation nearby.

    Each wall point takes the largest indentation of the contact points within
    ``within_mm`` (:func:`wall_indentation`); 0 is grey (no contact), more is
    coloured up to ``max_indentation_mm`` (the safety model's limit) with a
    colour bar in mm (a press with no wall point that near is drawn itself).
    The panels are those of :func:`coverage_heatmap`
    (sagittal from the midline, axial from above); pressed points are drawn
    over the rest, the deepest last. Without any contact the wall is all grey,
    there is no colour bar and the panels say ``no_contact``.

    Parameters
    ----------
    wall_points_mm : array_like, shape (V, 3)
        The wall (e.g. :func:`side_wall_points`, or coverage samples).
    contact_points_mm, indentation_mm : array_like, shape (M, 3), (M,)
        Pressed wall points with their indentation (e.g. the passes' ``ContactPoints``, concatenated).
    summary : str
        A line under the panels (what was touched, how deep).
    """
    w = np.asarray(wall_points_mm, float).reshape(-1, 3)
    c = np.asarray(contact_points_mm, float).reshape(-1, 3)
    d = np.asarray(indentation_mm, float).reshape(-1)
    value = wall_indentation(w, c, d, within_mm)
    if len(c):  # a press with no wall point given near it (e.g. a wall of coverage samples): draw the press itself
        from scipy.spatial import cKDTree

        alone = np.ones(len(c), bool) if not len(w) else \
            ~np.isfinite(cKDTree(w).query(c, distance_upper_bound=within_mm)[0])
        w, value = np.concatenate([w, c[alone]]), np.concatenate([value, d[alone]])
    touched = value > 0
    vmax = float(max_indentation_mm) if max_indentation_mm > 0 else float(value.max() or 1.0)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.6), gridspec_kw={"width_ratios": [2.2, 1]})
    sc = None
    for ax, (a, b), lab in ((axes[0], (1, 2), ("y (mm, anterior →)", "z (mm)")),
                            (axes[1], (0, 1), ("x (mm, right →)", "y (mm)"))):
        ax.scatter(w[~touched, a], w[~touched, b], s=1.2, c=NO_CONTACT_GREY, linewidths=0)
        if touched.any():
            o = np.flatnonzero(touched)[np.argsort(value[touched], kind="stable")]  # the deepest on top
            sc = ax.scatter(w[o, a], w[o, b], s=4.0, c=value[o], cmap=CONTACT_CMAP, vmin=0.0, vmax=vmax,
                            linewidths=0)
        else:
            ax.text(0.5, 0.5, no_contact, transform=ax.transAxes, ha="center", va="center", fontsize=14,
                    bbox={"facecolor": "white", "edgecolor": "#808080", "boxstyle": "round"})
        ax.set_aspect("equal")
        ax.set_xlabel(lab[0])
        ax.set_ylabel(lab[1])
    if touched.any():
        head = (f"{side} side, seen from the midline: where the scope pressed (largest indentation within "
                f"{within_mm:g} mm; grey: no contact)")
    else:
        head = f"{side} side, seen from the midline: {no_contact}"
    axes[0].set_title(head, fontsize=10)
    axes[1].set_title("from above", fontsize=10)
    if sc is not None:
        fig.colorbar(sc, ax=axes[1], shrink=0.8, label="indentation (mm)")
    if summary:
        fig.text(0.01, 0.015, summary, fontsize=8, ha="left", va="bottom")
    fig.tight_layout(rect=(0, 0.05 if summary else 0, 1, 1))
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
