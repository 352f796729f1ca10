"""A picture of an anatomy a person can judge it by (matplotlib, Agg).

Four panels, all in world mm with a 10 mm scale bar:

* the lateral wall of one cavity as seen from the septum (the classic atlas
  view of the turbinates: every air column is followed laterally from the
  septum to the first tissue it meets, coloured by that tissue's structure and
  shaded by how far lateral it lies, so turbinates bulge out bright);
* a sagittal label slice through that side's inferior turbinate;
* a coronal slice through both cavities at the middle of the middle turbinate;
* a coronal slice through the nasopharynx at the Eustachian tube orifices.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from endonav.anatomy.ontology import Side, check_side
from endonav.errors import EndoNavError

#: Figure size in pixels (width, height) at the default dpi.
FIGURE_SIZE_PX = (1600, 1100)
_DPI = 100

_COLOURS = {
    "nasal_cavity": (0.80, 0.92, 1.00),
    "inferior_meatus": (0.62, 0.85, 0.98),
    "middle_meatus": (0.45, 0.75, 0.95),
    "nasopharynx": (0.80, 0.95, 0.85),
    "choana": (0.60, 0.90, 0.75),
    "nostril": (1.00, 0.93, 0.75),
    "exterior": (0.97, 0.97, 0.97),
    "septum": (0.85, 0.45, 0.45),
    "inferior_turbinate": (0.90, 0.55, 0.15),
    "middle_turbinate": (0.55, 0.35, 0.75),
    "eustachian_tube": (0.15, 0.60, 0.35),
    "maxillary_sinus": (0.75, 0.85, 0.55),
    "sphenoid_sinus": (0.70, 0.80, 0.50),
    "oropharynx": (0.70, 0.90, 0.80),
    "hypopharynx": (0.65, 0.85, 0.75),
    "soft_palate": (0.75, 0.50, 0.55),
    "hard_palate": (0.65, 0.55, 0.50),
}
_TISSUE = (0.55, 0.52, 0.50)  # background tissue (bone, soft tissue)
_ABBREV = {"septum": "S", "inferior_turbinate": "IT", "middle_turbinate": "MT", "inferior_meatus": "IM",
           "middle_meatus": "MM", "nasopharynx": "NP", "eustachian_tube": "ET", "choana": "Ch",
           "nostril": "N", "nasal_cavity": "NC"}


def _label_rgb(anatomy) -> np.ndarray:
    """RGB per label id, shape (max_id + 1, 3); right-side air a shade darker than left."""
    lut = np.tile(np.array(_TISSUE), (int(max(e.id for e in anatomy.label_table)) + 1, 1))
    for e in anatomy.label_table:
        c = np.array(_COLOURS.get(e.structure, (0.9, 0.9, 0.5)))
        if e.side == "right" and e.kind == "air":
            c = c * 0.93
        lut[e.id] = c
    return lut


def _scale_bar(ax, length_mm: float = 10.0) -> None:
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    lo_x, lo_y = min(x0, x1), min(y0, y1)
    span_x, span_y = abs(x1 - x0), abs(y1 - y0)
    bx, by = lo_x + 0.05 * span_x, lo_y + 0.06 * span_y
    ax.plot([bx, bx + length_mm], [by, by], color="k", lw=4, solid_capstyle="butt")
    ax.text(bx + 0.5 * length_mm, by + 0.025 * span_y, f"{length_mm:.0f} mm", ha="center", va="bottom", fontsize=9)


def _centroid_mm(anatomy, structure: str, side: Side | None) -> np.ndarray | None:
    if not anatomy.has(structure, side):
        return None
    idx = np.argwhere(anatomy.mask(structure, side))
    if len(idx) == 0:
        return None
    return anatomy.voxel_to_world(idx.mean(0, keepdims=True))[0]


def _axis_coords(anatomy):
    """World coordinate of each voxel index along i, j, k (axis-aligned affine only)."""
    A = anatomy.affine
    if np.count_nonzero(A[:3, :3] - np.diag(np.diag(A[:3, :3]))) or np.any(np.diag(A[:3, :3]) <= 0):
        return None
    return [A[a, 3] + A[a, a] * np.arange(anatomy.labels.shape[a]) for a in range(3)]


def lateral_wall_view(anatomy, side: Side):
    """The lateral wall of one cavity as seen from the septum.

    Every (y, z) column of the side's airway (its air labels plus the shared
    nasopharynx, without the exterior) is followed laterally from the far
    side of the septum until it first meets tissue.

    Returns
    -------
    labels : ndarray of int, shape (J, K)
        Label id of the first tissue voxel (−1 where the column has no air).
    lateral_mm : ndarray of float, shape (J, K)
        How far lateral of the midline that tissue lies (NaN where no air).
    """
    coords = _axis_coords(anatomy)
    if coords is None:
        raise EndoNavError("render-anatomy needs an axis-aligned RAS label volume; resample the head first")
    xs = coords[0]
    s = -1.0 if side == "left" else 1.0
    ids = [e.id for e in anatomy.label_table if e.kind == "air" and e.structure != "exterior"
           and e.side in (side, None)]
    air = np.isin(anatomy.labels, ids)
    order = np.flatnonzero(s * xs >= -10.0)
    order = order[np.argsort(s * xs[order])]  # medial → lateral
    a = air[order]  # (n, J, K)
    seen_air = np.logical_or.accumulate(a, axis=0)
    tissue_after = seen_air & ~a
    has = tissue_after.any(axis=0)
    first = np.argmax(tissue_after, axis=0)
    lab = np.take_along_axis(anatomy.labels[order], first[None], axis=0)[0].astype(int)
    lateral = s * xs[order][first]
    lab[~has] = -1
    lateral = np.where(has, lateral, np.nan)
    return lab, lateral


def render_anatomy(anatomy, out_png: Path, side: Side = "left", dpi: int = _DPI) -> Path:
    """Draw the anatomy picture (see the module docstring) to a PNG.

    Parameters
    ----------
    anatomy : Anatomy
        Axis-aligned RAS label volume (phantoms and loaded heads are).
    out_png : Path
        Output file; parent directories are created.
    side : {"left", "right"}
        Cavity for the lateral-wall and sagittal panels.
    dpi : int
        Resolution; the image is ``FIGURE_SIZE_PX`` at the default 100.

    Returns
    -------
    Path
        ``out_png``.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    check_side(side, "side")
    out_png = Path(out_png)
    if out_png.suffix.lower() != ".png":
        raise EndoNavError(f"render output must be a .png file, got {out_png}")
    coords = _axis_coords(anatomy)
    if coords is None:
        raise EndoNavError("render-anatomy needs an axis-aligned RAS label volume; resample the head first")
    xs, ys, zs = coords
    lut = _label_rgb(anatomy)
    v = anatomy.spacing_mm
    ext_yz = (ys[0] - v[1] / 2, ys[-1] + v[1] / 2, zs[0] - v[2] / 2, zs[-1] + v[2] / 2)
    ext_xz = (xs[0] - v[0] / 2, xs[-1] + v[0] / 2, zs[0] - v[2] / 2, zs[-1] + v[2] / 2)

    fig = plt.figure(figsize=(FIGURE_SIZE_PX[0] / _DPI, FIGURE_SIZE_PX[1] / _DPI), dpi=_DPI)
    gs = fig.add_gridspec(2, 3, width_ratios=[1.45, 1.0, 0.42], height_ratios=[1, 1], wspace=0.25, hspace=0.28,
                          left=0.05, right=0.98, top=0.93, bottom=0.06)
    title = anatomy.source.get("kind", "anatomy")
    if "seed" in anatomy.source:
        title += f" seed {anatomy.source['seed']}"
    fig.suptitle(f"{title}: sinonasal anatomy (RAS mm; y anterior, z superior)", fontsize=13)

    # 1. lateral wall seen from the septum.
    ax = fig.add_subplot(gs[0, 0])
    lab, lateral = lateral_wall_view(anatomy, side)
    rgb = np.ones(lab.shape + (3,))
    ok = lab >= 0
    finite = lateral[ok]
    lo, hi = (np.nanpercentile(finite, 2), np.nanpercentile(finite, 98)) if finite.size else (0, 1)
    shade = np.clip(1.0 - 0.55 * (lateral - lo) / max(hi - lo, 1e-6), 0.4, 1.0)
    rgb[ok] = lut[lab[ok]] * shade[ok][:, None]
    ax.imshow(np.transpose(rgb, (1, 0, 2)), origin="lower", extent=ext_yz, interpolation="nearest")
    _crop_to(ax, ok, ys, zs)
    _annotate(ax, anatomy, np.where(ok, lab, 0), ys, zs, ("inferior_turbinate", "middle_turbinate", "eustachian_tube"))
    ax.set_title(f"{side} lateral nasal wall seen from the septum (brighter = more medial)", fontsize=10)
    ax.set_xlabel("y (mm, anterior →)")
    ax.set_ylabel("z (mm, superior →)")
    _scale_bar(ax)

    # 2. sagittal label slice through the inferior turbinate.
    ax = fig.add_subplot(gs[0, 1])
    c_it = _centroid_mm(anatomy, "inferior_turbinate", side)
    x_cut = c_it[0] if c_it is not None else (-8.0 if side == "left" else 8.0)
    i = int(np.clip(np.rint((x_cut - xs[0]) / v[0]), 0, len(xs) - 1))
    sl = anatomy.labels[i, :, :]
    ax.imshow(np.transpose(lut[sl], (1, 0, 2)), origin="lower", extent=ext_yz, interpolation="nearest")
    _crop_to(ax, np.isin(sl, anatomy.ids(kind="air")) & ~np.isin(sl, _exterior_ids(anatomy)), ys, zs)
    _annotate(ax, anatomy, sl, ys, zs, ("inferior_turbinate", "middle_turbinate", "inferior_meatus", "middle_meatus",
                                        "nasopharynx", "eustachian_tube", "nostril", "choana"))
    ax.set_title(f"sagittal slice x = {xs[i]:.1f} mm (through the {side} inferior turbinate)", fontsize=10)
    ax.set_xlabel("y (mm, anterior →)")
    ax.set_ylabel("z (mm)")
    _scale_bar(ax)

    # 3. coronal slice through the middle turbinates.
    ax = fig.add_subplot(gs[1, 0])
    c_mt = _centroid_mm(anatomy, "middle_turbinate", side)
    y_cut = c_mt[1] if c_mt is not None else float(np.median(ys))
    j = int(np.clip(np.rint((y_cut - ys[0]) / v[1]), 0, len(ys) - 1))
    _coronal(ax, anatomy, lut, j, ext_xz, xs, zs, f"coronal slice y = {ys[j]:.1f} mm (middle of the middle turbinate)")

    # 4. coronal slice through the Eustachian tube orifices.
    ax = fig.add_subplot(gs[1, 1])
    c_et = _centroid_mm(anatomy, "eustachian_tube", side)
    if c_et is None:
        c_et = _centroid_mm(anatomy, "nasopharynx", None)
    y_cut = c_et[1] if c_et is not None else float(ys[len(ys) // 4])
    j = int(np.clip(np.rint((y_cut - ys[0]) / v[1]), 0, len(ys) - 1))
    _coronal(ax, anatomy, lut, j, ext_xz, xs, zs, f"coronal slice y = {ys[j]:.1f} mm (nasopharynx, tubal orifices)")

    # Legend.
    ax = fig.add_subplot(gs[:, 2])
    ax.axis("off")
    handles = [Patch(color=_TISSUE, label="bone / soft tissue")]
    seen = set()
    for e in anatomy.label_table:
        name = e.structure.replace("_", " ") + (f" ({e.side})" if e.side and e.kind == "air" else "")
        key = name if e.kind == "air" else e.structure
        if key in seen:
            continue
        seen.add(key)
        handles.append(Patch(color=lut[e.id], label=(e.structure.replace("_", " ") if e.kind == "tissue" else name)))
    ax.legend(handles=handles, loc="center left", fontsize=9, frameon=False, title="labels")

    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=dpi)
    plt.close(fig)
    return out_png


def _exterior_ids(anatomy) -> list[int]:
    return [e.id for e in anatomy.label_table if e.structure == "exterior"]


def _crop_to(ax, mask2d: np.ndarray, a_coords: np.ndarray, b_coords: np.ndarray, margin_mm: float = 4.0) -> None:
    """Zoom an (a, b) image axis onto where ``mask2d`` (shape (A, B)) is true."""
    idx = np.argwhere(mask2d)
    if len(idx) == 0:
        return
    a0, b0 = idx.min(0)
    a1, b1 = idx.max(0)
    ax.set_xlim(a_coords[a0] - margin_mm, a_coords[a1] + margin_mm)
    ax.set_ylim(b_coords[b0] - margin_mm, b_coords[b1] + margin_mm)


def _annotate(ax, anatomy, sl: np.ndarray, a_coords: np.ndarray, b_coords: np.ndarray, structures) -> None:
    """Write each structure's abbreviation at its (largest part's) centre in a 2-D label image (A, B)."""
    from scipy import ndimage

    for e in anatomy.label_table:
        if e.structure not in structures:
            continue
        m = sl == e.id
        if m.sum() < 12:
            continue
        comp, n = ndimage.label(m)
        big = 1 + int(np.argmax(ndimage.sum(m, comp, range(1, n + 1))))
        ia, ib = np.argwhere(comp == big).mean(0)
        ax.text(np.interp(ia, np.arange(len(a_coords)), a_coords), np.interp(ib, np.arange(len(b_coords)), b_coords),
                _ABBREV.get(e.structure, e.structure), ha="center", va="center", fontsize=8, weight="bold",
                color="k")


def _coronal(ax, anatomy, lut, j, ext_xz, xs, zs, title) -> None:
    sl = anatomy.labels[:, j, :]
    ax.imshow(np.transpose(lut[sl], (1, 0, 2)), origin="lower", extent=ext_xz, interpolation="nearest")
    _annotate(ax, anatomy, sl, xs, zs, ("septum", "inferior_turbinate", "middle_turbinate", "inferior_meatus",
                                        "middle_meatus", "nasopharynx", "eustachian_tube", "nasal_cavity"))
    inner = np.isin(sl, anatomy.ids(kind="air")) & ~np.isin(sl, _exterior_ids(anatomy))
    _crop_to(ax, inner | np.isin(sl, anatomy.ids(kind="tissue")), xs, zs)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("x (mm): patient left ←   → patient right")
    ax.set_ylabel("z (mm)")
    _scale_bar(ax)
