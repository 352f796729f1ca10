"""The tissue-aware safety model: a rigid scope may indent mucosa a little, and never come near bone.

A living nose is too narrow for a 4 mm scope kept clear of every wall (its
passages are slits about 2 mm wide, anatomy.md "Airway lumen"); in every
clinical examination the scope touches and displaces mucosa, gently, and
never presses on bone or cartilage. :class:`SafetyModel` states the limits as
data, printed and stored with every plan and examination:

* the hard layer (bone, cartilage; layer 2 of :mod:`endonav.anatomy.layers`)
  and any other non-mucosal tissue (layer 3: skin of the face, the rest of
  the head) keep ``hard_clearance_mm`` from the whole shaft surface;
* mucosa (layer 1) may be indented by the tip or the shaft by up to
  ``max_indentation_mm``, and never more than the local mucosa thickness less
  ``hard_clearance_mm`` (which the hard clearance already implies);
* the estimated contact force stays under ``max_force_n``.

The contact force of a shaft of radius ``r`` pressing ``δ`` into a mucosa of
thickness ``t`` over bone is estimated with a thin elastic layer on a rigid
base (a Winkler foundation): the pressure across the contact is
``E/t · (δ − x²/2r)`` over the chord ``|x| ≤ √(2rδ)``, so per unit length of
shaft in contact ``F/L = (4/3) (E/t) δ √(2rδ)``.

Sources and assumptions
-----------------------
``max_force_n`` = 2.0 N: Eichhorn et al. (Ex vivo evaluation of force data and
tissue elasticity for robot-assisted FESS, Eur Arch Otorhinolaryngol 2008,
doi:10.1007/s00405-008-0644-6) measured the force the endoscope exerts during
functional endoscopic sinus surgery with a force/torque sensor in five
cadaver heads: 2.21 N on average, 7.96 N at most, and thin bone lamellae
(ethmoidal bulla, lamina papyracea) breaking from about 6 N. A robot holding
the scope for an examination should stay within what surgeons apply on
average, a third of the breaking force: 2.0 N.

``mucosa_modulus_kpa`` = 20 kPa: an ASSUMPTION. No measured elastic modulus of
human nasal mucosa was found in the sources searched here (the TU
Braunschweig microindentation project on human and porcine nasal tissue
reports its method but no value; septal and alar cartilage are measured at
1–3 MPa, Griffin et al. 2016, doi:10.1007/s10856-015-5619-8, and are treated
as hard). 20 kPa is in the range of soft, vascular mucosal tissue; the force
estimate scales linearly with it.

``max_indentation_mm`` = 1.0 and ``hard_clearance_mm`` = 0.5 are the limits
given for this project (the issue that introduced the model); 1 mm is less than
the decongested mucosa of the turbinates and the septum away from the floor
(:data:`endonav.anatomy.layers.DEFAULT_MUCOSA`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from endonav.errors import EndoNavError

#: Where each default comes from (see the module docstring).
SAFETY_SOURCES: dict[str, str] = {
    "max_force_n": "Eichhorn et al., Eur Arch Otorhinolaryngol 2008, doi:10.1007/s00405-008-0644-6: endoscope "
                   "force during FESS 2.21 N mean, 7.96 N max; thin lamellae break from about 6 N",
    "mucosa_modulus_kpa": "assumption: no measured modulus of human nasal mucosa found; soft mucosal tissue range",
    "max_indentation_mm": "project limit (tissue-aware safety issue); less than the decongested mucosa thickness",
    "hard_clearance_mm": "project limit (tissue-aware safety issue)",
}


@dataclass(frozen=True)
class SafetyModel:
    """The limits a scope pose must respect, as data.

    Attributes
    ----------
    hard_clearance_mm : float
        Least distance from the shaft's surface to bone, cartilage or other non-mucosal tissue.
    max_indentation_mm : float
        Most the shaft's surface may press into mucosa.
    mucosa_modulus_kpa : float
        Young's modulus of mucosa for the force estimate (an assumption, see the module docstring).
    max_force_n : float
        Most estimated contact force, summed over the scope, N.
    """

    hard_clearance_mm: float = 0.5
    max_indentation_mm: float = 1.0
    mucosa_modulus_kpa: float = 20.0
    max_force_n: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                raise EndoNavError(f"safety model: {f.name} must be a finite number ≥ 0, got {v!r}")
        if self.mucosa_modulus_kpa <= 0 or self.max_force_n <= 0:
            raise EndoNavError("safety model: mucosa_modulus_kpa and max_force_n must be > 0")

    def contact_force_n(self, indentation_mm, mucosa_mm, radius_mm: float, length_mm) -> float:
        """Estimated force of a shaft pressing into mucosa, summed over contact samples, N.

        Parameters
        ----------
        indentation_mm, mucosa_mm, length_mm : array_like, shape (M,)
            Per contact sample: how far the shaft's surface reaches into the mucosa, the local mucosa
            thickness, and the length of shaft the sample stands for (mm).
        radius_mm : float
            Shaft radius.
        """
        return float(np.sum(self.contact_force_samples_n(indentation_mm, mucosa_mm, radius_mm, length_mm)))

    def contact_force_samples_n(self, indentation_mm, mucosa_mm, radius_mm: float, length_mm) -> np.ndarray:
        """Each contact sample's share of :meth:`contact_force_n`, N, shape (M,): the thin layer's
        ``(4/3)·(E/t)·d·sqrt(2·r·d)`` per mm of shaft (module docstring) times the sample's length."""
        d = np.clip(np.asarray(indentation_mm, dtype=float), 0.0, None)
        t = np.maximum(np.asarray(mucosa_mm, dtype=float), 0.1)  # a vanishing layer is bone's business
        e = self.mucosa_modulus_kpa * 1e-3  # N/mm²
        per_mm = (4.0 / 3.0) * (e / t) * d * np.sqrt(2.0 * radius_mm * d)
        return per_mm * np.asarray(length_mm, dtype=float)

    def to_json(self) -> dict:
        return {**asdict(self), "sources": dict(SAFETY_SOURCES)}

    @staticmethod
    def from_json(d: dict) -> "SafetyModel":
        names = {f.name for f in fields(SafetyModel)}
        unknown = set(d) - names - {"sources"}
        if unknown:
            raise EndoNavError(f"safety model: unknown field(s) {sorted(unknown)}; expected some of {sorted(names)}")
        return SafetyModel(**{k: v for k, v in d.items() if k in names})


#: The default limits of every plan and examination.
DEFAULT_SAFETY = SafetyModel()


# --------------------------------------------------------------------------------------- geometry of contact
#: Name of the tissue no label-table row describes (label 0, background: bone and soft tissue).
UNLABELLED_TISSUE = "unlabelled tissue"

_OUTSIDE_MM = -10.0  # beyond the volume: as if in hard tissue (the same convention as Anatomy.sdf_at)


def tissue_base(anatomy) -> tuple[object, SafetyModel | None]:
    """The anatomy to measure on and the safety model a tissue view carries.

    A planner's *tissue view* is a copy of an anatomy whose ``sdf`` is a
    navigable field; it carries ``tissue_of = (base_anatomy, safety_model)``.
    Independent checks measure on the base, whose ``sdf`` and ``layers`` are
    the real ones (a view of a view is followed to its root).

    Returns
    -------
    base : Anatomy
        ``anatomy`` itself when it is no view.
    model : SafetyModel or None
        The view's model (of the view handed in, when views are nested), None for a plain anatomy.
    """
    base, model = anatomy, None
    for _ in range(8):  # views of views are unusual; a cycle would be a bug, not a loop forever
        of = getattr(base, "tissue_of", None)
        if of is None:
            return base, model
        base, m = of
        model = model or m
    raise EndoNavError("tissue view nests more than 8 deep (tissue_of points back at itself?)")


def hard_distance(anatomy) -> np.ndarray:
    """Signed distance to the hard layer in mm, float32 shape (I, J, K): positive outside it.

    The hard layer is every voxel that is neither air nor mucosa
    (:data:`~endonav.anatomy.layers.LAYER_HARD` and
    :data:`~endonav.anatomy.layers.LAYER_OTHER` of ``anatomy.layers``). As
    :attr:`Anatomy.sdf`: ``edt`` at the true voxel spacing, less half a voxel,
    so the zero level lies on the voxel faces between mucosa (or air) and the
    hard layer. Built once per anatomy (``anatomy.derived(("hard_distance",), …)``);
    a tissue view is measured on its base (:func:`tissue_base`).

    A volume without any hard voxel reads the volume's diagonal everywhere
    (far, but finite, so trilinear reads and differences stay numbers).
    """
    base, _ = tissue_base(anatomy)
    return base.derived(("hard_distance",), lambda: _hard_distance(base))


def _hard_distance(anatomy) -> np.ndarray:
    from endonav.anatomy.layers import LAYER_MUCOSA
    from endonav.anatomy.model import signed_distance_mm

    hard = anatomy.layers > LAYER_MUCOSA  # 2 bone/cartilage, 3 other tissue
    spacing = tuple(float(s) for s in anatomy.spacing_mm)
    far = float(np.linalg.norm(np.array(hard.shape) * np.array(spacing)))
    if not hard.any() or hard.all():  # edt of a uniform volume is inf
        return np.full(hard.shape, far if not hard.any() else -far, np.float32)
    return signed_distance_mm(~hard, spacing)  # the convention of Anatomy.sdf, positive off the hard layer


def hard_distance_at(anatomy, points_mm, outside_mm: float = _OUTSIDE_MM) -> np.ndarray:
    """Trilinear :func:`hard_distance` at world points.

    Parameters
    ----------
    anatomy : Anatomy
        A tissue view is measured on its base.
    points_mm : array_like, shape (N, 3) or (3,)
        World (RAS) mm.
    outside_mm : float
        Value beyond the volume (−10: as if inside hard tissue, like ``Anatomy.sdf_at``).

    Returns
    -------
    ndarray of float, shape (N,)
    """
    from scipy import ndimage

    base, _ = tissue_base(anatomy)
    ijk = base.world_to_voxel(points_mm)
    return ndimage.map_coordinates(hard_distance(base), ijk.T, order=1, mode="constant", cval=outside_mm)


def nearest_tissue_label(anatomy) -> np.ndarray:
    """Label of the tissue voxel nearest to each voxel centre, shape (I, J, K), the labels' dtype.

    Tissue voxels keep their own label; air voxels take the label of the
    nearest non-air voxel (Euclidean feature transform at the true spacing;
    ties broken by scipy). Built once per anatomy (about 1 s and 60 MB of
    scratch for a 5 M-voxel head).
    """
    base, _ = tissue_base(anatomy)

    def build():
        from scipy import ndimage

        air = base.air_mask()
        if air.all():
            return np.full(base.labels.shape, -1, base.labels.dtype)
        idx = ndimage.distance_transform_edt(air, sampling=tuple(float(s) for s in base.spacing_mm),
                                             return_distances=False, return_indices=True)
        return base.labels[tuple(idx)]

    return base.derived(("nearest_tissue_label",), build)


def structure_name(anatomy, label_id: int) -> str:
    """Structure key of a tissue label id (:data:`UNLABELLED_TISSUE` for 0, ``"label <id>"`` when unknown)."""
    if label_id == 0:
        return UNLABELLED_TISSUE
    for e in anatomy.label_table:
        if e.id == label_id:
            return e.key
    return f"label {label_id}"


@dataclass(frozen=True, eq=False)
class ShaftContact:
    """How a scope's shaft meets the tissue, per axis sample and summed, with what breaks the model.

    Each axis sample stands for a disc of the shaft (radius ``r``) and a
    length of it along the axis. All distances in mm, forces in N, points in
    world (RAS) mm; ``N`` samples belong to ``G`` shafts (one pose each,
    :attr:`shaft_index`).

    Attributes
    ----------
    radius_mm : float
    points_mm : ndarray, shape (N, 3)
        The axis samples.
    sample_length_mm : ndarray, shape (N,)
    shaft_index : ndarray of int, shape (N,)
        Which shaft (``0 … G−1``) each sample belongs to.
    air_clearance_mm : ndarray, shape (N,)
        ``Anatomy.sdf`` of the base anatomy at the axis (distance to any tissue).
    indentation_mm : ndarray, shape (N,)
        ``max(0, r − sdf)``: how far the shaft's surface reaches into the tissue.
    hard_clearance_mm : ndarray, shape (N,)
        ``hard_distance − r``: distance from the shaft's surface to bone,
        cartilage or other non-mucosal tissue (negative: into it).
    mucosa_mm : ndarray, shape (N,)
        Local mucosa thickness, ``max(0, hard_distance − sdf)`` (the mucosa
        between the nearest wall and the hard layer behind it).
    structure_id : ndarray of int, shape (N,)
        Label of the tissue touched (nearest tissue voxel,
        :func:`nearest_tissue_label`) where the sample indents, −1 elsewhere.
    shaft_force_n, shaft_contact_mm : ndarray, shape (G,)
        Estimated contact force (:meth:`SafetyModel.contact_force_n`) and length
        of shaft in contact (sum of sample lengths with indentation > 0) per shaft.
    max_indentation_mm, min_hard_clearance_mm : float
        Over all samples.
    force_n, contact_length_mm : float
        The largest per-shaft force and contact length (with one shaft: its own).
    structures_touched : tuple of str
        Structure keys of the tissue indented, sorted.
    worst : dict of str -> int
        ``"indentation"`` (sample with the largest indentation beyond its
        allowance, else the deepest), ``"hard_clearance"`` (sample with the
        least), ``"force"`` (shaft with the most).
    violated : tuple of str
        Limits broken, among ``"indentation"``, ``"hard_clearance"``, ``"force"``, in that order.
    violations : tuple of str
        One line per entry of :attr:`violated`, naming the worst point.
    model : SafetyModel
    tolerance_mm : float
        Slack the millimetre limits were judged with.
    """

    radius_mm: float
    points_mm: np.ndarray
    sample_length_mm: np.ndarray
    shaft_index: np.ndarray
    air_clearance_mm: np.ndarray
    indentation_mm: np.ndarray
    hard_clearance_mm: np.ndarray
    mucosa_mm: np.ndarray
    structure_id: np.ndarray
    shaft_force_n: np.ndarray
    shaft_contact_mm: np.ndarray
    max_indentation_mm: float
    min_hard_clearance_mm: float
    force_n: float
    contact_length_mm: float
    structures_touched: tuple[str, ...]
    worst: dict
    violated: tuple[str, ...]
    violations: tuple[str, ...]
    model: SafetyModel
    tolerance_mm: float = 0.0

    @property
    def ok(self) -> bool:
        """No limit of the model is broken."""
        return not self.violations

    @property
    def in_contact(self) -> np.ndarray:
        """Samples whose shaft surface indents tissue, bool shape (N,)."""
        return self.indentation_mm > 0

    def to_json(self) -> dict:
        """The summaries (not the per-sample arrays)."""
        return {"ok": self.ok, "radius_mm": float(self.radius_mm), "samples": len(self.points_mm),
                "shafts": len(self.shaft_force_n), "max_indentation_mm": float(self.max_indentation_mm),
                "min_hard_clearance_mm": float(self.min_hard_clearance_mm), "force_n": float(self.force_n),
                "contact_length_mm": float(self.contact_length_mm),
                "structures_touched": list(self.structures_touched), "violations": list(self.violations),
                "safety_model": self.model.to_json(), "tolerance_mm": float(self.tolerance_mm)}


def _xyz(p) -> str:
    return "(" + ", ".join(f"{v:.1f}" for v in p) + ") mm"


def shaft_contact(anatomy, model: SafetyModel | None, axis_points_mm, radius_mm: float, sample_length_mm, *,
                  shaft_index=None, tolerance_mm: float = 0.0) -> ShaftContact:
    """Indentation, hard clearance, mucosa, force and structures of a shaft, measured on the real anatomy.

    The shaft is a cylinder of ``radius_mm`` around the axis samples. At each
    sample the distance to tissue (``Anatomy.sdf``) and to the hard layer
    (:func:`hard_distance`) are read trilinearly; a disc of radius ``r``
    around the axis point lies within ``r`` of it, and both fields are
    1-Lipschitz, so ``r − sdf`` bounds the disc's indentation and
    ``hard_distance − r`` its hard clearance from the safe side (exact for a
    wall parallel to the shaft; the tip's flat face is treated as the disc,
    i.e. as a ball of radius ``r``, from the safe side as well).

    Limits (``model``), per sample:

    * indentation ≤ ``min(max_indentation_mm, mucosa − hard_clearance_mm)``
      where it indents (the second bound is what the hard clearance already
      implies, up to the thickness estimate);
    * hard clearance ≥ ``hard_clearance_mm``;

    and per shaft: estimated force ≤ ``max_force_n``. Millimetre limits are
    judged with ``tolerance_mm`` of slack.

    Parameters
    ----------
    anatomy : Anatomy
        Measured on its base when it is a tissue view (:func:`tissue_base`):
        the view's navigable ``sdf`` is never read.
    model : SafetyModel or None
        The limits; None: the view's model, else :data:`DEFAULT_SAFETY`.
    axis_points_mm : array_like, shape (N, 3)
        Shaft axis samples, world (RAS) mm, N ≥ 1.
    radius_mm : float
        Shaft radius.
    sample_length_mm : float or array_like, shape (N,)
        Length of shaft each sample stands for (0 for a tip alone: it counts
        for the limits, not for the force).
    shaft_index : array_like of int, shape (N,), optional
        Which shaft each sample belongs to (0 … G−1), to measure many poses at
        once; force and contact length are per shaft. Default: one shaft.
    tolerance_mm : float
        Slack on the indentation and hard-clearance limits.

    Returns
    -------
    ShaftContact

    Raises
    ------
    EndoNavError
        No points, a bad shape, a negative radius or sample length.
    """
    base, view_model = tissue_base(anatomy)
    model = model or view_model or DEFAULT_SAFETY
    P = np.asarray(axis_points_mm, dtype=float)
    if P.ndim == 1 and P.shape == (3,):
        P = P[None]
    if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
        raise EndoNavError(f"shaft contact needs axis points of shape (N, 3), N ≥ 1; got {P.shape}")
    n = len(P)
    r = float(radius_mm)
    if not math.isfinite(r) or r < 0:
        raise EndoNavError(f"shaft radius must be a finite number ≥ 0, got {radius_mm!r}")
    L = np.broadcast_to(np.asarray(sample_length_mm, dtype=float), (n,)).copy()
    if not np.all(np.isfinite(L)) or (L < 0).any():
        raise EndoNavError("shaft sample lengths must be finite and ≥ 0")
    if shaft_index is None:
        g = np.zeros(n, dtype=np.int64)
    else:
        g = np.asarray(shaft_index).astype(np.int64, copy=False).reshape(-1)
        if len(g) != n or (g < 0).any():
            raise EndoNavError(f"shaft_index must give a shaft number ≥ 0 for each of the {n} points")
    n_shafts = int(g.max()) + 1

    phi = base.sdf_at(P, outside_mm=_OUTSIDE_MM)
    hd = hard_distance_at(base, P)
    delta = np.maximum(0.0, r - phi)
    h_clear = hd - r
    mucosa = np.maximum(0.0, hd - phi)
    touching = delta > 0

    sid = np.full(n, -1, dtype=np.int64)
    if touching.any():
        ijk = np.rint(base.world_to_voxel(P[touching])).astype(np.int64)
        ijk = np.clip(ijk, 0, np.array(base.labels.shape) - 1)  # beyond the volume: its border's tissue
        sid[touching] = nearest_tissue_label(base)[tuple(ijk.T)]

    # Per shaft: force and contact length. The force estimate sums over samples, so it is taken per shaft.
    contact_len = np.bincount(g[touching], weights=L[touching], minlength=n_shafts)
    force = np.zeros(n_shafts)
    if touching.any():
        tg = g[touching]
        order = np.argsort(tg, kind="stable")
        tg = tg[order]
        f_t = model.contact_force_samples_n(delta[touching][order], mucosa[touching][order], r, L[touching][order])
        starts = np.flatnonzero(np.r_[True, tg[1:] != tg[:-1]])
        ends = np.r_[starts[1:], len(tg)]
        for a, b in zip(starts, ends):  # each shaft's sum as contact_force_n takes it (np.sum of its samples)
            force[tg[a]] = float(np.sum(f_t[a:b]))

    names = {int(i): structure_name(base, int(i)) for i in np.unique(sid[touching])}
    structures = tuple(sorted(set(names.values())))

    allowed = np.minimum(model.max_indentation_mm, mucosa - model.hard_clearance_mm)
    excess = np.where(touching, delta - allowed, -np.inf)
    worst = {"indentation": int(np.argmax(excess)) if touching.any() else int(np.argmax(delta)),
             "hard_clearance": int(np.argmin(h_clear)), "force": int(np.argmax(force))}
    violated, lines = [], []
    bad = excess > tolerance_mm
    if bad.any():
        i = worst["indentation"]
        why = "" if allowed[i] >= model.max_indentation_mm else \
            f", mucosa {mucosa[i]:.2f} mm thick less {model.hard_clearance_mm:.2f} mm to the hard layer"
        violated.append("indentation")
        lines.append(f"indentation {delta[i]:.2f} mm > {allowed[i]:.2f} mm allowed{why} at {_xyz(P[i])} "
                     f"({names.get(int(sid[i]), UNLABELLED_TISSUE)}; {int(bad.sum())} of {n} samples)")
    bad = h_clear < model.hard_clearance_mm - tolerance_mm
    if bad.any():
        i = worst["hard_clearance"]
        violated.append("hard_clearance")
        lines.append(f"hard clearance {h_clear[i]:.2f} mm < {model.hard_clearance_mm:.2f} mm at {_xyz(P[i])} "
                     f"({int(bad.sum())} of {n} samples)")
    if force.max() > model.max_force_n:
        k = worst["force"]
        on = np.flatnonzero(g == k)
        deepest = on[int(np.argmax(delta[on]))]
        violated.append("force")
        lines.append(f"estimated contact force {force[k]:.2f} N > {model.max_force_n:.2f} N over "
                     f"{contact_len[k]:.1f} mm of shaft, deepest at {_xyz(P[deepest])}")
    return ShaftContact(r, P, L, g, phi, delta, h_clear, mucosa, sid, force, contact_len, float(delta.max()),
                        float(h_clear.min()), float(force.max()), float(contact_len.max()), structures, worst,
                        tuple(violated), tuple(lines), model, float(tolerance_mm))
