"""Measured dimensions of a head, for checking it against adult reference ranges.

Everything here is measured on the label volume (voxel extents, runs of air
between named tissues), never read back from phantom parameters, so the same
function checks a phantom and a loaded patient head alike. Structures a head
lacks give ``None``.

Conventions: RAS mm, axis-aligned label volume; an extent counts whole voxels
(``(last − first + 1) × spacing``). "Thirds" are the anterior, middle and
posterior thirds of a structure's anteroposterior extent; a per-third value is
taken on the coronal slice at the centre of the third.
"""

from __future__ import annotations

import math

import numpy as np

from endonav.anatomy.ontology import Side, check_side
from endonav.errors import EndoNavError

#: Adult reference ranges the phantom is checked against (anatomy.md), mm and degrees.
REFERENCE_RANGES = {
    "nostril_to_np_wall_mm": (80.0, 115.0),
    "cavity_height_mm": (40.0, 65.0),
    "middle_meatus_gap_mm": (1.5, 5.0),
    "inferior_turbinate_width_mm": (8.5, 14.5),  # 9–14 mm, half a voxel either side
    "inferior_turbinate_length_mm": (35.0, 55.0),  # 40–50 mm in standard texts
    "middle_turbinate_length_mm": (12.6, 28.2),  # 20.4 ± 2 × 3.9
    "middle_turbinate_height_thirds_mm": ((8.5, 17.7), (6.3, 13.1), (4.0, 8.2)),  # 13.1 / 9.7 / 6.1 ± 35 %
    "nasopharynx_height_mm": (12.75, 26.25),  # 19.5 ± 1.5 × 4.5
    "nasopharynx_depth_mm": (14.9, 28.7),  # 21.8 ± 1.5 × 4.6
    "nasopharynx_width_mm": (19.6, 31.0),  # 25.3 ± 1.5 × 3.8
    "nostril_length_mm": (10.0, 19.5),
    "nostril_width_mm": (5.5, 10.5),
    "nostril_separation_mm": (12.0, 18.0),
    "septal_deviation_deg": (0.0, 12.5),
}


def _coords(anatomy):
    A = np.asarray(anatomy.affine)
    R = A[:3, :3]
    if np.count_nonzero(R - np.diag(np.diag(R))) or np.any(np.diag(R) <= 0):
        raise EndoNavError("measuring needs an axis-aligned RAS label volume (positive diagonal affine)")
    return [A[a, 3] + R[a, a] * np.arange(anatomy.labels.shape[a]) for a in range(3)], np.diag(R).copy()


def _extent(idx: np.ndarray, spacing: float) -> float:
    return float((idx.max() - idx.min() + 1) * spacing) if len(idx) else 0.0


def _mask(anatomy, structure, side):
    return anatomy.mask(structure, side) if anatomy.has(structure, side) else None


def _thirds_slices(js: np.ndarray) -> list[int]:
    """Slice indices at the centres of the anterior, middle and posterior thirds (y grows anteriorly)."""
    lo, hi = int(js.min()), int(js.max())
    n = hi - lo + 1
    # Posterior is low j (small y); return anterior, middle, posterior.
    return [int(round(lo + n * f - 0.5)) for f in (5 / 6, 1 / 2, 1 / 6)]


def turbinate_dimensions(mask: np.ndarray, spacing: np.ndarray) -> dict:
    """Length (y), maximal height (z) and width (x) of a turbinate, and width and height per third.

    Parameters
    ----------
    mask : ndarray of bool, shape (I, J, K)
    spacing : ndarray, shape (3,)
    """
    idx = np.argwhere(mask)
    if len(idx) == 0:
        return {}
    js = np.unique(idx[:, 1])
    widths, heights = {}, {}
    for j in js:
        sl = np.argwhere(mask[:, j, :])
        widths[j] = _extent(sl[:, 0], spacing[0])
        heights[j] = _extent(sl[:, 1], spacing[2])
    thirds = _thirds_slices(js)
    pick = lambda d, j: d.get(j, d[min(d, key=lambda k: abs(k - j))])  # noqa: E731
    return {
        "length_mm": _extent(idx[:, 1], spacing[1]),
        "height_mm": max(heights.values()),
        "width_mm": max(widths.values()),
        "width_thirds_mm": [pick(widths, j) for j in thirds],
        "height_thirds_mm": [pick(heights, j) for j in thirds],
    }


def middle_meatus_gap(anatomy, side: Side) -> dict | None:
    """Gap between the middle turbinate and the lateral wall, along the turbinate.

    In every coronal slice through the middle turbinate, each row of turbinate
    voxels is followed laterally through air to the next tissue; the slice's
    gap is the median run length. Returns min / mean / max over the slices
    (mm) and the per-slice values, anterior first.
    """
    mt = _mask(anatomy, "middle_turbinate", side)
    if mt is None or not mt.any():
        return None
    (xs, ys, zs), sp = _coords(anatomy)
    air = anatomy.air_mask(side)
    s = -1 if side == "left" else 1
    gaps = []
    js = np.unique(np.argwhere(mt)[:, 1])
    for j in js[::-1]:  # anterior first
        sl_mt = mt[:, j, :]
        sl_air = air[:, j, :]
        runs = []
        for k in np.flatnonzero(sl_mt.any(axis=0)):
            row = np.flatnonzero(sl_mt[:, k])
            i = row.max() if s > 0 else row.min()  # lateral-most turbinate voxel
            n = 0
            i += s
            while 0 <= i < len(xs) and sl_air[i, k]:
                n += 1
                i += s
            if n > 0 and 0 <= i < len(xs):  # ended on tissue: a true gap
                runs.append(n * sp[0])
        if runs:
            gaps.append(float(np.median(runs)))
    if not gaps:
        return None
    g = np.array(gaps)
    return {"min": float(g.min()), "mean": float(g.mean()), "max": float(g.max()), "per_slice": gaps}


def septal_deviation(anatomy) -> tuple[float, str | None]:
    """Largest septal bow angle (degrees) and the side it bows into.

    The septal mid-surface is measured between the two cavities' air (so a
    head without a septum label works too): in each row of a coronal slice,
    halfway between the left cavity's most medial air voxel and the right
    cavity's. Per slice (the cavities' front 15 mm and back 10 mm excluded),
    the angle is the one between the line from the septum's top (crista galli)
    to its bottom and the line from the top to the most deviated point.
    """
    (xs, ys, zs), sp = _coords(anatomy)
    structures = ("nasal_cavity", "inferior_meatus", "middle_meatus", "choana")
    ids = {s: anatomy.ids(kind="air", side=s, structures=structures) for s in ("left", "right")}
    if not ids["left"] or not ids["right"]:
        return 0.0, None
    left = np.isin(anatomy.labels, ids["left"])
    right = np.isin(anatomy.labels, ids["right"])
    jl, jr = np.flatnonzero(left.any(axis=(0, 2))), np.flatnonzero(right.any(axis=(0, 2)))
    if len(jl) == 0 or len(jr) == 0:
        return 0.0, None
    j_lo = max(jl.min(), jr.min()) + int(round(10.0 / sp[1]))
    j_hi = min(jl.max(), jr.max()) - int(round(15.0 / sp[1]))
    nx = len(xs)
    best, best_side = 0.0, None
    for j in range(j_lo, j_hi + 1):
        L, R = left[:, j, :], right[:, j, :]
        rows = np.flatnonzero(L.any(axis=0) & R.any(axis=0))
        if len(rows) < 8:
            continue
        l_med = nx - 1 - np.argmax(L[::-1, rows], axis=0)  # most medial (largest x) left air
        r_med = np.argmax(R[:, rows], axis=0)  # most medial (smallest x) right air
        ok = r_med > l_med
        if ok.sum() < 8:
            continue
        xc = 0.5 * (xs[l_med[ok]] + xs[r_med[ok]])
        z = zs[rows[ok]]
        top, bot = np.argmax(z), np.argmin(z)
        t = (z - z[bot]) / max(z[top] - z[bot], 1e-6)
        off = xc - (xc[bot] + t * (xc[top] - xc[bot]))
        i = int(np.argmax(np.abs(off)))
        depth = z[top] - z[i]
        if depth <= 2.0:
            continue
        ang = math.degrees(math.atan2(abs(off[i]), depth))
        if ang > best:
            best, best_side = ang, ("right" if off[i] > 0 else "left")
    return best, best_side


def nostril_dimensions(anatomy, side: Side) -> dict | None:
    """Long and short axes of the nostril opening, from the nostril voxels just behind its plane."""
    if side not in anatomy.nostrils or not anatomy.has("nostril", side):
        return None
    n = anatomy.nostrils[side]
    idx = np.argwhere(anatomy.mask("nostril", side))
    p = anatomy.voxel_to_world(idx)
    h = (p - n.center_mm) @ n.normal
    slab = p[(h < -0.5) & (h > -2.5)]
    if len(slab) < 10:
        return None
    u, v = n.plane_basis()
    q = np.stack([(slab - n.center_mm) @ u, (slab - n.center_mm) @ v], axis=1)
    q -= q.mean(0)
    w, vecs = np.linalg.eigh(np.cov(q.T))
    proj = q @ vecs
    vox = float(anatomy.spacing_mm.mean())
    ext = proj.max(0) - proj.min(0) + vox
    return {"length_mm": float(ext.max()), "width_mm": float(ext.min()),
            "centroid_mm": [float(c) for c in slab.mean(0)]}


def measure_dimensions(anatomy, side: Side) -> dict:
    """Measured dimensions of one side of a head (plus the shared nasopharynx and septum).

    Parameters
    ----------
    anatomy : Anatomy
        Axis-aligned RAS label volume.
    side : {"left", "right"}

    Returns
    -------
    dict
        ``nostril_to_np_wall_mm`` (nostril sill to the posterior nasopharyngeal
        wall, along y in the lowest 12 mm above the floor), ``cavity_height_mm``,
        ``cavity_width_mm``, ``cavity_length_mm`` (nostril centre to the back
        of the choana), ``middle_meatus_gap_mm`` {min, mean, max, per_slice},
        ``inferior_turbinate`` and ``middle_turbinate`` {length_mm, height_mm,
        width_mm, width_thirds_mm, height_thirds_mm}, ``nasopharynx``
        {height_mm, depth_mm, width_mm}, ``nostril`` {length_mm, width_mm,
        separation_mm}, ``septal_deviation_deg`` and ``septal_deviation_side``.
        Missing structures give ``None``.
    """
    check_side(side, "side")
    (xs, ys, zs), sp = _coords(anatomy)
    out: dict = {"side": side}

    cav_ids = anatomy.ids(kind="air", side=side,
                          structures=("nasal_cavity", "inferior_meatus", "middle_meatus", "choana"))
    cav = np.isin(anatomy.labels, cav_ids) if cav_ids else None
    floor_z = None
    if cav is not None and cav.any():
        idx = np.argwhere(cav)
        floor_z = zs[idx[:, 2].min()]
        out["cavity_height_mm"] = _extent(idx[:, 2], sp[2])
        out["cavity_width_mm"] = max(_extent(np.argwhere(cav[:, j, :])[:, 0], sp[0]) for j in np.unique(idx[:, 1]))
        y_back = ys[idx[:, 1].min()]
    else:
        out["cavity_height_mm"] = out["cavity_width_mm"] = None
        y_back = None

    nos = anatomy.nostrils.get(side)
    npm = _mask(anatomy, "nasopharynx", None)
    if nos is not None and npm is not None and npm.any():
        sill_y = float(nos.outline_mm[np.argmin(nos.outline_mm[:, 2]), 1])
        z0 = floor_z if floor_z is not None else zs[np.argwhere(npm)[:, 2].min()]
        low = (zs >= z0) & (zs <= z0 + 12.0)
        sub = np.argwhere(npm[:, :, low])
        out["nostril_to_np_wall_mm"] = float(sill_y - (ys[sub[:, 1].min()] - 0.5 * sp[1])) if len(sub) else None
    else:
        out["nostril_to_np_wall_mm"] = None
    out["cavity_length_mm"] = (float(nos.center_mm[1] - (y_back - 0.5 * sp[1]))
                               if nos is not None and y_back is not None else None)

    out["middle_meatus_gap_mm"] = middle_meatus_gap(anatomy, side)
    for name in ("inferior_turbinate", "middle_turbinate"):
        m = _mask(anatomy, name, side)
        out[name] = turbinate_dimensions(m, sp) if m is not None and m.any() else None

    if npm is not None and npm.any():
        idx = np.argwhere(npm)
        js = np.unique(idx[:, 1])
        mid = js[(js >= np.percentile(js, 25)) & (js <= np.percentile(js, 75))]
        widths = [_extent(np.argwhere(npm[:, j, :])[:, 0], sp[0]) for j in mid]
        out["nasopharynx"] = {"height_mm": _extent(idx[:, 2], sp[2]), "depth_mm": _extent(idx[:, 1], sp[1]),
                              "width_mm": float(np.median(widths))}
    else:
        out["nasopharynx"] = None

    nd = nostril_dimensions(anatomy, side)
    if nd is not None:
        other = nostril_dimensions(anatomy, "left" if side == "right" else "right")
        nd["separation_mm"] = (float(np.linalg.norm(np.subtract(nd["centroid_mm"], other["centroid_mm"])))
                               if other is not None else None)
    out["nostril"] = nd
    out["septal_deviation_deg"], out["septal_deviation_side"] = septal_deviation(anatomy)
    return out
