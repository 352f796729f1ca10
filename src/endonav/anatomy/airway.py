"""Derive the structures of a single airway label: passages, nostrils, sinuses, meatus.

Most segmentations a user has are one label: the air of the upper airway (an
airway network's output, a Hounsfield threshold of a CT, a Slicer segment).
:func:`airway_anatomy` turns such a mask into a full
:class:`~endonav.anatomy.model.Anatomy` by geometry alone, in the patient's
RAS frame (the affine's axes; a volume stored L, P, S is read through its
affine):

1. **Clean-up.** The largest face-connected piece is the airway; islands are
   dropped (reported).
2. **Nostrils.** The anterior end of the airway must split into two openings
   either side of the columella: the air of the front 10 mm counted per x has
   two peaks and a dip (the midline) between them, even where a coarse label
   runs across the columella. The opening of each side (step 6 gives the
   vestibule) lies on one face plane whose normal is the mean of the
   vestibules' forward-facing surfaces, where both vestibules' sections first
   reach half their widest: a label closed at the skin tapers to a point in
   front of that. An airway label shows no face, so the face is *assumed* to
   be that plane, with outside air (``exterior``) in front of it.
3. **Septum.** Along every left–right row of voxels (fixed y, z) the septum is
   the run of tissue between the two passages nearest the midline. The gap
   centres give the septal surface ``x_s(y, z)``, median-filtered and
   smoothed; rows without a gap (a perforation, the roof) take it from their
   neighbours, so a deviated septum keeps its shape and a perforation is bridged.
   The septum ends (choanae) where fewer than 30 % of the rows still have a gap.
4. **Sinuses.** A morphological opening with a 3 mm ball keeps the chambers
   (sinuses, pharynx, vestibules) and drops the slit-like passages. A chamber
   that is neither the pharynx nor a vestibule, and whose removal leaves the
   nostril of its side connected to the pharynx (it is off the route), is a
   sinus joined by a narrow opening; air cut off from the passages by it is
   added to it. Sinuses are labelled (maxillary, ethmoid, frontal, sphenoid by
   position) and are not navigable (:attr:`~endonav.anatomy.ontology.StructureInfo.navigable`).
5. **Nasopharynx.** The shared air behind the septum, above the plane
   :data:`OROPHARYNX_BELOW_PALATE_MM` below the nasal floor at the choanae
   (the hard palate's level); the air below that plane is the oropharynx
   (not navigable).
6. **Vestibule, choana.** The vestibule is a side's air in front of its
   internal nasal valve (the narrowest coronal section 6–25 mm behind the
   nostril); the choana the last :data:`CHOANA_DEPTH_MM` in front of the septum's end.
7. **Turbinates and meatus.** In a row, tissue with the passage next to the
   septum on its medial side and air on its lateral side is a turbinate
   bulging into the passage; the lower body per side is the inferior, the
   upper the middle turbinate. The meatus is the side's air lateral to the
   turbinate's medial edge (below the inferior turbinate's axis; between the
   inferior turbinate's top and the middle turbinate's top).

The derived head's grid is the input's voxels along RAS x, y, z, cropped to the
airway with :data:`OUTPUT_MARGIN_MM` of tissue round it and :data:`FACE_AIR_MM`
of outside air in front of the nostrils.

Each derived structure carries a confidence in [0, 1] and how it was found
(``anatomy.source["derived"]``); what could not be derived is a warning
(``anatomy.source["warnings"]``, printed as ``warning: ...`` by the CLI).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from endonav.anatomy.labelmaps import missing_structures
from endonav.anatomy.model import Anatomy, LabelEntry
from endonav.anatomy.ontology import SIDES
from endonav.errors import EndoNavError

FRONT_SLAB_MM = 10.0
"""Depth of the airway's front looked at for the two nostrils."""

OPENING_RADIUS_MM = 3.0
"""Ball radius of the opening that keeps chambers (sinuses, pharynx) and drops the slit-like passages."""

MIN_SINUS_ML = 0.15
"""Smallest chamber reported as a sinus (smaller ones stay part of the passage)."""

PASSAGE_CORRIDOR_MM = (8.0, 25.0)
"""Never sinus: air within this distance lateral of the septal surface and this height above the nasal floor
(the floor and common meatus, the way a rigid scope takes to the choana; the maxillary sinus's medial wall
lies further out)."""

CHOANA_DEPTH_MM = 4.0
"""Depth of the choana: the last millimetres of a side's passage in front of the septum's end."""

PALATE_LENGTH_MM = 20.0
"""How far in front of the choanae air below the palate's level is still pharynx (the soft palate's length
is ~30 mm; the airway's pharynx column lies within it)."""

CHOANA_HEIGHT_MM = 20.0
"""Rows this high above the nasal floor decide where the septum ends (an adult choana is ~25 mm high)."""

OROPHARYNX_BELOW_PALATE_MM = 5.0
"""The nasopharynx ends this far below the nasal floor (the hard palate's level); the air below is oropharynx."""

SEPTUM_MAX_GAP_MM = 14.0
"""Widest tissue run taken as septum (the swell body can be ~11 mm thick)."""

SEPTUM_END_FRACTION = 0.3
"""The septum has ended where fewer than this fraction of the rows spanning the midline still cross it."""

VALVE_WINDOW_MM = (6.0, 25.0)
"""Where behind the nostril the internal nasal valve (narrowest section) is looked for."""

OUTPUT_MARGIN_MM = 10.0
"""Tissue kept round the airway in the derived head's grid."""

FACE_AIR_MM = 25.0
"""Outside air in front of the nostrils in the derived head's grid (the entry starts up to 10 mm out)."""

SMALL_PIECE_SHARE = 0.3
"""A piece of bulging tissue smaller than this share of the largest, grouped by height with a turbinate
whose depth range does not cover it, moves to one whose range does (:func:`_regroup_small_pieces`)."""

NOSTRIL_AREA_FRACTION = 0.5
"""The nostril opening is where the vestibule's section first reaches this fraction of its widest:
a label closed at the skin tapers in front of it (the rim and skin), which becomes outside air."""

PLAUSIBLE_EXTENT_MM = (20.0, 400.0)
"""Largest extent of an upper airway label: an adult's nostrils to nasopharynx are 80-110 mm; a label in
cm (m) gives a tenth (a thousandth) of that, a cropped nose still spans over 20 mm."""

# Label ids of a derived head (air first, then tissue).
AIRWAY_TABLE: tuple[LabelEntry, ...] = (
    LabelEntry(1, "nasal_cavity", "left", "air"),
    LabelEntry(2, "nasal_cavity", "right", "air"),
    LabelEntry(3, "nostril", "left", "air"),
    LabelEntry(4, "nostril", "right", "air"),
    LabelEntry(5, "choana", "left", "air"),
    LabelEntry(6, "choana", "right", "air"),
    LabelEntry(7, "inferior_meatus", "left", "air"),
    LabelEntry(8, "inferior_meatus", "right", "air"),
    LabelEntry(9, "middle_meatus", "left", "air"),
    LabelEntry(10, "middle_meatus", "right", "air"),
    LabelEntry(11, "nasopharynx", None, "air"),
    LabelEntry(12, "oropharynx", None, "air"),
    LabelEntry(13, "maxillary_sinus", "left", "air"),
    LabelEntry(14, "maxillary_sinus", "right", "air"),
    LabelEntry(15, "ethmoid_sinus", "left", "air"),
    LabelEntry(16, "ethmoid_sinus", "right", "air"),
    LabelEntry(17, "frontal_sinus", "left", "air"),
    LabelEntry(18, "frontal_sinus", "right", "air"),
    LabelEntry(19, "sphenoid_sinus", None, "air"),
    LabelEntry(25, "exterior", "left", "air"),
    LabelEntry(26, "exterior", "right", "air"),
    LabelEntry(20, "septum", None, "tissue"),
    LabelEntry(21, "inferior_turbinate", "left", "tissue"),
    LabelEntry(22, "inferior_turbinate", "right", "tissue"),
    LabelEntry(23, "middle_turbinate", "left", "tissue"),
    LabelEntry(24, "middle_turbinate", "right", "tissue"),
)
_ID = {e.key: e.id for e in AIRWAY_TABLE}
_SIGN = {"left": -1.0, "right": 1.0}


# ------------------------------------------------------------------------------------------- frames
class _RasGrid:
    """A view of a volume with its axes along RAS x, y, z (increasing), cropped to a box.

    Parameters
    ----------
    affine : ndarray, shape (4, 4)
        Voxel → RAS mm of the original volume.
    shape : tuple of int
        Shape (I, J, K) of the original volume.
    """

    def __init__(self, affine: np.ndarray, shape):
        M = np.asarray(affine, dtype=float)[:3, :3]
        self.M = M
        # the world axis each voxel axis runs along (its largest component) and its sign
        world_of_axis = np.argmax(np.abs(M), axis=0)
        if sorted(world_of_axis) != [0, 1, 2]:
            raise EndoNavError("the volume's voxel axes are not along distinct patient axes (degenerate affine)")
        self.perm = tuple(int(np.flatnonzero(world_of_axis == w)[0]) for w in range(3))  # voxel axis of x, y, z
        self.flip = tuple(bool(M[w, a] < 0) for w, a in enumerate(self.perm))
        cols = M / np.linalg.norm(M, axis=0)
        self.obliquity_deg = float(np.degrees(np.arccos(np.clip(np.abs(cols).max(axis=0).min(), -1, 1))))
        self.shape = tuple(int(s) for s in shape)
        self.spacing = np.linalg.norm(M, axis=0)[list(self.perm)]
        # origin of the RAS view: the original voxel at the view's index 0 along every axis
        first = np.zeros(3)
        for w, a in enumerate(self.perm):
            first[a] = self.shape[a] - 1 if self.flip[w] else 0
        self.origin = np.asarray(affine, dtype=float)[:3, :3] @ first + np.asarray(affine, dtype=float)[:3, 3]

    def affine_of(self, lo) -> np.ndarray:
        """Voxel → RAS mm of the RAS view's voxels from index ``lo`` on (exact, also for tilted volumes)."""
        out = np.eye(4)
        for w, a in enumerate(self.perm):
            out[:3, w] = self.M[:, a] * (-1.0 if self.flip[w] else 1.0)
        out[:3, 3] = self.origin + out[:3, :3] @ np.asarray(lo, dtype=float)
        return out

    def to_ras(self, a: np.ndarray) -> np.ndarray:
        v = np.transpose(a, self.perm)
        for w in range(3):
            if self.flip[w]:
                v = np.flip(v, axis=w)
        return v

    def from_ras(self, v: np.ndarray) -> np.ndarray:
        for w in range(3):
            if self.flip[w]:
                v = np.flip(v, axis=w)
        return np.ascontiguousarray(np.transpose(v, np.argsort(self.perm)))

    def coords(self, n: tuple[int, int, int], lo=(0, 0, 0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World x, y, z (mm) of the view's voxel centres along each axis (axis-aligned approximation)."""
        return tuple(self.origin[w] + self.spacing[w] * (np.arange(n[w]) + lo[w]) for w in range(3))


# ------------------------------------------------------------------------------------------- helpers
def _ball(radius_mm: float, spacing) -> np.ndarray:
    r = [max(1, int(math.floor(radius_mm / s))) for s in spacing]
    g = np.ogrid[tuple(slice(-k, k + 1) for k in r)]
    return sum((gi * s / radius_mm) ** 2 for gi, s in zip(g, spacing)) <= 1.0


def _largest_component(mask: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Largest face-connected component, the number of other pieces and their voxels."""
    comp, n = ndimage.label(mask)
    if n <= 1:
        return mask, 0, 0
    sizes = np.bincount(comp.ravel())
    sizes[0] = 0
    k = int(np.argmax(sizes))
    return comp == k, n - 1, int(sizes.sum() - sizes[k])


def _fill_nearest(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``values`` with every invalid cell taken from its nearest valid cell (N-d)."""
    if valid.all() or not valid.any():
        return values.copy()
    idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
    return values[tuple(idx)]


def _smooth_surface(values: np.ndarray, valid: np.ndarray, median_vox: int, sigma_vox: float) -> np.ndarray:
    """A smooth 2-D field through the valid cells: nearest fill, median (outliers), Gaussian (noise)."""
    f = _fill_nearest(values, valid)
    f = ndimage.median_filter(f, size=max(1, median_vox), mode="nearest")
    return ndimage.gaussian_filter(f, sigma=sigma_vox, mode="nearest")


# ------------------------------------------------------------------------------------------- steps
def _front_lobes(air: np.ndarray, y: np.ndarray, x: np.ndarray, spacing) -> tuple[np.ndarray, np.ndarray, float]:
    """The two nostril lobes of the front slab (bool arrays, shape of ``air``) and the midline x between them.

    The air of the front :data:`FRONT_SLAB_MM`, counted per x, has two peaks (the vestibules) and a
    dip between them (the columella, even where a coarse label runs across it); the midline is the dip.

    Raises
    ------
    EndoNavError
        When the front of the airway is not two openings either side of a midline.
    """
    j_front = int(np.flatnonzero(air.any(axis=(0, 2))).max())
    n_slab = max(2, int(round(FRONT_SLAB_MM / spacing[1])))
    j0 = max(0, j_front - n_slab + 1)
    slab = np.zeros_like(air)
    slab[:, j0:j_front + 1] = air[:, j0:j_front + 1]
    prof = ndimage.gaussian_filter1d(slab.sum(axis=(1, 2)).astype(float), sigma=max(1.0, 0.75 / spacing[0]))
    fail = (f"the airway nowhere reaches the front of the head: its front end (y = {y[j_front]:.0f} mm) "
            "is not two nostrils either side of the septum")
    occupied = np.flatnonzero(prof > 0.02 * prof.max())
    i_lo, i_hi = int(occupied.min()), int(occupied.max())
    best = None
    for i in range(i_lo + 1, i_hi):  # the deepest dip with a peak on either side
        pl, pr = prof[i_lo:i].max(), prof[i + 1:i_hi + 1].max()
        depth = prof[i] / min(pl, pr)
        if best is None or depth < best[0]:
            best = (depth, i, int(i_lo + np.argmax(prof[i_lo:i])), int(i + 1 + np.argmax(prof[i + 1:i_hi + 1])))
    if best is None or best[0] > 0.6:
        raise EndoNavError(fail + " (one opening only; is the label cut behind the nose?)")
    _, i_mid, i_pl, i_pr = best
    if x[i_pr] - x[i_pl] < 6.0:
        raise EndoNavError(fail + f" (its two openings are only {x[i_pr] - x[i_pl]:.1f} mm apart)")
    X = np.arange(air.shape[0])[:, None, None]
    left, right = slab & (X < i_mid), slab & (X > i_mid)
    return left, right, float(x[i_mid])


def _septal_gaps(air: np.ndarray, x: np.ndarray, x_ref: np.ndarray, max_dev_mm: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per (y, z) row the tissue run between air on both sides nearest ``x_ref``.

    Parameters
    ----------
    air : ndarray of bool, shape (X, Y, Z)
    x : ndarray, shape (X,)
    x_ref : ndarray, shape (Y, Z)
        Where the septum is expected per row.
    max_dev_mm : float
        Runs whose centre is farther than this from ``x_ref`` are not taken.

    Returns
    -------
    centre, width : ndarray, shape (Y, Z)
        Gap centre x and width (mm), NaN where no gap was taken.
    i_lo, i_hi : ndarray of int, shape (Y, Z)
        First and last voxel index of the taken run (−1 where none).
    """
    nx, ny, nz = air.shape
    left_air = np.maximum.accumulate(air, axis=0)
    right_air = np.maximum.accumulate(air[::-1], axis=0)[::-1]
    gap = ~air & left_air & right_air
    line = np.zeros((3, 3, 3), bool)
    line[:, 1, 1] = True
    runs, n = ndimage.label(gap, structure=line)
    centre = np.full((ny, nz), np.nan)
    width = np.full((ny, nz), np.nan)
    i_lo = np.full((ny, nz), -1)
    i_hi = np.full((ny, nz), -1)
    if n == 0:
        return centre, width, i_lo, i_hi
    ii, jj, kk = np.nonzero(runs)
    rid = runs[ii, jj, kk]
    lo = np.full(n + 1, nx, dtype=np.int64)
    hi = np.full(n + 1, -1, dtype=np.int64)
    np.minimum.at(lo, rid, ii)
    np.maximum.at(hi, rid, ii)
    rj = np.zeros(n + 1, dtype=np.int64)
    rk = np.zeros(n + 1, dtype=np.int64)
    rj[rid] = jj
    rk[rid] = kk
    ids = np.arange(1, n + 1)
    lo, hi, rj, rk = lo[1:], hi[1:], rj[1:], rk[1:]
    dx = float(x[1] - x[0]) if nx > 1 else 1.0
    c = 0.5 * (x[lo] + x[hi])
    w = (hi - lo + 1) * dx
    dev = np.abs(c - x_ref[rj, rk])
    ok = (w <= SEPTUM_MAX_GAP_MM) & (dev <= max_dev_mm)
    ids, lo, hi, rj, rk, c, w, dev = (v[ok] for v in (ids, lo, hi, rj, rk, c, w, dev))
    order = np.lexsort((dev, rk, rj))  # per row, the nearest run first
    row = rj[order] * nz + rk[order]
    first = np.ones(len(order), bool)
    first[1:] = row[1:] != row[:-1]
    sel = order[first]
    centre[rj[sel], rk[sel]] = c[sel]
    width[rj[sel], rk[sel]] = w[sel]
    i_lo[rj[sel], rk[sel]] = lo[sel]
    i_hi[rj[sel], rk[sel]] = hi[sel]
    return centre, width, i_lo, i_hi


def _septal_surface(air: np.ndarray, x: np.ndarray, x_mid: float, spacing):
    """Septal surface ``x_s(y, z)`` (Y, Z), its directly seen rows and the taken gap runs."""
    ny, nz = air.shape[1:]
    med = max(3, int(round(6.0 / spacing[1])))
    c1, _, _, _ = _septal_gaps(air, x, np.full((ny, nz), x_mid), max_dev_mm=10.0)
    s1 = _smooth_surface(np.nan_to_num(c1, nan=x_mid), np.isfinite(c1), 2 * med + 1, med)
    c2, _, lo2, hi2 = _septal_gaps(air, x, s1, max_dev_mm=2.5)
    valid = np.isfinite(c2)
    s2 = _smooth_surface(np.nan_to_num(c2, nan=x_mid), valid, med, 0.5 * med)
    s2[valid] = c2[valid]  # where the gap is seen, the surface runs through its centre exactly
    return s2, valid, lo2, hi2


def _septum_end(air: np.ndarray, x: np.ndarray, xs: np.ndarray, valid: np.ndarray, y: np.ndarray,
                z: np.ndarray, z_floor: float, j_front: int, spacing) -> tuple[int, np.ndarray]:
    """Index of the last coronal slice (going back) that still has a septum, and the per-slice fraction.

    Only the rows of the choanal height (:data:`CHOANA_HEIGHT_MM` above the nasal floor) count: above
    them the sphenoid sinus has a septum of its own, below them the pharynx goes down behind the palate.
    """
    band = 10.0
    X = x[:, None, None]
    near = np.abs(X - xs[None]) <= band
    left = (air & near & (X < xs[None])).any(axis=0)
    right = (air & near & (X > xs[None])).any(axis=0)
    span = left & right  # (Y, Z): rows with air on both sides of the septal surface
    span &= ((z >= z_floor) & (z <= z_floor + CHOANA_HEIGHT_MM))[None, :]
    n_span = span.sum(axis=1)
    n_gap = (valid & span).sum(axis=1)
    frac = np.where(n_span > 0, n_gap / np.maximum(n_span, 1), np.nan)
    run = max(2, int(round(3.0 / spacing[1])))
    start = j_front - max(1, int(round(15.0 / spacing[1])))
    j_end = 0
    low = np.where(np.isfinite(frac), frac < SEPTUM_END_FRACTION, True)
    for j in range(start, run - 2, -1):
        if low[max(0, j - run + 1): j + 1].all():
            j_end = j + 1
            break
    return j_end, frac


def _opening_chambers(air: np.ndarray, spacing) -> tuple[np.ndarray, int]:
    """Components of the airway's opening with a :data:`OPENING_RADIUS_MM` ball (chambers), labelled."""
    import edt

    d = edt.edt(np.ascontiguousarray(air), anisotropy=tuple(float(s) for s in spacing), black_border=True,
                parallel=1)
    core = d >= OPENING_RADIUS_MM
    if not core.any():
        return np.zeros(air.shape, np.int32), 0
    d_core = edt.edt(np.ascontiguousarray(~core), anisotropy=tuple(float(s) for s in spacing), parallel=1)
    opened = (d_core <= OPENING_RADIUS_MM) & air
    comp, n = ndimage.label(opened)
    return comp, n


def _connected(mask: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether ``a`` and ``b`` (bool masks) touch one face-connected component of ``mask``."""
    comp, _ = ndimage.label(mask)
    ia = np.unique(comp[a & mask])
    ib = np.unique(comp[b & mask])
    return bool(np.intersect1d(ia[ia > 0], ib[ib > 0]).size)


# ------------------------------------------------------------------------------------------- main
def airway_anatomy(airway: np.ndarray, affine: np.ndarray, *, hard: np.ndarray | None = None,
                   source: dict | None = None, progress=None) -> Anatomy:
    """A full anatomy derived from one airway mask (see the module docstring for the steps).

    Parameters
    ----------
    airway : ndarray of bool, shape (I, J, K)
        The air of the upper airway (nostrils to pharynx, sinuses included or not).
    affine : ndarray, shape (4, 4)
        Voxel index → RAS mm.
    hard : ndarray of bool, shape (I, J, K), optional
        Bone (e.g. from a CT) on the same grid: the hard layer of :attr:`Anatomy.layers`
        (tissue voxels in it are layer 2; other tissue the default derivation calls hard becomes
        layer 3, other tissue, which the safety model treats alike).
    source : dict, optional
        Provenance, recorded in ``anatomy.source`` with ``derived`` (per structure key:
        ``confidence`` in [0, 1] and ``method``), ``warnings`` and ``missing``.
    progress : callable, optional
        ``progress(message)`` before each slow step.

    Returns
    -------
    Anatomy
        Labels of :data:`AIRWAY_TABLE` that could be derived, meshes, both nostrils. Its grid is the
        input's voxels reordered along RAS x, y, z and cropped to the airway with
        :data:`OUTPUT_MARGIN_MM` of tissue round it, down to that far below the oropharynx cut (so a
        whole-head CT becomes a head of a few million voxels); ``source["grid"]`` says where it lies.

    Raises
    ------
    EndoNavError
        Empty mask, wrong shapes, a size that says the units are not mm, an airway whose
        front is not two nostrils, or no septum between them.
    """
    from endonav.anatomy.meshing import label_meshes

    say = progress or (lambda msg: None)
    source = dict(source or {})
    what = source.get("path", "the airway")
    airway = np.asarray(airway)
    if airway.ndim != 3:
        raise EndoNavError(f"{what} is not a 3-D airway mask: shape {airway.shape}")
    airway = airway.astype(bool)
    affine = np.asarray(affine, dtype=float).reshape(4, 4)
    if not np.all(np.isfinite(affine)) or np.linalg.matrix_rank(affine[:3, :3]) < 3:
        raise EndoNavError(f"{what} has a degenerate voxel-to-world matrix (zero or non-finite voxel size)")
    if hard is not None:
        hard = np.asarray(hard).astype(bool)
        if hard.shape != airway.shape:
            raise EndoNavError(f"the hard (bone) mask has shape {hard.shape}; expected the airway's {airway.shape}")
    if not airway.any():
        raise EndoNavError(f"{what} is empty: it has no airway (non-zero) voxels")
    warnings: list[str] = list(source.pop("warnings", []) or [])
    derived: dict[str, dict] = {}

    grid = _RasGrid(affine, airway.shape)
    if grid.obliquity_deg > 1.0:
        warnings.append(f"the volume is tilted {grid.obliquity_deg:.0f}° from the patient axes; the derivation "
                        "works along its nearest axes")
    A_full = grid.to_ras(airway)
    # crop to the airway (with a margin) for speed
    nz_idx = [np.flatnonzero(A_full.any(axis=tuple(a for a in range(3) if a != w))) for w in range(3)]
    m = 3
    lo = [max(0, int(v.min()) - m) for v in nz_idx]
    hi = [min(A_full.shape[w], int(v.max()) + m + 1) for w, v in enumerate(nz_idx)]
    box = tuple(slice(lo[w], hi[w]) for w in range(3))
    A = np.ascontiguousarray(A_full[box])
    sp = grid.spacing
    x, y, z = grid.coords(A.shape, lo)
    extent = np.array([x[-1] - x[0], y[-1] - y[0], z[-1] - z[0]]) - 2 * m * sp
    _check_units(float(extent.max()), sp)

    A, n_islands, n_island_vox = _largest_component(A)
    voxel_ml = float(np.prod(sp)) / 1000.0
    if n_islands:
        warnings.append(f"dropped {n_islands} air islands not joined to the airway ({n_island_vox * voxel_ml:.2f} mL)")

    say("finding the nostrils")
    lobe_l, lobe_r, x_mid = _front_lobes(A, y, x, sp)
    j_front = int(np.flatnonzero(A.any(axis=(0, 2))).max())

    say("finding the septum")
    xs, seen, g_lo, g_hi = _septal_surface(A, x, x_mid, sp)
    # the nasal floor (hard palate): the lowest passage air 15-45 mm behind the front, near the midline
    Y = y[None, :, None]
    X = x[:, None, None]
    Z = z[None, None, :]
    floor_zone = A & (Y <= y[j_front] - 15.0) & (Y >= y[j_front] - 45.0) & (np.abs(X - x_mid) <= 12.0)
    if not floor_zone.any():
        raise EndoNavError(f"no nasal passages found behind the nostrils of {what}: the airway ends within 15 mm")
    z_floor = float(np.percentile(np.broadcast_to(Z, A.shape)[floor_zone], 2))
    j_end, frac = _septum_end(A, x, xs, seen, y, z, z_floor, j_front, sp)
    y_end = float(y[j_end]) - 0.5 * sp[1]  # the septum's posterior edge (a coronal plane)
    nasal_len = float(y[j_front] - y_end)
    if nasal_len < 20.0:
        raise EndoNavError(
            f"no septum found between the two nostrils of {what}: the passages are one space "
            f"{nasal_len:.0f} mm behind the front (expected nasal passages 50-120 mm long)"
        )
    z_cut = z_floor - OROPHARYNX_BELOW_PALATE_MM
    # the nasal passages: in front of the septum's end and, near the choanae, above the palate (the pharynx
    # goes down behind the soft palate there; further forward a low vestibule or sinus floor is kept)
    nasal_zone = np.broadcast_to((Y >= y_end) & ((Z >= z_cut) | (Y >= y_end + PALATE_LENGTH_MM)), A.shape)
    side_of = np.where(X < xs[None], 0, 1)  # 0 left, 1 right of the septal surface
    # what the septum's surface says about the anatomy
    span_frac = frac[np.arange(len(y)) >= j_end]  # the slices that have a septum
    seen_frac = float(np.nanmean(span_frac)) if np.isfinite(span_frac).any() else 0.0
    _septum_reports(xs, seen, A, x, y, z, j_end, j_front, sp, warnings, derived, seen_frac)

    say("finding the sinuses")
    labels = np.zeros(A.shape, np.int16)
    comp, n_ch = _opening_chambers(A, sp)
    pharynx_box = (Y < y_end) & (Y >= y_end - 30.0)
    sinus = np.zeros(A.shape, np.int16)
    pharynx_chamber = None
    if n_ch:
        inbox = np.bincount(comp[np.broadcast_to(pharynx_box & (Z >= z_cut) & (Z <= z_floor + 25.0), A.shape)
                                 & (comp > 0)], minlength=n_ch + 1)
        if inbox[1:].max() > 0:
            pharynx_chamber = int(np.argmax(inbox[1:]) + 1)
    behind = A & ~nasal_zone
    pharynx = behind & (np.broadcast_to(Z, A.shape) >= z_cut)
    target_np = pharynx if pharynx.any() else behind
    sizes = np.bincount(comp.ravel(), minlength=n_ch + 1)
    for k in range(1, n_ch + 1):
        if k == pharynx_chamber or sizes[k] * voxel_ml < MIN_SINUS_ML:
            continue
        ch = comp == k
        if (ch & (lobe_l | lobe_r)).any():
            continue  # a vestibule
        if (ch & behind & (np.broadcast_to(Z, A.shape) < z_floor + 5.0)).any():
            continue  # pharyngeal air (oropharynx below the palate)
        # off the route: both nostrils still reach the pharynx without it
        grown = ndimage.binary_dilation(ch, _ball(1.0, sp)) & A
        rest = A & ~grown
        if not (_connected(rest, lobe_l, target_np) and _connected(rest, lobe_r, target_np)):
            continue
        # both passages' air joined across the septal surface (a perforation), not a sinus beside them
        ii, jj, kk = np.nonzero(ch)
        on_left = float(np.mean(x[ii] < xs[jj, kk]))
        if (min(on_left, 1.0 - on_left) >= 0.2 and y[jj].mean() >= y_end + 15.0
                and z[kk].mean() < z_floor + 40.0):
            continue
        sinus[ch] = k
    # The floor and common meatus are the way in: a chamber the opening joined to them (a wide lower
    # passage merged with a maxillary sinus through a leaky label) keeps no voxel of that corridor.
    lateral = np.abs(np.broadcast_to(X, A.shape) - np.broadcast_to(xs[None], A.shape))
    corridor = nasal_zone & (lateral < PASSAGE_CORRIDOR_MM[0]) \
        & (np.broadcast_to(Z, A.shape) < z_floor + PASSAGE_CORRIDOR_MM[1])
    sinus[corridor] = 0
    # air cut off from the passages by the sinuses belongs to them
    rest = A & (sinus == 0)
    rc, _ = ndimage.label(rest)
    keep_ids = np.unique(rc[(lobe_l | lobe_r) & rest])
    orphan = rest & ~np.isin(rc, keep_ids[keep_ids > 0])
    if orphan.any() and (sinus > 0).any():
        idx = ndimage.distance_transform_edt(sinus == 0, sampling=sp, return_distances=False, return_indices=True)
        sinus[orphan] = sinus[tuple(i[orphan] for i in idx)]
    n_sinus_vox = {}
    for k in np.unique(sinus[sinus > 0]):
        ch = sinus == k
        key = _sinus_key(ch, x, y, z, xs, x_mid, y_end, z_floor, j_front)
        labels[ch] = _ID[key]
        n_sinus_vox[key] = n_sinus_vox.get(key, 0) + int(ch.sum())
    for key, n in n_sinus_vox.items():
        derived[key] = {"confidence": 0.7, "method": f"chamber behind a narrow opening (3 mm opening), {n * voxel_ml:.1f} mL"}
    if n_sinus_vox:
        warnings.append("sinuses found and kept out of the navigable airway: "
                        + ", ".join(f"{k} {v * voxel_ml:.1f} mL" for k, v in sorted(n_sinus_vox.items())))
    air = A & (labels == 0)

    say("labelling passages and nasopharynx")
    Zb = np.broadcast_to(Z, A.shape)
    np_mask = air & ~nasal_zone & (Zb >= z_cut)
    labels[np_mask] = _ID["nasopharynx"]
    oro = air & ~nasal_zone & (Zb < z_cut)
    labels[oro] = _ID["oropharynx"]
    if np_mask.any():
        derived["nasopharynx"] = {
            "confidence": round(0.9 if pharynx_chamber is not None else 0.6, 2),
            "method": f"shared air behind the septum's end (y = {y_end:.1f} mm), above z = {z_cut:.1f} mm "
                      f"({OROPHARYNX_BELOW_PALATE_MM:g} mm below the nasal floor)"}
    else:
        warnings.append("no nasopharynx: the airway has no shared space behind the septum")
    if oro.any():
        derived["oropharynx"] = {"confidence": 0.6, "method": f"pharyngeal air below z = {z_cut:.1f} mm; not navigable"}
    for s_i, side in enumerate(SIDES):
        passage = air & nasal_zone & (side_of == s_i)
        labels[passage] = _ID[f"nasal_cavity_{side}"]
        derived[f"nasal_cavity_{side}"] = {
            "confidence": round(float(np.clip(seen_frac, 0.0, 1.0)), 2),
            "method": "air on this side of the septal surface, in front of the septum's end"}
        _vestibule(labels, passage, side, y, j_front, sp, derived, warnings)
        choana = passage & np.broadcast_to(Y < y_end + CHOANA_DEPTH_MM, A.shape) & (labels == _ID[f"nasal_cavity_{side}"])
        if choana.any():
            labels[choana] = _ID[f"choana_{side}"]
            f_tail = frac[j_end: j_end + max(1, int(round(4 / sp[1])))]
            derived[f"choana_{side}"] = {
                "confidence": round(float(np.clip(1.0 - np.nanmin(f_tail) if np.isfinite(f_tail).any() else 0.5,
                                                  0, 1)), 2),
                "method": f"last {CHOANA_DEPTH_MM:g} mm of the passage in front of the septum's end"}
        else:
            warnings.append(f"no {side} choana: the {side} passage does not reach the septum's end")

    say("finding the septum, turbinates and meatus")
    # septum tissue: the gap runs of rows seen directly, in front of its end
    I = np.arange(A.shape[0])[:, None, None]
    in_gap = (I >= g_lo[None]) & (I <= g_hi[None]) & (g_lo[None] >= 0) & nasal_zone & ~A
    labels[in_gap] = _ID["septum"]
    derived["septum"] = {"confidence": round(seen_frac, 2),
                         "method": "tissue run between the two passages nearest the midline, per left-right row"}
    for s_i, side in enumerate(SIDES):
        _turbinates_and_meatus(labels, A, side, xs, x, y, z, j_end, sp, derived, warnings)

    # ------------------------------------------------------------------------ nostrils and the face
    say("finding the nostril openings")
    for side in SIDES:
        if not (labels == _ID[f"nostril_{side}"]).any():
            raise EndoNavError(f"no nostril found on the {side} side of {what}: its front opening has no vestibule")
    c_face, n_face, nostrils = _face_and_nostrils(labels, A, x, y, z, sp, what, derived)

    # ------------------------------------------------------------------------ the head's grid
    # RAS-ordered and cropped: the airway with OUTPUT_MARGIN_MM of tissue round it (the layers and the
    # distance field need it) and FACE_AIR_MM of outside air in front of the nostrils (the scope enters
    # from there), down to a little below the palate; it may reach past the input's own grid
    marg = np.ceil(OUTPUT_MARGIN_MM / sp).astype(int)
    o_lo = np.array(lo) + m - marg
    o_hi = np.array(hi) - m + marg
    o_hi[1] = max(o_hi[1], int(np.ceil((c_face[1] + FACE_AIR_MM - grid.origin[1]) / sp[1])) + 1)
    k_cut = int(np.floor((z_cut - OUTPUT_MARGIN_MM - grid.origin[2]) / sp[2]))
    o_lo[2] = max(o_lo[2], min(k_cut, int(hi[2]) - 1))
    labels_out = _paste(labels, np.array(lo), o_lo, o_hi)
    cut_off = int(A.sum()) - int(np.count_nonzero(np.isin(labels_out, [e.id for e in AIRWAY_TABLE if e.kind == "air"])))
    if cut_off > 0:
        warnings.append(f"the airway below z = {grid.origin[2] + sp[2] * o_lo[2]:.0f} mm (oropharynx and lower, "
                        f"{cut_off * voxel_ml:.1f} mL) is left out of the head")
    # the face: an airway label has none, so a plane through the nostril openings, outside air in front
    xo, yo, zo = grid.coords(tuple(o_hi - o_lo), o_lo)
    ahead = ((xo[:, None, None] - c_face[0]) * n_face[0] + (yo[None, :, None] - c_face[1]) * n_face[1]
             + (zo[None, None, :] - c_face[2]) * n_face[2]) > 0
    ahead = np.broadcast_to(ahead, labels_out.shape)
    in_front = ahead & np.isin(labels_out, [_ID["nostril_left"], _ID["nostril_right"], 0])
    labels_out[in_front & (xo[:, None, None] < x_mid)] = _ID["exterior_left"]
    labels_out[in_front & (xo[:, None, None] >= x_mid)] = _ID["exterior_right"]
    derived["exterior"] = {"confidence": 0.3, "method": "ASSUMED: the face is a plane through the nostril openings "
                           f"(normal {np.round(n_face, 2).tolist()}); the label does not show the nose's outside"}
    affine_out = grid.affine_of(o_lo)
    labels_in = labels_out
    if hard is not None:
        hard = _paste(grid.to_ras(hard), np.zeros(3, int), o_lo, o_hi).astype(bool) & ~in_front
    present = set(np.flatnonzero(np.bincount(labels_in.ravel())).tolist()) - {0}
    table = tuple(e for e in AIRWAY_TABLE if e.id in present)
    missing = missing_structures(table)
    not_derivable = [k for k in missing if k.startswith("eustachian_tube")]
    if not_derivable:
        warnings.append("not derivable from an airway label: " + ", ".join(not_derivable))
    others = [k for k in missing if k not in not_derivable]
    if others:
        warnings.append("could not derive: " + ", ".join(others))
    say("meshing structures")
    meshes = label_meshes(labels_in, affine_out, table)
    src = {**source, "derived": derived, "missing": missing, "warnings": warnings,
           "nostrils": "derived from the airway's anterior openings",
           "airway": {"volume_ml": round(float(A.sum()) * voxel_ml, 2), "septum_end_y_mm": round(y_end, 1),
                      "midline_x_mm": round(x_mid, 1), "nasal_floor_z_mm": round(z_floor, 1),
                      "oropharynx_below_z_mm": round(z_cut, 1)},
           "grid": {"input_shape": list(airway.shape), "crop_lo_ras": [int(v) for v in o_lo],
                    "note": "RAS-ordered voxels, cropped to the airway with a margin"}}
    anatomy = Anatomy(labels_in, affine_out, table, nostrils, meshes, src)
    if hard is not None:
        anatomy = _with_hard_layer(anatomy, hard)
    return anatomy


def _check_units(extent_mm: float, spacing) -> None:
    """Refuse an airway whose size says the voxel sizes are not in mm (naming ``--units``)."""
    lo, hi = PLAUSIBLE_EXTENT_MM
    if lo <= extent_mm <= hi:
        return
    guess = next((u for u, s in (("cm", 10.0), ("m", 1000.0)) if 40.0 <= extent_mm * s <= hi), None)
    vox = "×".join(f"{s:g}" for s in spacing)
    if guess:
        raise EndoNavError(
            f"the airway spans only {extent_mm:.3g} mm (voxels {vox}): an upper airway is 40-{hi:.0f} mm, "
            f"so the voxel sizes look like {guess}; pass --units {guess}"
        )
    raise EndoNavError(
        f"the airway spans {extent_mm:.3g} mm (voxels {vox}), not a plausible upper airway ({lo:.0f}-{hi:.0f} mm) "
        "in mm, cm or m; check the voxel sizes or pass --units mm|cm|m"
    )


def _septum_reports(xs, seen, A, x, y, z, j_end, j_front, sp, warnings, derived, seen_frac) -> None:
    """Warnings about the septum: deviation, a perforation (an unseen hole in a seen septum)."""
    zone = np.zeros_like(seen)
    zone[j_end:j_front + 1] = True
    if not (seen & zone).any():
        warnings.append("the septum is not seen between the passages; the sides are split at the midline")
        return
    mid = float(np.median(xs[seen & zone]))
    dev = float(np.abs(xs[seen & zone] - mid).max())
    if dev >= 3.0:
        warnings.append(f"deviated septum: its surface departs up to {dev:.1f} mm from its median plane")
    # a perforation: rows without a gap, enclosed by rows with one, where air crosses the septal surface
    # (not rows where the septum merely touches a turbinate)
    i_s = np.clip(np.round((xs - x[0]) / (x[1] - x[0])).astype(int), 0, len(x) - 1)
    air_at_surface = np.take_along_axis(A, i_s[None], axis=0)[0]
    holes = ndimage.binary_fill_holes(seen & zone) & ~seen & zone & air_at_surface
    comp, n = ndimage.label(holes)
    if n:
        area = np.bincount(comp.ravel())[1:] * sp[1] * sp[2]
        big = np.flatnonzero(area >= 4.0)
        for k in big:
            jj, kk = np.nonzero(comp == k + 1)
            warnings.append(f"septal perforation of about {area[k]:.0f} mm² at y = {y[jj].mean():.0f} mm, "
                            f"z = {z[kk].mean():.0f} mm: the sides are split along the septum's surface across it")


def _sinus_key(ch, x, y, z, xs, x_mid, y_end, z_floor, j_front) -> str:
    """Name of a sinus chamber from where it lies (RAS, relative to the septum and the floor)."""
    ii, jj, kk = np.nonzero(ch)
    cx, cy, cz = float(x[ii].mean()), float(y[jj].mean()), float(z[kk].mean())
    # side from the septal surface at its centroid row (or the midline behind the septum)
    j_c = int(np.clip(np.round(np.mean(jj)), 0, len(y) - 1))
    k_c = int(np.clip(np.round(np.mean(kk)), 0, len(z) - 1))
    x_ref = xs[j_c, k_c] if cy >= y_end else x_mid
    side = "left" if cx < x_ref else "right"
    lateral = abs(cx - x_ref)
    spans_mid = x[ii].min() < x_ref < x[ii].max()
    if cy < y_end + 10.0 and (spans_mid or lateral < 10.0) and cz > z_floor + 10.0:
        return "sphenoid_sinus"
    if lateral >= 12.0 and cz < z_floor + 35.0:
        return f"maxillary_sinus_{side}"
    if cy > y[j_front] - 25.0 and cz > z_floor + 30.0:
        return f"frontal_sinus_{side}"
    return f"ethmoid_sinus_{side}"


def _paste(src: np.ndarray, src_lo, o_lo, o_hi) -> np.ndarray:
    """``src`` (whose index 0 sits at ``src_lo`` of a common grid) cut or padded (zeros) to ``[o_lo, o_hi)``."""
    src_lo, o_lo, o_hi = (np.asarray(v, dtype=int) for v in (src_lo, o_lo, o_hi))
    out = np.zeros(tuple(o_hi - o_lo), src.dtype)
    a = np.maximum(src_lo, o_lo)
    b = np.minimum(src_lo + np.array(src.shape), o_hi)
    if np.any(b <= a):
        return out
    out[tuple(slice(i - o, j - o) for i, j, o in zip(a, b, o_lo))] = \
        src[tuple(slice(i - s0, j - s0) for i, j, s0 in zip(a, b, src_lo))]
    return out


def _front_points(vest: np.ndarray, A: np.ndarray, x, y, z, sp) -> np.ndarray:
    """World points (N, 3) of a vestibule's voxel faces that look forward, within 4 mm of its front."""
    ii, jj, kk = np.nonzero(vest)
    ahead = np.clip(jj + 1, 0, A.shape[1] - 1)
    facing = ~A[ii, ahead, kk] | (jj + 1 >= A.shape[1])
    sel = facing & (y[jj] >= y[jj].max() - 4.0)
    if sel.sum() < 3:
        sel = y[jj] >= y[jj].max() - 4.0
    return np.stack([x[ii[sel]], y[jj[sel]] + 0.5 * sp[1], z[kk[sel]]], axis=1)


def _face_and_nostrils(labels, A, x, y, z, sp, what: str, derived: dict):
    """The face plane (point (3,), unit normal (3,)) and the two nostril openings in it.

    The normal is the mean of the two vestibules' front-facing surfaces (least-variance directions,
    turned forward). The plane sits where both vestibules' sections have reached
    :data:`NOSTRIL_AREA_FRACTION` of their widest, so a label closed at the skin (tapering to its
    tip) is opened; each nostril is its vestibule's section there (convex hull, area centroid).
    """
    from endonav.anatomy.nostril_detect import opening_from_points

    normals, fronts, vests = {}, {}, {}
    for side in SIDES:
        vest = labels == _ID[f"nostril_{side}"]
        pts = _front_points(vest, A, x, y, z, sp)
        n = opening_from_points(side, pts, np.array([0.0, 1.0, 0.0])).normal
        normals[side], fronts[side], vests[side] = n, pts, vest
    n_face = normals["left"] + normals["right"]
    n_face = n_face / np.linalg.norm(n_face)
    if n_face[1] < 0.3:  # a degenerate fit: the nostrils face forward
        n_face = np.array([0.0, 1.0, 0.0])
    c0 = np.concatenate([fronts[s] for s in SIDES]).mean(0)
    bin_mm = float(min(sp))
    depth = {}
    for side in SIDES:
        ii, jj, kk = np.nonzero(vests[side])
        p = np.stack([x[ii], y[jj], z[kk]], axis=1)
        d = (p - c0) @ n_face
        bins = np.floor(d / bin_mm).astype(int)
        b0 = bins.min()
        area = np.bincount(bins - b0) * float(np.prod(sp)) / bin_mm  # mm² per slab along the normal
        area = ndimage.uniform_filter1d(area.astype(float), 3)
        top = int(np.argmax(area))
        # from the front backwards, the first slab that reaches the fraction of the widest
        front_first = np.flatnonzero(area[top:] >= NOSTRIL_AREA_FRACTION * area[top])
        k = top + int(front_first.max())
        depth[side] = (b0 + k + 0.5) * bin_mm
    d_face = min(depth.values())  # one plane for the face, deep enough for both
    c_face = c0 + d_face * n_face
    corner = (np.array(np.meshgrid([-0.5, 0.5], [-0.5, 0.5], [-0.5, 0.5], indexing="ij")).reshape(3, -1).T
              * np.asarray(sp))
    nostrils = {}
    for side in SIDES:
        ii, jj, kk = np.nonzero(vests[side])
        p = np.stack([x[ii], y[jj], z[kk]], axis=1)
        d = (p - c_face) @ n_face
        sec = p[np.abs(d) <= 0.5 * bin_mm + 1e-9]
        if len(sec) < 3:
            raise EndoNavError(f"no nostril found on the {side} side of {what}: the vestibule has no section "
                               "at the face")
        pts = (sec[:, None, :] + corner[None]).reshape(-1, 3)
        pts = pts - np.outer((pts - c_face) @ n_face, n_face)  # onto the face plane
        nostrils[side] = opening_from_points(side, pts, n_face, normal=n_face)
        derived.setdefault(f"nostril_{side}", {})["opening"] = (
            f"section of the vestibule by the face plane, {depth[side] - d_face:.1f} mm in front of where it first "
            f"reaches {NOSTRIL_AREA_FRACTION:.0%} of its widest section")
    return c_face, n_face, nostrils


def _vestibule(labels, passage, side, y, j_front, sp, derived, warnings) -> None:
    """Label the side's air in front of its internal nasal valve (the narrowest coronal section) as nostril."""
    area = passage.sum(axis=(0, 2)) * sp[0] * sp[2]  # mm² per coronal slice
    js = np.flatnonzero(area > 0)
    if not len(js):
        warnings.append(f"no {side} nasal passage")
        return
    j_f = int(js.max())
    y_f = float(y[j_f])
    # a label closed at the skin tapers to its tip: the valve is the narrowest section behind the
    # vestibule's widest one
    sm = ndimage.uniform_filter1d(area, size=3)
    front = (y <= y_f - 1.0) & (y >= y_f - VALVE_WINDOW_MM[1] + 8.0)
    y_peak = float(y[np.flatnonzero(front)[np.argmax(sm[front])]]) if front.any() else y_f
    win = ((y <= min(y_f - VALVE_WINDOW_MM[0], y_peak - 2.0)) & (y >= y_f - VALVE_WINDOW_MM[1]) & (area > 0))
    if not win.any():
        warnings.append(f"the {side} passage is too short for a nasal valve; vestibule = its front 12 mm")
        j_v = int(np.argmin(np.abs(y - (y_f - 12.0))))
        conf = 0.3
    else:
        cand = np.flatnonzero(win)
        j_v = int(cand[np.argmin(sm[cand])])
        front_area = float(np.max(area[j_v:j_f + 1]))
        conf = float(np.clip(1.0 - sm[j_v] / max(front_area, 1e-6), 0.0, 1.0))
    vest = passage & (np.arange(len(y)) > j_v)[None, :, None]
    labels[vest] = _ID[f"nostril_{side}"]
    derived[f"nostril_{side}"] = {
        "confidence": round(conf, 2),
        "method": f"air in front of the internal nasal valve (narrowest section, {y_f - float(y[j_v]):.1f} mm behind "
                  f"the nostril, {float(area[j_v]):.0f} mm²)"}


def _regroup_small_pieces(groups: list[list[int]], big: list[int], sizes: np.ndarray, zc: dict, yr: dict) -> None:
    """Move a small piece of bulging tissue to the turbinate whose depth range covers it, in place.

    Turbinates are long along depth. A small piece (under :data:`SMALL_PIECE_SHARE` of the largest)
    lying behind the end of the turbinate it was grouped with by height, but beside the body of
    another within 12 mm of its height (a tapering tail, the wall above it), belongs to the latter.
    """
    def span(grp, without=None):
        ks = [g for g in grp if g != without]
        return (min(yr[g][0] for g in ks), max(yr[g][1] for g in ks)) if ks else None

    def covered(k, rng):
        if rng is None:
            return 0.0
        lo, hi = yr[k]
        return max(0.0, min(hi, rng[1]) - max(lo, rng[0])) / max(hi - lo, 0.5)

    largest = sizes[big[0] - 1]
    for k in big:
        if sizes[k - 1] >= SMALL_PIECE_SHARE * largest:
            continue
        home = next(grp for grp in groups if k in grp)
        if covered(k, span(home, without=k)) >= 0.5:
            continue
        for grp in groups:
            if grp is not home and covered(k, span(grp)) >= 0.5 and abs(zc[k] - np.mean([zc[g] for g in grp])) < 12.0:
                home.remove(k)
                grp.append(k)
                break
    groups[:] = [grp for grp in groups if grp]


def _turbinates_and_meatus(labels, A, side, xs, x, y, z, j_end, sp, derived, warnings) -> None:
    """Turbinate tissue bulging from the lateral wall and the meatus air lateral to it, for one side."""
    s = _SIGN[side]
    cav_id = _ID[f"nasal_cavity_{side}"]
    side_air = np.isin(labels, [cav_id, _ID[f"choana_{side}"]])
    if not side_air.any():
        return
    X = x[:, None, None]
    lat = s * (X - xs[None])  # mm lateral of the septal surface (positive on this side)
    # walk each row from the septum outward (reversed x on the left): tissue met after the passage's first air
    # with more of the passage's air further out is a turbinate bulging between the passage and a meatus
    w = slice(None, None, 1) if s > 0 else slice(None, None, -1)
    out = lat[w] > 0
    sa = side_air[w]
    tissue = ~A[w] & out & (labels[w] == 0)
    seen_air = np.maximum.accumulate(sa, axis=0)
    after_tissue = np.maximum.accumulate(seen_air & tissue, axis=0)
    further_air = np.maximum.accumulate((sa & after_tissue)[::-1], axis=0)[::-1]
    turb = (seen_air & tissue & further_air)[w]
    comp, n = ndimage.label(turb)
    if n == 0:
        warnings.append(f"no {side} turbinates or meatus: the {side} passage shows no lateral slits")
        return
    voxel_mm3 = float(np.prod(sp))
    sizes = np.bincount(comp.ravel())[1:] * voxel_mm3
    big = [k + 1 for k in np.argsort(sizes)[::-1] if sizes[k] >= 40.0][:8]
    if not big:
        warnings.append(f"no {side} turbinates: the tissue bulging into the {side} passage is too small")
        return
    # Pieces at about the same height are one turbinate (a turbinate's rows need not join face to face).
    zc, yr = {}, {}
    for k in big:
        _, jj, kk = np.nonzero(comp == k)
        zc[k] = float(z[kk].mean())
        yr[k] = (float(y[jj].min()), float(y[jj].max()))
    groups: list[list[int]] = []
    for k in sorted(big, key=lambda k: zc[k]):
        if groups and zc[k] - np.mean([zc[g] for g in groups[-1]]) < 8.0:
            groups[-1].append(k)
        else:
            groups.append([k])
    _regroup_small_pieces(groups, big, sizes, zc, yr)
    groups.sort(key=lambda g: -sum(sizes[k - 1] for k in g))
    groups = sorted(groups[:2], key=lambda g: np.mean([zc[k] for k in g]))
    z_floor_side = float(z[np.nonzero(side_air)[2]].min())
    if len(groups) == 2:
        names = ["inferior", "middle"]
    else:
        names = ["inferior"] if np.mean([zc[k] for k in groups[0]]) < z_floor_side + 22.0 else ["middle"]
    Z = z[None, None, :]
    Y = y[None, :, None]
    it_top = None
    for g, name in zip(groups, names):
        t = np.isin(comp, g)
        labels[t] = _ID[f"{name}_turbinate_{side}"]
        ii, jj, kk = np.nonzero(t)
        # medial edge per coronal slice: the smallest lateral offset of the turbinate
        lat_t = (s * (x[ii] - xs[jj, kk]))
        med = np.full(len(y), np.inf)
        np.minimum.at(med, jj, lat_t)
        z_lo = np.full(len(y), np.inf)
        z_hi = np.full(len(y), -np.inf)
        np.minimum.at(z_lo, jj, z[kk])
        np.maximum.at(z_hi, jj, z[kk])
        has = np.isfinite(med)
        y_lo, y_hi = float(y[jj].min()), float(y[jj].max())
        derived[f"{name}_turbinate_{side}"] = {
            "confidence": 0.6, "method": "tissue between the passage next to the septum and air lateral to it, "
                                         f"{t.sum() * voxel_mm3:.0f} mm³, y {y_lo:.0f} to {y_hi:.0f} mm"}
        medc = _fill_nearest(med, has)
        if name == "inferior":
            axis_z = _fill_nearest(np.where(has, 0.5 * (np.where(has, z_lo, 0) + np.where(has, z_hi, 0)), 0), has)
            region = (lat >= medc[None, :, None] + 0.5) & (Z <= axis_z[None, :, None]) & (Y >= y_lo) & (Y <= y_hi)
            it_top = float(np.median(z_hi[has]))
        else:
            top = _fill_nearest(np.where(has, z_hi, 0.0), has)
            # under and lateral to the turbinate: from its free (lower) edge, and above the inferior turbinate
            edge = _fill_nearest(np.where(has, z_lo, 0.0), has) - 0.5
            zmin = np.maximum(edge, (it_top + 1.0) if it_top is not None else -np.inf)
            region = ((lat >= medc[None, :, None]) & (Z >= zmin[None, :, None]) & (Z <= top[None, :, None] + 2.0)
                      & (Y >= y_lo - 0.5) & (Y <= y_hi + 5.0))  # and its atrium in front of the head
        meatus = region & (labels == cav_id)
        if meatus.any():
            labels[meatus] = _ID[f"{name}_meatus_{side}"]
            derived[f"{name}_meatus_{side}"] = {
                "confidence": 0.6, "method": f"air lateral to the {name} turbinate's medial edge"}
    for name in ("inferior", "middle"):
        if name not in names:
            warnings.append(f"no {side} {name} turbinate or meatus derived: the airway's shape does not show it")


def _with_hard_layer(anatomy: Anatomy, hard: np.ndarray) -> Anatomy:
    """The anatomy with stored layers whose hard layer (2) is the given bone mask."""
    from endonav.anatomy.layers import LAYER_AIR, LAYER_HARD, LAYER_OTHER

    layers = anatomy.layers.copy()
    tissue = layers != LAYER_AIR
    layers[tissue & (layers == LAYER_HARD) & ~hard] = LAYER_OTHER
    layers[tissue & hard] = LAYER_HARD
    return Anatomy(anatomy.labels, anatomy.affine, anatomy.label_table, anatomy.nostrils, anatomy.meshes,
                   {**anatomy.source, "hard_layer": "from the given bone mask"}, stored_layers=layers,
                   mucosa=anatomy.mucosa)


__all__ = ["airway_anatomy", "AIRWAY_TABLE"]
