"""Make docs/anatomy.md: the phantom's airway lumen against the adult references and a real adult airway.

Run from the project root::

    .venv/bin/python docs/make_anatomy.py [--seeds 20] [--cache PATH]

Writes ``docs/anatomy.md`` and the figures ``docs/anatomy_coronal.png``,
``docs/anatomy_sagittal.png`` and ``docs/anatomy_profile.png``; prints its
progress. Every number comes from :mod:`endonav.anatomy.lumen` measuring the
label volumes (phantom seeds 0 to N-1, decongested and at congestion 1) and
the real adult airway mask (``/work/shared/data/real/upper_airway_cbct.nii.gz``
or ``$ENDONAV_REAL_AIRWAY``). 3-8 minutes for 20 seeds (one core, load-dependent);
``--cache PATH`` keeps the measurements in a JSON file and reuses them on the
next run while the phantom, layers and lumen sources are unchanged.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from endonav.anatomy.lumen import (
    PASSAGE_STRUCTURES,
    REFERENCE_RANGES,
    SCOPE_RADII_MM,
    anterior_opening_mm,
    in_range,
    measure_airway_mask,
    measure_side_lumen,
)
from endonav.anatomy.phantom import generate_phantom

DOCS = Path(__file__).resolve().parent
REAL_PATH = Path(os.environ.get("ENDONAV_REAL_AIRWAY", "/work/shared/data/real/upper_airway_cbct.nii.gz"))
CONGESTIONS = (0.0, 1.0)
SIDES = ("left", "right")

WINDOW_MM = 27.0
"""The real airway's anterior passages are measured to this depth, before its sinus openings."""
SECTION_WINDOW_MM = (10.0, 25.0)
"""Depths of the real airway's cross-section and inscribed-sphere figures (behind the vestibule, before the end)."""
CORONAL_DEPTHS_MM = (10, 16, 25, 35, 45, 55, 65)
CROP_DEPTH_MM = 40.0
"""The window measurement sees the mask to this depth only (the distance field needs a few mm past the window)."""

T0 = time.time()


def log(msg: str) -> None:
    print(f"[{time.time() - T0:6.1f} s] {msg}", flush=True)


# ---------------------------------------------------------------------- measuring
def _jsonable(v):
    if isinstance(v, (np.floating, float)):
        return None if math.isnan(float(v)) else float(v)
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, (np.integer, int)):
        return int(v)
    return v


def _figs(f) -> dict:
    return {k: _jsonable(v) for k, v in f.figures().items()}


def _profile(f) -> dict:
    p = f.profile
    return {"depth_mm": p.depth_mm.tolist(), "area_cm2": p.area_cm2.tolist(), "max_radius_mm": p.max_radius_mm.tolist()}


def _depth_crop(mask: np.ndarray, affine: np.ndarray, nostril_y: float, depth_mm: float) -> np.ndarray:
    """The mask with everything deeper than ``depth_mm`` behind ``nostril_y`` cleared (RAS-ordered volume)."""
    ys = affine[1, 3] + affine[1, 1] * np.arange(mask.shape[1])
    return mask & ((nostril_y - ys) <= depth_mm)[None, :, None]


def phantom_air(head) -> np.ndarray:
    """Every air label of a phantom head except the outside air: what a CBCT airway mask would hold."""
    ids = [e.id for e in head.label_table if e.kind == "air" and e.structure != "exterior"]
    return np.isin(head.labels, ids)


def measure_phantom(head) -> dict:
    """Per side: the labelled-passage figures (nostril to choana) and the real airway's window figures."""
    air = phantom_air(head)
    opening = anterior_opening_mm(air, head.affine)
    out = {"opening_mm": opening.tolist()}
    for side in SIDES:
        f = measure_side_lumen(head, side)
        ids = [e.id for e in head.label_table
               if e.kind == "air" and e.side == side and e.structure in PASSAGE_STRUCTURES]
        side_air = _depth_crop(np.isin(head.labels, ids), head.affine, opening[1], CROP_DEPTH_MM)
        # As the real airway: one mask, nostril point from the whole airway's anterior tip, 0-27 mm. The
        # side's own labels stand in for the real airway's midline split (the septum may deviate).
        w = measure_airway_mask(side_air, head.affine, nostril_mm=opening, depth_max_mm=WINDOW_MM).both
        out[side] = {"figures": _figs(f), "profile": _profile(f), "window": _figs(w), "window_profile": _profile(w)}
    return out


def load_real():
    import nibabel as nib

    img = nib.as_closest_canonical(nib.load(str(REAL_PATH)))
    return np.asarray(img.dataobj) != 0, np.asarray(img.affine, dtype=float)


def real_midline_x(mask: np.ndarray, affine: np.ndarray, opening: np.ndarray) -> float:
    """x of the sagittal voxel plane with the least air 5-27 mm behind the nostril point, within 8 mm of it."""
    xs = affine[0, 3] + affine[0, 0] * np.arange(mask.shape[0])
    ys = affine[1, 3] + affine[1, 1] * np.arange(mask.shape[1])
    depth = opening[1] - ys
    cols = mask[:, (depth >= 5) & (depth <= WINDOW_MM), :].sum(axis=(1, 2))
    near = np.flatnonzero(np.abs(xs - opening[0]) <= 8.0)
    return float(xs[near[np.argmin(cols[near])]])


def real_sinus_depth(mask: np.ndarray, affine: np.ndarray, opening: np.ndarray, midline: float) -> float | None:
    """First depth (1 mm steps) where the air connected to the nostril reaches 20 mm lateral of the midline."""
    from scipy import ndimage

    xs = affine[0, 3] + affine[0, 0] * np.arange(mask.shape[0])
    ys = affine[1, 3] + affine[1, 1] * np.arange(mask.shape[1])
    depth = opening[1] - ys
    sel = np.flatnonzero((depth >= 0) & (depth <= 60.0))
    mask, depth = mask[:, sel, :], depth[sel]
    for d in np.arange(WINDOW_MM, 60.0, 1.0):
        w = mask & (depth <= d)[None, :, None]
        lab, _ = ndimage.label(w)
        keep = np.unique(lab[:, depth <= 1.0, :])
        keep = keep[keep > 0]
        conn = np.isin(lab, keep)
        x = xs[np.flatnonzero(conn.any(axis=(1, 2)))]
        if np.abs(x - midline).max() > 20.0:
            return float(d)
    return None


def measure_real(mask: np.ndarray, affine: np.ndarray) -> dict:
    opening = anterior_opening_mm(mask, affine)
    midline = real_midline_x(mask, affine, opening)
    cropped = _depth_crop(mask, affine, opening[1], CROP_DEPTH_MM)
    r = measure_airway_mask(cropped, affine, nostril_mm=opening, depth_max_mm=WINDOW_MM, midline_x_mm=midline)
    ys = affine[1, 3] + affine[1, 1] * np.arange(mask.shape[1])
    tip_y = float(ys[np.flatnonzero(mask.any(axis=(0, 2))).max()])
    # Whole mask per coronal plane (sinuses and all) for the profile figure: not a nasal-passage figure.
    depths = np.arange(0.0, 91.0, 1.0)
    j = np.rint((opening[1] - depths - affine[1, 3]) / affine[1, 1]).astype(int)
    per_layer = mask.sum(axis=(0, 2)) * abs(affine[0, 0] * affine[2, 2]) / 100.0
    return {
        "opening_mm": opening.tolist(), "tip_y_mm": tip_y, "midline_x_mm": midline,
        "total_ml": float(mask.sum() * abs(np.linalg.det(affine[:3, :3])) / 1000.0),
        "sinus_depth_mm": real_sinus_depth(mask, affine, opening, midline),
        "both": _figs(r.both), "both_profile": _profile(r.both),
        "halves": {s: {"window": _figs(f), "window_profile": _profile(f)} for s, f in r.halves.items()},
        "whole_mask_profile": {"depth_mm": depths.tolist(), "area_cm2": per_layer[j].tolist()},
    }


def measure_all(seeds, cache: Path | None) -> dict:
    if cache is not None and cache.exists():
        data = json.loads(cache.read_text())
        if data.get("seeds") == list(seeds) and data.get("sources") == _source_digest():
            log(f"measurements read from {cache}")
            return data
        log(f"{cache} holds other seeds or was measured on other sources: measuring again")
    data = {"seeds": list(seeds), "phantom": {}, "sources": _source_digest()}
    for c in CONGESTIONS:
        runs = []
        for seed in seeds:
            t = time.time()
            head = generate_phantom(seed, congestion=c)
            tg = time.time() - t
            runs.append({"seed": seed, **measure_phantom(head)})
            f = runs[-1]
            log(f"phantom seed {seed:2d} congestion {c:g}: generated {tg:.1f} s, measured {time.time() - t - tg:.1f} s; "
                f"volume L/R {f['left']['figures']['volume_ml']:.2f}/{f['right']['figures']['volume_ml']:.2f} mL")
        data["phantom"][f"{c:g}"] = runs
    log(f"real airway: {REAL_PATH}")
    mask, affine = load_real()
    data["real"] = measure_real(mask, affine)
    log(f"real airway measured: window 0-{WINDOW_MM:g} mm, midline x = {data['real']['midline_x_mm']:.1f} mm")
    data["measure_s"] = time.time() - T0
    if cache is not None:
        cache.write_text(json.dumps(data))
        log(f"measurements cached in {cache}")
    return data


# ---------------------------------------------------------------------- statistics
def _sides(data, c):
    return [(run, run[s]) for run in data["phantom"][f"{c:g}"] for s in SIDES]


def _prof_value(prof, lo, hi, how):
    d, a, r = (np.asarray(prof[k]) for k in ("depth_mm", "area_cm2", "max_radius_mm"))
    sel = (d >= lo - 1e-9) & (d <= hi + 1e-9)
    if not sel.any():
        return None
    return {"mean_area": float(a[sel].mean()), "min_radius": float(r[sel].min()),
            "max_radius": float(r[sel].max()), "volume_ml": float(a[sel].sum() * 100 * 1.0 / 1000)}[how]


def values(data, c, getter) -> list:
    return [getter(s) for _, s in _sides(data, c)]


def fmt_stat(vals, kind: str) -> str:
    n = len(vals)
    if kind == "bool":
        yes = sum(1 for v in vals if v is True)
        return f"yes in {yes}/{n}"
    have = [float(v) for v in vals if v is not None]
    missing = n - len(have)
    if kind == "stop":
        if not have:
            return f"never stops ({n}/{n} reach the end)"
        body = f"{np.mean(have):.0f} ({min(have):.0f}–{max(have):.0f})"
        return body + (f"; reaches the end in {missing}/{n}" if missing else "")
    if not have:
        return f"none in {n}/{n}"
    if kind == "pct":
        body = f"{np.mean(have):.0%} ({min(have):.0%}–{max(have):.0%})"
    else:
        p = int(kind)
        body = f"{np.mean(have):.{p}f} ({min(have):.{p}f}–{max(have):.{p}f})"
    return body + (f"; none in {missing}/{n}" if missing else "")


def fmt_real(halves: dict, getter, kind: str) -> str:
    out = []
    for s in SIDES:
        v = getter(halves[s])
        if kind == "bool":
            t = "-" if v is None else ("yes" if v else "no")
        elif kind == "stop":
            t = "reaches 27" if v is None else f"{v:.0f}"
        elif v is None:
            t = "-"
        elif kind == "pct":
            t = f"{v:.0%}"
        else:
            t = f"{v:.{int(kind)}f}"
        out.append(f"{s[0].upper()} {t}")
    return ", ".join(out)


def ref(key: str) -> str:
    r = REFERENCE_RANGES[key]
    return f"{r.low:g}–{r.high:g} [{list(REFERENCE_RANGES).index(key) + 1}]"


# ---------------------------------------------------------------------- table
def build_table(data) -> tuple[list[str], list[str]]:
    real = data["real"]
    halves = real["halves"]
    fig = lambda k: (lambda s: s["figures"][k])
    win = lambda k: (lambda s: s["window"][k])
    wprof = lambda lo, hi, how: (lambda s: _prof_value(s["window_profile"], lo, hi, how))
    prof = lambda lo, hi, how: (lambda s: _prof_value(s["profile"], lo, hi, how))
    na = "not measurable: one label with the sinuses, no choana, no tissue labels"
    rows_a = [
        # label, getter, kind, reference, real
        ("volume, nostril to choana (mL)", fig("volume_ml"), "2", ref("volume_ml"),
         (f"not measurable: one label ({real['total_ml']:.0f} mL with sinuses and pharynx); its sections hold sinus "
          f"air from about 28 mm, the air reaches the maxillary sinus at about {real['sinus_depth_mm'] or 36:.0f} mm; "
          "0–27 mm: see B")),
        ("wall area (cm²)", fig("wall_area_cm2"), "1", "≈ 80–90 (160–180 both sides, textbooks; anatomy.md)",
         "not measurable (as volume)"),
        ("surface / volume (per mm)", fig("surface_to_volume_per_mm"), "2", ref("surface_to_volume_per_mm"),
         "not measurable (as volume); 0–27 mm: see B"),
        ("nostril to choana (mm)", fig("choana_depth_mm"), "1", "≈ 91 (iLADDER PD01 meshes; anatomy.md)",
         "not measurable: no choana label"),
        ("mean cross-section 20–60 mm (cm²)", fig("mean_cross_section_20_60_cm2"), "2",
         ref("mean_cross_section_20_60_cm2"),
         "20–27 mm only: " + fmt_real(halves, win("mean_cross_section_20_60_cm2"), "2")
         + "; deeper sections hold sinus air"),
        ("volume 20–50 mm (mL)", prof(20, 49, "volume_ml"), "2", "≈ 3.7 (acoustic rhinometry, men; anatomy.md)",
         "not measurable (sinus air from about 28 mm)"),
        ("valve depth (mm)", fig("valve_depth_mm"), "1", ref("valve_depth_mm"),
         "narrowest 5–27 mm: " + fmt_real(halves, win("valve_depth_mm"), "0")
         + " (the 5–35 mm valve window is cut at 27 mm)"),
        ("valve area (cm²)", fig("valve_area_cm2"), "2", ref("valve_area_cm2"),
         "narrowest 5–27 mm: " + fmt_real(halves, win("valve_area_cm2"), "2")),
        ("valve is the narrowest section", fig("valve_is_narrowest"), "bool",
         "yes (the valve is the narrowest section; anatomy.md)", "not measurable beyond 27 mm"),
        ("IT-head dip depth (mm)", fig("it_dip_depth_mm"), "1", ref("it_dip_depth_mm"),
         "not measurable: 30–50 mm sections hold sinus air"),
        ("IT-head dip area (cm²)", fig("it_dip_area_cm2"), "2", "0.98 ± 0.31 (Gomes 2008); 0.49 / 0.61 women / men (PubMed 17607151); anatomy.md",
         "not measurable (as the depth)"),
        ("olfactory cleft width (mm)", fig("olfactory_cleft_width_mm"), "1", ref("olfactory_cleft_width_mm"), na),
        ("inferior meatus width (mm)", fig("inferior_meatus_width_mm"), "1", ref("inferior_meatus_width_mm"), na),
        ("middle meatus width (mm)", fig("middle_meatus_width_mm"), "1", ref("middle_meatus_width_mm"), na),
    ]
    for r, mm in zip(SCOPE_RADII_MM, ("1.9", "2.7", "4")):
        rows_a.append((f"r {r:g} mm sphere ({mm} mm scope): passable fraction, nostril to choana",
                       fig(f"scope_r{r:g}_passable_fraction"), "pct",
                       "4 mm scope: clear of the mucosa only in the widest parts (anatomy.md)" if r == 2.0 else "-",
                       "not measurable beyond 27 mm"))
        rows_a.append((f"r {r:g} mm sphere: stops at depth (mm)", fig(f"scope_r{r:g}_stop_depth_mm"), "stop", "-",
                       "not measurable beyond 27 mm"))
    lo, hi = SECTION_WINDOW_MM
    rows_b = [
        ("volume 0–27 mm (mL)", win("volume_ml"), "2", "-", fmt_real(halves, win("volume_ml"), "2")),
        ("surface / volume 0–27 mm (per mm)", win("surface_to_volume_per_mm"), "2", "-",
         fmt_real(halves, win("surface_to_volume_per_mm"), "2")),
        (f"mean cross-section {lo:g}–{hi:g} mm (cm²)", wprof(lo, hi, "mean_area"), "2",
         "real airway, both sides: 2.4–2.8 per section (anatomy.md)",
         fmt_real(halves, wprof(lo, hi, "mean_area"), "2")),
        ("narrowest section 5–27 mm (cm²)", win("narrowest_area_cm2"), "2", ref("valve_area_cm2"),
         fmt_real(halves, win("narrowest_area_cm2"), "2")),
        ("narrowest section 5–27 mm: depth (mm)", win("narrowest_depth_mm"), "1", ref("valve_depth_mm"),
         fmt_real(halves, win("narrowest_depth_mm"), "0")),
        (f"largest inscribed sphere {lo:g}–{hi:g} mm: radius (mm)", wprof(lo, hi, "max_radius"), "2",
         "real airway: 2.1–2.3 (anatomy.md)", fmt_real(halves, wprof(lo, hi, "max_radius"), "2")),
        (f"largest sphere at the tightest plane {lo:g}–{hi:g} mm: radius (mm)", wprof(lo, hi, "min_radius"), "2",
         "-", fmt_real(halves, wprof(lo, hi, "min_radius"), "2")),
    ]
    for r, mm in zip(SCOPE_RADII_MM, ("1.9", "2.7", "4")):
        rows_b.append((f"r {r:g} mm sphere ({mm} mm scope): passable fraction 0–27 mm",
                       win(f"scope_r{r:g}_passable_fraction"), "pct", "-",
                       fmt_real(halves, win(f"scope_r{r:g}_passable_fraction"), "pct")))
        rows_b.append((f"r {r:g} mm sphere: stops at depth (mm), 0–27 mm", win(f"scope_r{r:g}_stop_depth_mm"), "stop",
                       "-", fmt_real(halves, win(f"scope_r{r:g}_stop_depth_mm"), "stop")))

    n = len(_sides(data, 0.0))
    head = (f"| figure (per side) | reference | phantom, decongested: mean (min–max), {n} sides "
            f"| phantom, resting (congestion 1): mean (min–max), {n} sides | real adult airway (L / R half) |")
    sep = "|---|---|---|---|---|"

    def render(rows):
        out = [head, sep]
        for label, get, kind, reference, real_text in rows:
            cells = [fmt_stat(values(data, c, get), kind) for c in CONGESTIONS]
            out.append(f"| {label} | {reference} | {cells[0]} | {cells[1]} | {real_text} |")
        return out

    return render(rows_a), render(rows_b)


def in_range_table(data) -> list[str]:
    """How many sides lie inside each reference range of lumen.REFERENCE_RANGES."""
    out = ["| figure | reference | decongested: sides inside (below / above) | resting: sides inside (below / above) |",
           "|---|---|---|---|"]
    for key, r in REFERENCE_RANGES.items():
        cells = []
        for c in CONGESTIONS:
            v = values(data, c, lambda s, key=key: s["figures"].get(key))
            have = [x for x in v if x is not None]
            below = sum(1 for x in have if x < r.low)
            above = sum(1 for x in have if x > r.high)
            missing = len(v) - len(have)
            cells.append(f"{len(have) - below - above}/{len(v)} ({below} / {above})"
                         + (f", missing {missing}" if missing else ""))
        out.append(f"| `{key}` | {r.low:g}–{r.high:g} | {cells[0]} | {cells[1]} |")
    return out


# ---------------------------------------------------------------------- figures
def _coronal_slice(mask, affine, y_mm):
    j = int(np.rint((y_mm - affine[1, 3]) / affine[1, 1]))
    if not (0 <= j < mask.shape[1]):
        return np.zeros((mask.shape[0], mask.shape[2]), bool)
    return mask[:, j, :]


def _extent_xz(mask, affine, x0, z0):
    """imshow extent of an (x, z) slice in mm relative to (x0, z0), with z up."""
    sx, sz = affine[0, 0], affine[2, 2]
    x = affine[0, 3] + sx * np.array([-0.5, mask.shape[0] - 0.5]) - x0
    z = affine[2, 3] + sz * np.array([-0.5, mask.shape[2] - 0.5]) - z0
    return [x[0], x[1], z[0], z[1]]


def _save(fig, name: str, dpi: int) -> Path:
    """Write ``fig`` to ``docs/<name>``, close it and say so; returns the path."""
    import matplotlib.pyplot as plt

    path = DOCS / name
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    log(f"wrote {path}")
    return path


def make_figures(data, heads, real_mask, real_affine) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    real = data["real"]
    ro = np.asarray(real["opening_mm"])
    rows = []
    for c, head in heads.items():
        air = phantom_air(head)
        o = np.asarray(anterior_opening_mm(air, head.affine))
        sept = head.mask("septum")
        xs = head.affine[0, 3] + head.affine[0, 0] * np.arange(air.shape[0])
        mid = float(xs[np.argwhere(sept)[:, 0]].mean())
        rows.append((f"phantom seed 0\n{'decongested' if c == 0 else 'resting (congestion 1)'}", air, head.affine, o, mid))
    rows.append(("real adult airway\n(CBCT, one label)", real_mask, real_affine, ro, real["midline_x_mm"]))
    # One mm window for every panel: the union of the air on the shown slices.
    xlo = zlo = np.inf
    xhi = zhi = -np.inf
    for _, m, A, o, mid in rows:
        for d in CORONAL_DEPTHS_MM:
            sl = _coronal_slice(m, A, o[1] - d)
            if sl.any():
                ik = np.argwhere(sl)
                x = A[0, 3] + A[0, 0] * ik[:, 0] - mid
                z = A[2, 3] + A[2, 2] * ik[:, 1] - o[2]
                xlo, xhi, zlo, zhi = min(xlo, x.min()), max(xhi, x.max()), min(zlo, z.min()), max(zhi, z.max())
    xr = max(abs(xlo), abs(xhi)) + 3
    zlo, zhi = zlo - 3, zhi + 3
    # Height of the air within 15 mm of the midline on two sections (quoted in the discussion).
    heights = {}
    for tag, (_, m, A, o, mid) in zip(("d", "r", "real"), rows):
        for d in (16, 25):
            ik = np.argwhere(_coronal_slice(m, A, o[1] - d))
            sel = np.abs(A[0, 3] + A[0, 0] * ik[:, 0] - mid) <= 15.0
            z = A[2, 3] + A[2, 2] * ik[sel, 1]
            heights[f"{tag}{d}"] = float(z.max() - z.min() + abs(A[2, 2])) if len(z) else 0.0
    out = {"heights": heights}
    ncol = len(CORONAL_DEPTHS_MM)
    panel_w = 2.3
    panel_h = panel_w * (zhi - zlo) / (2 * xr)
    fig, axes = plt.subplots(len(rows), ncol, figsize=(panel_w * ncol + 0.6, panel_h * len(rows) + 1.0),
                             squeeze=False, facecolor="white")
    for r, (name, m, A, o, mid) in enumerate(rows):
        for cidx, d in enumerate(CORONAL_DEPTHS_MM):
            ax = axes[r, cidx]
            sl = _coronal_slice(m, A, o[1] - d)
            ax.imshow(sl.T.astype(float), origin="lower", cmap="gray", vmin=0, vmax=1, interpolation="nearest",
                      extent=_extent_xz(m, A, mid, o[2]))
            ax.set_facecolor("black")
            ax.set_xlim(-xr, xr)
            ax.set_ylim(zlo, zhi)
            ax.set_aspect("equal")
            area = sl.sum() * abs(A[0, 0] * A[2, 2]) / 100.0
            ax.text(0.03, 0.97, f"{area:.2f} cm²", color="yellow", fontsize=7, va="top", transform=ax.transAxes)
            ax.tick_params(labelsize=6)
            if r == 0:
                ax.set_title(f"{d} mm behind the nostril", fontsize=8)
            if cidx == 0:
                ax.set_ylabel(f"{name}\nz (mm)", fontsize=7)
            else:
                ax.set_yticklabels([])
            if r == len(rows) - 1:
                ax.set_xlabel("x from midline (mm), R →", fontsize=7)
            else:
                ax.set_xticklabels([])
    fig.suptitle("Coronal sections, air white (all air labels but the outside; the real mask as it is), "
                 "same mm scale; yellow: air in the section, both sides", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    out["coronal"] = _save(fig, "anatomy_coronal.png", dpi=120)

    # Sagittal: the plane through the left passage's median x, and the air thickness across the left half.
    fig, axes = plt.subplots(len(rows), 2, figsize=(13.0, 2.9 * len(rows)), squeeze=False, facecolor="white")
    for r, (name, m, A, o, mid) in enumerate(rows):
        label = name.replace("\n", " ")
        xs = A[0, 3] + A[0, 0] * np.arange(m.shape[0])
        ys = A[1, 3] + A[1, 1] * np.arange(m.shape[1])
        depth = o[1] - ys
        sel = (depth >= 10) & (depth <= 60)
        half = (xs < mid)
        if label.startswith("real"):  # the passage, not the maxillary sinus: within 15 mm of the midline
            half &= np.abs(xs - mid) <= 15.0
        left = m & half[:, None, None]
        i = int(np.median(np.argwhere(left & sel[None, :, None])[:, 0]))
        ext = [o[1] - (A[1, 3] + A[1, 1] * (-0.5)), o[1] - (A[1, 3] + A[1, 1] * (m.shape[1] - 0.5)),
               A[2, 3] + A[2, 2] * -0.5 - o[2], A[2, 3] + A[2, 2] * (m.shape[2] - 0.5) - o[2]]
        thick = left.sum(axis=0) * abs(A[0, 0])  # (y, z) mm of air across the half
        for cidx, (img, vmax, what) in enumerate((
                (m[i].astype(float), 1.0, f"plane x = {xs[i] - mid:+.1f} mm from the midline"),
                (thick, 8.0, "air across the left half" + (" (within 15 mm of the midline)"
                                                            if label.startswith("real") else "")
                 + ", 0 (black) to 8 mm (white)"))):
            ax = axes[r, cidx]
            ax.imshow(img.T, origin="lower", cmap="gray", vmin=0, vmax=vmax, interpolation="nearest", extent=ext)
            ax.set_facecolor("black")
            ax.set_xlim(-5, 100)
            ax.set_ylim(min(zlo, -25), zhi)
            ax.set_aspect("equal")
            for d in CORONAL_DEPTHS_MM:
                ax.axvline(d, color="tab:red", lw=0.5, alpha=0.6)
            ax.set_title(f"{label}: {what}", fontsize=8)
            ax.set_ylabel("z (mm)", fontsize=7)
            ax.tick_params(labelsize=6)
    for cidx in range(2):
        axes[-1, cidx].set_xlabel("depth behind the nostril (mm), posterior →; red: the coronal sections", fontsize=7)
    fig.tight_layout()
    out["sagittal"] = _save(fig, "anatomy_sagittal.png", dpi=110)

    # Cross-section profiles.
    fig, ax = plt.subplots(figsize=(8.5, 5.4), facecolor="white")
    ref_mean = REFERENCE_RANGES["mean_cross_section_20_60_cm2"]
    ref_valve = REFERENCE_RANGES["valve_area_cm2"]
    ref_vd = REFERENCE_RANGES["valve_depth_mm"]
    ax.fill_between([20, 60], ref_mean.low, ref_mean.high, color="tab:green", alpha=0.12,
                    label=f"reference mean cross-section 20–60 mm ({ref_mean.low:g}–{ref_mean.high:g} cm²)")
    ax.fill_between([ref_vd.low, ref_vd.high], ref_valve.low, ref_valve.high, color="tab:orange", alpha=0.18,
                    label="reference valve (12–30 mm, 0.3–1.0 cm²)")
    for c, colour in zip(CONGESTIONS, ("tab:blue", "tab:purple")):
        profs = [s["profile"] for _, s in _sides(data, c)]
        dmax = int(max(max(p["depth_mm"]) for p in profs))
        grid = np.arange(0, dmax + 1)
        arr = np.full((len(profs), len(grid)), np.nan)
        for k, p in enumerate(profs):
            d = np.asarray(p["depth_mm"]).astype(int)
            arr[k, d] = p["area_cm2"]
        mean = np.nanmean(arr, axis=0)
        ax.fill_between(grid, np.nanmin(arr, axis=0), np.nanmax(arr, axis=0), color=colour, alpha=0.18)
        ax.plot(grid, mean, color=colour, lw=1.5,
                label=f"phantom {'decongested' if c == 0 else 'resting'}: mean and min–max of {len(profs)} sides")
    for s, ls in zip(SIDES, ("-", "--")):
        p = real["halves"][s]["window_profile"]
        ax.plot(p["depth_mm"], p["area_cm2"], color="black", ls=ls, lw=1.5, label=f"real airway, {s} half, 0–27 mm")
    w = real["whole_mask_profile"]
    d = np.asarray(w["depth_mm"])
    ax.plot(d[d >= WINDOW_MM], np.asarray(w["area_cm2"])[d >= WINDOW_MM] / 2, color="grey", lw=1, ls=":",
            label="real airway deeper: whole mask / 2 (with sinuses, not a passage)")
    ax.set_xlim(0, 95)
    ax.set_ylim(0, 4.0)
    ax.set_xlabel("depth behind the nostril (mm)")
    ax.set_ylabel("air in the coronal section, per side (cm²)")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out["profile"] = _save(fig, "anatomy_profile.png", dpi=110)
    return out


# ---------------------------------------------------------------------- the document
def _source_digest() -> str:
    """Short SHA-1 of the phantom and lumen sources as this run read them (the working tree may differ from HEAD)."""
    import hashlib

    from endonav.anatomy import layers, lumen, phantom

    return ", ".join(f"`{Path(m.__file__).name}` {hashlib.sha1(Path(m.__file__).read_bytes()).hexdigest()[:10]}"
                     for m in (phantom, layers, lumen))


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=DOCS, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def summary_numbers(data) -> dict:
    """Numbers quoted in the discussion."""
    def stats(c, get):
        v = [x for x in values(data, c, get) if x is not None]
        return (float(np.mean(v)), float(min(v)), float(max(v))) if v else (None, None, None)

    fig = lambda k: (lambda s: s["figures"][k])
    win = lambda k: (lambda s: s["window"][k])
    n = {}
    for c, tag in zip(CONGESTIONS, ("d", "r")):
        n[f"{tag}_mean"] = stats(c, fig("mean_cross_section_20_60_cm2"))
        n[f"{tag}_vol"] = stats(c, fig("volume_ml"))
        n[f"{tag}_vol_in"] = sum(1 for v in values(data, c, fig("volume_ml")) if in_range("volume_ml", v))
        n[f"{tag}_sv"] = stats(c, fig("surface_to_volume_per_mm"))
        n[f"{tag}_valve"] = stats(c, fig("valve_area_cm2"))
        n[f"{tag}_narrowest_yes"] = sum(1 for v in values(data, c, fig("valve_is_narrowest")) if v)
        n[f"{tag}_below_mean_ref"] = sum(1 for v in values(data, c, fig("mean_cross_section_20_60_cm2"))
                                         if v is not None and v < REFERENCE_RANGES["mean_cross_section_20_60_cm2"].low)
        for r in SCOPE_RADII_MM:
            n[f"{tag}_fit{r:g}"] = stats(c, fig(f"scope_r{r:g}_passable_fraction"))
            n[f"{tag}_stop{r:g}"] = stats(c, fig(f"scope_r{r:g}_stop_depth_mm"))
            n[f"{tag}_full{r:g}"] = sum(1 for v in values(data, c, fig(f"scope_r{r:g}_stop_depth_mm")) if v is None)
            n[f"{tag}_wfit{r:g}"] = stats(c, win(f"scope_r{r:g}_passable_fraction"))
        n[f"{tag}_wvol"] = stats(c, win("volume_ml"))
        n[f"{tag}_wsec"] = stats(c, lambda s: _prof_value(s["window_profile"], *SECTION_WINDOW_MM, "mean_area"))
        n[f"{tag}_wrad"] = stats(c, lambda s: _prof_value(s["window_profile"], *SECTION_WINDOW_MM, "min_radius"))
        n[f"{tag}_dip_none"] = sum(1 for v in values(data, c, fig("it_dip_depth_mm")) if v is None)
        n[f"{tag}_len"] = stats(c, fig("choana_depth_mm"))
        spacing = [s["figures"]["it_dip_depth_mm"] - s["figures"]["valve_depth_mm"] for _, s in _sides(data, c)
                   if s["figures"]["it_dip_depth_mm"] is not None and s["figures"]["valve_depth_mm"] is not None]
        n[f"{tag}_dip_minus_valve"] = (float(np.mean(spacing)), float(min(spacing)), float(max(spacing)))
        n[f"{tag}_wall"] = stats(c, fig("wall_area_cm2"))
        n[f"{tag}_vol2050"] = stats(c, lambda s: _prof_value(s["profile"], 20, 49, "volume_ml"))
        n[f"{tag}_dipa"] = stats(c, fig("it_dip_area_cm2"))
        n[f"{tag}_wsv"] = stats(c, win("surface_to_volume_per_mm"))
        n[f"{tag}_vd"] = stats(c, fig("valve_depth_mm"))
        n[f"{tag}_dip"] = stats(c, fig("it_dip_depth_mm"))
        n[f"{tag}_cleft"] = stats(c, fig("olfactory_cleft_width_mm"))
        n[f"{tag}_mm"] = stats(c, fig("middle_meatus_width_mm"))
        n[f"{tag}_im"] = stats(c, fig("inferior_meatus_width_mm"))
        n[f"{tag}_wmaxr"] = stats(c, lambda s: _prof_value(s["window_profile"], *SECTION_WINDOW_MM, "max_radius"))
        n[f"{tag}_wnarrow"] = stats(c, win("narrowest_area_cm2"))
        n[f"{tag}_wentry0"] = sum(1 for v in values(data, c, win("scope_r2_stop_depth_mm")) if v == 0.0)
        n[f"{tag}_mean_in"] = sum(1 for v in values(data, c, fig("mean_cross_section_20_60_cm2"))
                                  if in_range("mean_cross_section_20_60_cm2", v))
        for k in ("middle_meatus_width_mm", "olfactory_cleft_width_mm", "inferior_meatus_width_mm"):
            n[f"{tag}_{k}_below"] = sum(1 for v in values(data, c, fig(k)) if v is not None and v < 1.0)
        n[f"{tag}_valve_in"] = sum(1 for v in values(data, c, fig("valve_area_cm2")) if in_range("valve_area_cm2", v))
        n[f"{tag}_narrow_depth"] = stats(c, fig("narrowest_depth_mm"))
        n[f"{tag}_narrow_area"] = stats(c, fig("narrowest_area_cm2"))
        elsewhere = lambda k: (lambda s: None if s["figures"]["valve_is_narrowest"] else s["figures"][k])
        n[f"{tag}_narrow_else_depth"] = stats(c, elsewhere("narrowest_depth_mm"))
        n[f"{tag}_narrow_else_area"] = stats(c, elsewhere("narrowest_area_cm2"))
        n[f"{tag}_valve_else"] = stats(c, elsewhere("valve_area_cm2"))
        n[f"{tag}_dip_area"] = stats(c, fig("it_dip_area_cm2"))
    p0 = data["phantom"]["0"][0]["left"]
    d0, r0 = np.asarray(p0["profile"]["depth_mm"]), np.asarray(p0["profile"]["max_radius_mm"])
    behind = (d0 >= p0["figures"]["valve_depth_mm"] + 3) & (d0 <= p0["figures"]["choana_depth_mm"] - 10)
    n["seed0_radius_behind_valve"] = (float(np.percentile(r0[behind], 10)), float(np.percentile(r0[behind], 90)))
    h = data["real"]["halves"]
    n["real_wmaxr"] = [_prof_value(h[s]["window_profile"], *SECTION_WINDOW_MM, "max_radius") for s in SIDES]
    n["real_wvol"] = [h[s]["window"]["volume_ml"] for s in SIDES]
    n["real_wsec"] = [_prof_value(h[s]["window_profile"], *SECTION_WINDOW_MM, "mean_area") for s in SIDES]
    n["real_wrad"] = [_prof_value(h[s]["window_profile"], *SECTION_WINDOW_MM, "min_radius") for s in SIDES]
    n["real_narrow"] = [h[s]["window"]["narrowest_area_cm2"] for s in SIDES]
    for r in SCOPE_RADII_MM:
        n[f"real_fit{r:g}"] = [h[s]["window"][f"scope_r{r:g}_passable_fraction"] for s in SIDES]
        n[f"real_stop{r:g}"] = [h[s]["window"][f"scope_r{r:g}_stop_depth_mm"] for s in SIDES]
    return n


def _compare(real_vals, stats, unit: str, p: int = 2) -> str:
    """'a / b <unit> (L / R) against the phantom's m (lo–hi)', with where the real lies among the phantom sides."""
    lo, hi = stats[1], stats[2]
    where = ("above every phantom side" if min(real_vals) > hi else
             "below every phantom side" if max(real_vals) < lo else "within the phantom's spread")
    return (" / ".join(f"{v:.{p}f}" for v in real_vals) + f" {unit} against {stats[0]:.{p}f} ({lo:.{p}f}–{hi:.{p}f})"
            + f" — {where}")


def _real_stop(stops) -> str:
    return " and ".join(f"{'passes the 0–27 mm window' if v is None else f'stops at {v:.0f} mm'} on the {s}"
                        for s, v in zip(SIDES, stops))


def discussion(data, n, figures) -> str:
    """The discussion: its numbers and the comparisons they decide are filled in from the measurements."""
    N = len(data["seeds"]) * 2
    f2 = lambda t, p=2: f"{t[0]:.{p}f} ({t[1]:.{p}f}–{t[2]:.{p}f})"
    f1 = lambda t: f2(t, 1)
    f0 = lambda t: "-" if t[0] is None else f"{t[0]:.0f} ({t[1]:.0f}–{t[2]:.0f})"
    pct = lambda t: f"{t[0]:.0%} ({t[1]:.0%}–{t[2]:.0%})"
    real = data["real"]
    hts = figures["heights"]
    vd, dip = n["d_vd"][0], n["d_dip"][0]

    def rel(x, ref, what):
        d = x - ref
        return f"{abs(d):.0f} mm {'anterior' if d < 0 else 'posterior'} of {what}" if abs(d) >= 1 else f"at {what}"

    out = ["## Discussion", ""]
    out.append(
        f"**Against the references.** Decongested, the phantom has volume {f2(n['d_vol'])} mL per side "
        f"(5–12 mL: {n['d_vol_in']}/{N} inside), surface/volume {f2(n['d_sv'])} per mm (0.6–1.5), mean "
        f"cross-section 20–60 mm {f2(n['d_mean'])} cm² (0.8–2.2: {n['d_mean_in']}/{N}), volume 20–50 mm "
        f"{f2(n['d_vol2050'])} mL (≈3.7), wall {f1(n['d_wall'])} cm² (≈80–90, half the textbook figure), a valve "
        f"of {f2(n['d_valve'])} cm² (0.54 ± 0.13, Gomes 2008) that is the narrowest section in "
        f"{n['d_narrowest_yes']}/{N} sides, a dip at the inferior-turbinate head of {f2(n['d_dipa'])} cm² "
        f"(0.98 ± 0.31 by Gomes, 0.49 / 0.61 by PubMed 17607151), and slits: olfactory cleft {f1(n['d_cleft'])} mm "
        f"(2.3 ± 0.7), middle meatus {f1(n['d_mm'])} mm (1.69 / 2.83 / 4.74 mm anterior / middle / posterior), "
        f"inferior meatus {f1(n['d_im'])} mm ({n['d_inferior_meatus_width_mm_below']}/{N} below 1 mm). "
        f"The valve, at {f1(n['d_vd'])} mm, sits {rel(vd, 21.9, 'Trindade’s 21.9 ± 2.0 mm')}, the dip, at "
        f"{f1(n['d_dip'])} mm, {rel(dip, 40.1, 'his 40.1 ± 3.3 mm')} (a dip at 30.0 or 50.0 mm lies on the "
        f"search window's edge); their spacing is {f1(n['d_dip_minus_valve'])} mm (valve to turbinate head "
        f"17.1 / 19.3 mm, women / men). Nostril to choana is {f1(n['d_len'])} mm against ≈91 mm on the one mesh "
        f"it was measured on.")
    out.append("")
    out.append(
        "**Against the real airway** (table B, its anterior 27 mm measured the same way). 0–27 mm volume "
        f"{_compare(n['real_wvol'], n['d_wvol'], 'mL')}; mean section 10–25 mm "
        f"{_compare(n['real_wsec'], n['d_wsec'], 'cm²')}; narrowest section "
        f"{_compare(n['real_narrow'], n['d_wnarrow'], 'cm²')}; largest sphere at the tightest plane 10–25 mm "
        f"{_compare(n['real_wrad'], n['d_wrad'], 'mm')}; largest sphere anywhere 10–25 mm "
        f"{_compare(n['real_wmaxr'], n['d_wmaxr'], 'mm')} (L / R against the decongested phantom). "
        f"Within 15 mm of the midline the real passage's air spans {hts['real16']:.0f} mm in height at 16 mm "
        f"and {hts['real25']:.0f} mm at 25 mm, seed 0's {hts['d16']:.0f} and {hts['d25']:.0f} mm (coronal "
        "pictures): the real anterior passage is the taller slit"
        + (" for about the same width" if not (min(n["real_wrad"]) > n["d_wrad"][2] or max(n["real_wrad"]) < n["d_wrad"][1])
           else "")
        + ", and its vestibule a tall slit where the phantom's is a round chamber. Its narrowest section lies at "
        + " / ".join(f"{real['halves'][s]['window']['narrowest_depth_mm']:.0f}" for s in SIDES)
        + f" mm, the phantom's at {f1(n['d_vd'])} mm. One subject cannot say which is typical: the real "
        "narrowest sections lie inside the CBCT 95 % range (0.24–1.21 cm²), "
        + ("above" if min(n["real_narrow"]) > 0.54 + 0.13 else "near")
        + " the acoustic-rhinometry mean (0.54 ± 0.13 cm²). The scan is a dental CBCT, probably not "
        "decongested, so it compares with the resting phantom as much as with the decongested one.")
    out += ["", "**Where it does not match.**"]
    below = N - n["r_mean_in"]
    swelling = (
        f"- *Resting state.* The swelling (septum 0.6 mm, inferior turbinate 1.0 mm, middle turbinate 0.4 mm a "
        f"wall, fading to none over 8 mm in front of the inferior turbinate's bone; derived estimates, see "
        f"`layers.SOURCES`) is calibrated on acoustic rhinometry before and after a vasoconstrictor (Gomes 2008, "
        f"males): the valve section hardly changes (0.57 / 0.60 cm²), the section at the turbinate heads does "
        f"(1.00 / 1.55 cm²). At rest the phantom's valve is {f2(n['r_valve'])} cm² (inside 0.3–1.0 cm² in "
        f"{n['r_valve_in']}/{N} sides), its turbinate-head dip {f2(n['r_dip_area'])} cm², its volume "
        f"{f2(n['r_vol'])} mL (inside 5–12 mL in {n['r_vol_in']}/{N}; about 8 mL by CT), the mean section "
        f"20–60 mm {f2(n['r_mean'])} cm² ({N - n['r_below_mean_ref']}/{N} at or above 0.8 cm²), the middle meatus "
        f"{f1(n['r_mm'])} mm ({n['r_middle_meatus_width_mm_below']}/{N} below 1 mm) and the cleft "
        f"{f1(n['r_cleft'])} mm ({n['r_olfactory_cleft_width_mm_below']}/{N} below 1 mm). The narrowest section "
        f"at rest is the valve in {n['r_narrowest_yes']}/{N} sides (decongested in {n['d_narrowest_yes']}/{N}): "
        f"behind the turbinates' posterior dip the passage widens into the choana, the inferior turbinate's tail "
        f"tapering off the lateral wall (since 2026-12-17; before, the lateral wall's tissue filled what the tail "
        f"gave up, the passage narrowed to 0.8–1.1 cm² in its last 10 mm decongested and the valve was the "
        f"narrowest section at rest in 2/{N} sides).")
    if n["r_narrowest_yes"] < N:
        swelling += (f" Where it is not ({N - n['r_narrowest_yes']} sides), a long inferior turbinate whose "
                     f"swollen tail reaches the choana narrows the last millimetres before it: "
                     f"{f0(n['r_narrow_else_depth'])} mm in, {f2(n['r_narrow_else_area'])} cm², against "
                     f"{f2(n['r_valve_else'])} cm² at their valves.")
    if below > N / 2:
        swelling += (" The cross-section references are acoustic rhinometry of noses that were not decongested, "
                     "so the swelling looks too large where the turbinates lie (20–60 mm); the volume alone cannot "
                     "tell how it should be spread along the passage.")
    if n["r_im"][0] > n["d_im"][0]:
        swelling += (f" (The resting inferior meatus reads *wider*, {f1(n['r_im'])} mm: its narrow parts swell shut "
                     "and the median is over what stays open, so that figure is no width change.)")
    out.append(swelling)
    r10, r90 = n["seed0_radius_behind_valve"]
    out.append(
        "- *The straight floor passage.* Behind the valve the phantom's widest free path is one straight channel "
        "of nearly constant section, low and lateral in the common meatus (the round spot beside the slit at "
        "16–35 mm in the coronal pictures, the bright straight line in the sagittal projection); in seed 0 (left) "
        f"the largest sphere of the planes from the valve to the choana is {r10:.1f}–{r90:.1f} mm in radius "
        "(10th–90th percentile). That makes the scope fits nearly all or nothing (below). The real floor passage "
        "is a curved slit under the inferior turbinate that rises and falls (sagittal picture), with sections "
        "that change shape from plane to plane.")
    out.append(
        "- *No sinuses.* The phantom has no maxillary, ethmoid or sphenoid sinus and none of their openings (the "
        "ostiomeatal complex in the middle meatus, the sphenoethmoidal recess); the real airway's sections hold "
        "several cm² of sinus air from about 28 mm on (profile picture). For a rigid diagnostic scope this "
        "matters little (it does not enter a sinus); for looking into the middle meatus for the ostia, or for "
        "airflow, it matters.")
    out.append(
        "- *Surface.* The phantom's walls are smooth; the real mask is an automatic segmentation with a rough "
        "surface and small islands, so its surface/volume over 0–27 mm ("
        + " / ".join(f"{real['halves'][s]['window']['surface_to_volume_per_mm']:.2f}" for s in SIDES)
        + f" per mm, the phantom's {f2(n['d_wsv'])}) is no clean reference either.")
    out += ["", ("**What it means for a 4 mm, a 2.7 mm and a 1.9 mm scope.** The sphere fits say how far a scope "
                 "tip of that radius gets from the nostril without touching mucosa (mucosa gives; touching it is "
                 "part of every clinical examination, anatomy.md).")]
    for r, mm in ((2.0, "4"), (1.35, "2.7"), (0.95, "1.9")):
        g = f"{r:g}"
        line = (f"- *{mm} mm (r {g} mm):* it passes from nostril to choana in {n[f'd_full{g}']}/{N} decongested "
                f"and {n[f'r_full{g}']}/{N} resting phantom sides")
        stops = [(tag, n[f"{tag}_stop{g}"]) for tag in ("d", "r") if n[f"{tag}_stop{g}"][0] is not None]
        if stops:
            line += "; where it stops, it stops at " + ", ".join(
                f"{f0(t)} mm ({'decongested' if tag == 'd' else 'resting'})" for tag, t in stops)
        line += f" (it reaches {pct(n[f'd_fit{g}'])} of the decongested passage's depths). In the real airway it "
        line += _real_stop(n[f"real_stop{g}"]) + "."
        out.append(line)
    verdict = []
    for r, mm in ((2.0, "4"), (1.35, "2.7"), (0.95, "1.9")):
        g = f"{r:g}"
        verdict.append(f"{mm} mm: {n[f'd_full{g}']}/{N} decongested, {n[f'r_full{g}']}/{N} resting, "
                       f"real {sum(1 for v in n[f'real_stop{g}'] if v is None)}/2 halves through 27 mm")
    out.append("")
    full = {g: (n[f"d_full{g}"], n[f"r_full{g}"], sum(1 for v in n[f"real_stop{g}"] if v is None))
            for g in ("2", "1.35", "0.95")}

    def real_word(k):
        return {2: "passes the real anterior passages", 1: "is at the limit of the real anterior passage "
                "(one half passes)", 0: "is stopped in both real halves"}[k]

    parts = []
    for g, mm in (("2", "4"), ("1.35", "2.7"), ("0.95", "1.9")):
        d_ok, r_ok, k = full[g]
        clear = ("passes every decongested side" if d_ok == N else "passes no decongested side" if d_ok == 0
                 else f"passes {d_ok}/{N} decongested sides")
        parts.append(f"a {mm} mm scope {clear} ({r_ok}/{N} resting) and {real_word(k)}")
    out.append(
        "In short: " + "; ".join(parts) + ". A scope passes the phantom clear of the mucosa when its tip fits the "
        f"tightest plane of the valve region (valve {f2(n['d_valve'])} cm², tightest-plane sphere {f2(n['d_wrad'])} "
        "mm, decongested)"
        + ("; the 4 mm scope must displace mucosa at the valve, as it must in the real nose here" if full["2"][0] == 0
           and full["2"][2] == 0 else "")
        + ". The resting phantom shows why the decongestant is given.")
    out.append("")
    out.append(
        "Caveats: one real airway only, an automatic segmentation not reviewed by hand, of a patient whose "
        "decongestion state is unknown; measured 0–27 mm only, split at one sagittal plane (the septum is not "
        "labelled; a deviation would move air between the halves). The mask method closes the front of the airway "
        "(no outside air), so a sphere must fit within 1 mm behind the nostril point to enter: "
        f"{n['d_wentry0']}/{N} decongested phantom sides get a 0 % 4 mm fit in table B for that reason alone "
        "(table A, with outside air, is the phantom's own figure). The phantom figures are of its 0.5 mm label "
        "volume; a 1 mm change in a slit is two voxels.")
    return "\n".join(out)


def write_doc(data, table_a, table_b, table_in, figures, elapsed_s: float) -> Path:
    real = data["real"]
    seeds = data["seeds"]
    n = summary_numbers(data)
    N = len(seeds) * 2
    ro = real["opening_mm"]
    refs = "\n".join(f"{i + 1}. `{k}`: {r.low:g}–{r.high:g}. {r.source}." for i, (k, r) in enumerate(REFERENCE_RANGES.items()))
    sections = " / ".join(str(d) for d in CORONAL_DEPTHS_MM)
    text = f"""# Airway anatomy: the phantom against the adult references and a real airway

Made by `docs/make_anatomy.py` ({datetime.date.today().isoformat()}, commit `{_git_commit()}` plus the working
tree, {platform.processor() or platform.machine()}; measuring took {data.get('measure_s', elapsed_s) / 60:.1f} min;
sources measured: {data.get('sources', 'not recorded')}).
Rerun it after the phantom or `endonav.anatomy.lumen` changes: the tables and the numbers in the text are
filled in by it, the wording of the discussion is not. Every figure is measured by
`endonav.anatomy.lumen` on label volumes (definitions in its module docstring; `endonav measure --head H`
prints them for one head). The phantom is `generate_phantom(seed)` for seeds {seeds[0]}–{seeds[-1]}: decongested
(congestion 0, as after the topical decongestant given before endoscopy) and resting (congestion 1, turbinate and
septal mucosa swollen by the derived amounts of `endonav.anatomy.layers.SOURCES`). Statistics are over the
{N} sides (2 per head): mean (min–max).

The real airway is `upper_airway_cbct.nii.gz` (one adult; nnU-Net segmentation of a CBCT, 0.5 mm; see
`/work/shared/data/real/README.md`): ONE label holding both nasal passages, the maxillary and ethmoid sinuses, the
naso- and oropharynx ({real['total_ml']:.0f} mL). Its nostril point is `lumen.anterior_opening_mm` of the mask
(the centroid of the coronal section 3 mm behind its anterior tip: x = {ro[0]:.1f}, y = {ro[1]:.1f},
z = {ro[2]:.1f} mm, RAS). What it allows to measure is its anterior passages, **0–{WINDOW_MM:g} mm behind the
nostril point**, before the sinus openings (`measure_airway_mask(..., depth_max_mm={WINDOW_MM:g},
midline_x_mm={real['midline_x_mm']:.1f})`), split into halves at the sagittal plane with the least air (the
septum, x = {real['midline_x_mm']:.1f} mm). From about 28 mm on its coronal sections hold sinus air beside
the passages (profile and coronal pictures), and the air connected to the nostril reaches more than 20 mm
lateral of the midline (the maxillary sinus) at {real['sinus_depth_mm'] or float('nan'):.0f} mm; there is no choana label and no
septum or turbinate label. So these are **not measurable** on it: the nostril-to-choana volume, wall area and
surface/volume, the 20–60 mm mean cross-section (only 20–27 mm), the turbinate-head dip, whether the valve is
the narrowest section of the whole passage, the olfactory cleft and meatus widths (they need the septum and
turbinate labels), and any scope fit beyond 27 mm.

For a like-for-like comparison the phantom is also measured *as the real airway is*: each side's passage
labels as one unlabelled mask, the nostril point from the anterior tip of all its air (outside air left out),
the same 0–27 mm window, the same `measure_airway_mask` (table B). Note one difference of method against
table A: a mask has no outside air, so its front end is a wall and a sphere must fit within 1 mm behind the
nostril point to enter; the labelled phantom (table A) has outside air in front of its nostrils.

## A. Whole passage, nostril to choana (labelled phantom; what the real airway allows)

{chr(10).join(table_a)}

Sides inside each reference range (of {N}; a figure a side lacks counts as missing):

{chr(10).join(table_in)}

## B. Anterior passage 0–27 mm, measured alike on the phantom and the real airway

{chr(10).join(table_b)}

"mean cross-section" and "largest inscribed sphere" are over the coronal planes {SECTION_WINDOW_MM[0]:g}–{SECTION_WINDOW_MM[1]:g}
mm at 1 mm steps; "largest sphere at the tightest plane" is the smallest, over those planes, of the largest
sphere centred in the plane (a necessary condition for a scope tip to pass); "stops at" is the first depth the
sphere cannot reach from the nostril. The anatomy.md figures for the real airway (2.4–2.8 cm² both sides,
sphere radius 2.1–2.3 mm) were measured by another method and are given for orientation only.

References (`endonav.anatomy.lumen.REFERENCE_RANGES`, from `/work/shared/reference/anatomy.md`, "Airway lumen"):

{refs}

## Pictures

![coronal sections]({figures['coronal'].name})

Coronal sections of seed 0 (decongested and resting) and of the real airway at {sections} mm behind the nostril
point, on one mm scale (x from the midline: the septum's mean x for the phantom, the least-air plane for the
real airway; z from the nostril point). Air white on black; the yellow number is the air in the section, both
sides together.

![sagittal sections]({figures['sagittal'].name})

A sagittal plane through each left passage (the median x of its air 10–60 mm behind the nostril; for the real
airway within 15 mm of the midline, so it cuts the passage and not the maxillary sinus). The red lines are the
coronal sections above.

![cross-section profiles]({figures['profile'].name})

Air per coronal section and side, depth behind the nostril. Beyond 27 mm the real airway's curve is its whole
mask halved, sinuses included: not a passage figure, shown to say why it stops there.

{discussion(data, n, figures)}
"""
    path = DOCS / "anatomy.md"
    path.write_text(text)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="phantom seeds 0..N-1 (default 20)")
    ap.add_argument("--cache", type=Path, default=None, help="JSON file to keep/reuse the measurements in")
    args = ap.parse_args(argv)
    seeds = list(range(args.seeds))
    if not REAL_PATH.exists():
        print(f"error: the real airway {REAL_PATH} is missing (set ENDONAV_REAL_AIRWAY)", file=sys.stderr)
        return 1
    log(f"measuring phantom seeds 0-{seeds[-1]} x congestion {CONGESTIONS} and the real airway")
    data = measure_all(seeds, args.cache)
    table_a, table_b = build_table(data)
    log("pictures: phantom seed 0 (decongested, resting) and the real airway")
    heads = {c: generate_phantom(0, congestion=c) for c in CONGESTIONS}
    mask, affine = load_real()
    figures = make_figures(data, heads, mask, affine)
    path = write_doc(data, table_a, table_b, in_range_table(data), figures, time.time() - T0)
    log(f"wrote {path}")
    print("\n".join(["", *table_a, "", *table_b]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
