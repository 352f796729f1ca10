"""Cavity frames: each nasal cavity's ellipsoid with its axes named EN, LS and RF.

The paper fits an ellipsoid to each cavity and names its principal axes
entry→nasopharynx (EN), lateral→septal (LS) and roof→floor (RF). PCA returns
axes in order of size with arbitrary signs, and the order differs between
heads (a cavity can be taller than it is long), so the names and signs come
from anatomy instead:

* **EN reference**: from the entry (the nostril opening's centre, else the
  nostril label's centroid) to the back of the cavity (the choana's centroid,
  else the nasopharynx's);
* **LS reference**: from the cavity centre to the nearest point of the
  septum (else toward the other cavity's centre: the midline);
* **RF reference**: the anatomy's handedness. With EN and LS fixed by
  landmarks, the floor is ``LS × EN`` in the left cavity and ``EN × LS`` in
  the right one (in RAS: posterior × medial). This depends on the side
  labels and the landmarks only, never on world axes, so it survives any
  rigid motion, and a left–right mirroring (which swaps the sides and the
  handedness together) maps each cavity's floor onto the other's.

The three principal axes are then matched to the three references (the
assignment maximizing the summed ``|cos|``), and each is signed to point the
way its reference does. The resulting axes are the ellipsoid's own principal
axes (orthonormal) with the clinically meaningful names.

Cavity region
-------------
The region fitted is the side's *nasal fossa air*: ``nasal_cavity`` ∪
``inferior_meatus`` ∪ ``middle_meatus`` ∪ ``choana`` ∪ ``nostril`` of that
side. The phantom splits the airway into these labels while public
segmentations (NasalSeg, TotalSegmentator) label the same air as one
``nasal_cavity``; fitting the union gives the same frame for both, spanning
nostril to choana. The meatuses are lateral, so leaving them out would pull
the centre toward the septum. Maxillary sinuses, nasopharynx and the air
outside the face are not part of the cavity.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from endonav.anatomy.ontology import SIDES, Side, other_side
from endonav.errors import EndoNavError
from endonav.scene.buckets import AXES
from endonav.scene.ellipsoid import Ellipsoid, VoxelMoments, label_moments

AXIS_NAMES: tuple[str, str, str] = tuple(AXES)  # ("EN", "LS", "RF")

CAVITY_STRUCTURES: tuple[str, ...] = ("nasal_cavity", "inferior_meatus", "middle_meatus", "choana", "nostril")
"""Air labels of one side whose union is the cavity the frame is fitted to."""

HANDEDNESS: dict[str, float] = {"left": -1.0, "right": +1.0}
"""Sign ``s`` in ``RF = s · (EN × LS)``: floor = LS × EN on the left, EN × LS on the right."""


@dataclass(frozen=True)
class CavityFrame:
    """One nasal cavity's ellipsoid frame with labelled, signed axes.

    Attributes
    ----------
    side : {"left", "right"}
    center_mm : ndarray, shape (3,)
        Ellipsoid centre μ (world mm).
    axes : ndarray, shape (3, 3)
        Rows are the unit axes EN (entry → nasopharynx), LS (lateral →
        septal), RF (roof → floor) in world coordinates.
    radii_mm : ndarray, shape (3,)
        Semi-axis lengths along EN, LS, RF.
    """

    side: Side
    center_mm: np.ndarray
    axes: np.ndarray
    radii_mm: np.ndarray

    def axis(self, name: str) -> np.ndarray:
        """Unit world direction of a labelled axis (``"EN"``, ``"LS"``, ``"RF"``), shape (3,)."""
        return self.axes[self._index(name)]

    def radius_mm(self, name: str) -> float:
        """Semi-axis length along a labelled axis."""
        return float(self.radii_mm[self._index(name)])

    def direction(self, direction: str) -> np.ndarray:
        """Unit world vector of a named direction (``"floor"``, ``"septal"``, ...), shape (3,)."""
        from endonav.scene.buckets import DIRECTIONS

        if direction not in DIRECTIONS:
            raise EndoNavError(f"unknown direction {direction!r}; expected one of {', '.join(DIRECTIONS)}")
        axis, sign = DIRECTIONS[direction]
        return sign * self.axis(axis)

    def normalized(self, p_mm: np.ndarray) -> np.ndarray:
        """Signed normalized cavity coordinates (EN, LS, RF) of world points.

        Parameters
        ----------
        p_mm : ndarray, shape (N, 3) or (3,)

        Returns
        -------
        ndarray, shape (N, 3)
            ``((p − μ) · a_k) / r_k``: ±1 are the ellipsoid's ends.
        """
        p = np.atleast_2d(np.asarray(p_mm, dtype=float))
        return ((p - self.center_mm) @ self.axes.T) / self.radii_mm

    def point_mm(self, normalized: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`normalized`: world points (N, 3) from normalized (N, 3)."""
        u = np.atleast_2d(np.asarray(normalized, dtype=float))
        return self.center_mm + (u * self.radii_mm) @ self.axes

    @staticmethod
    def _index(name: str) -> int:
        if name not in AXIS_NAMES:
            raise EndoNavError(f"unknown cavity axis {name!r}; expected EN, LS or RF")
        return AXIS_NAMES.index(name)

    def to_json(self) -> dict:
        return {
            "center_mm": [float(v) for v in self.center_mm],
            "axes": {k: [float(v) for v in self.axes[i]] for i, k in enumerate(AXIS_NAMES)},
            "radii_mm": {k: float(self.radii_mm[i]) for i, k in enumerate(AXIS_NAMES)},
        }

    @staticmethod
    def from_json(side: Side, d: dict) -> "CavityFrame":
        try:
            center = np.asarray(d["center_mm"], dtype=float).reshape(3)
            axes = np.array([d["axes"][k] for k in AXIS_NAMES], dtype=float).reshape(3, 3)
            radii = np.array([d["radii_mm"][k] for k in AXIS_NAMES], dtype=float)
        except (KeyError, TypeError, ValueError) as exc:
            raise EndoNavError(
                f"{side} cavity frame is malformed ({exc}); expected center_mm [3], axes and radii_mm keyed EN, LS, RF"
            ) from None
        return CavityFrame(side, center, axes, radii)


def region_moments(anatomy, structures: tuple[str, ...], side: Side | None,
                   moments: dict[int, VoxelMoments]) -> VoxelMoments | None:
    """Summed moments of the labels of some structures on one side (None if none is present)."""
    total = None
    for e in anatomy.label_table:
        if e.structure in structures and e.side == side and e.id in moments:
            total = moments[e.id] if total is None else total + moments[e.id]
    return total


def _centroid(anatomy, structure: str, side: Side | None, moments) -> np.ndarray | None:
    m = region_moments(anatomy, (structure,), side, moments)
    return None if m is None else m.ellipsoid(anatomy.affine).center_mm


def _closest_point(anatomy, structure: str, side: Side | None, to_mm: np.ndarray) -> np.ndarray | None:
    """Nearest surface vertex of a structure to a point (None when the structure is absent)."""
    if not anatomy.has(structure, side):
        return None
    key = anatomy.entry(structure, side).key
    mesh = anatomy.meshes.get(key)
    if mesh is not None and len(mesh.vertices):
        v = np.asarray(mesh.vertices)
    else:
        v = anatomy.voxel_to_world(np.argwhere(anatomy.mask(structure, side)))
    return v[np.argmin(np.linalg.norm(v - to_mm, axis=1))]


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n < 1e-9:
        raise EndoNavError("degenerate cavity landmarks: two reference points coincide")
    return v / n


def reference_directions(anatomy, side: Side, ellipsoid: Ellipsoid, moments, others: dict[str, Ellipsoid]) -> np.ndarray:
    """Anatomy-derived unit references for EN, LS, RF of one cavity, rows of shape (3, 3).

    See the module docstring for the landmarks and their fallbacks. The rows
    are orthonormal (EN, then LS orthogonalized against it, then RF by
    handedness).
    """
    mu = ellipsoid.center_mm
    entry = None
    if side in anatomy.nostrils:
        entry = np.asarray(anatomy.nostrils[side].center_mm, dtype=float)
    if entry is None:
        entry = _centroid(anatomy, "nostril", side, moments)
    back = _centroid(anatomy, "choana", side, moments)
    if back is None:
        back = _centroid(anatomy, "nasopharynx", None, moments)
    if entry is not None and back is not None:
        en = back - entry
    elif back is not None:
        en = back - mu
    elif entry is not None:
        en = mu - entry
    else:
        # Last resort (no nostril, choana or nasopharynx labelled): the longest
        # axis, signed posterior in RAS. Only here does a world axis enter.
        en = ellipsoid.axes[0] * (-1.0 if ellipsoid.axes[0][1] > 0 else 1.0)
    e = _unit(en)

    septum_pt = _closest_point(anatomy, "septum", None, mu)
    if septum_pt is not None:
        ls = septum_pt - mu
    elif other_side(side) in others:
        ls = others[other_side(side)].center_mm - mu
    else:
        # Last resort (one cavity, no septum): RAS x, toward the midline.
        ls = np.array([1.0, 0.0, 0.0]) if side == "left" else np.array([-1.0, 0.0, 0.0])
    ls = ls - (ls @ e) * e
    l = _unit(ls)
    f = HANDEDNESS[side] * np.cross(e, l)
    return np.stack([e, l, f])


def label_axes(ellipsoid: Ellipsoid, references: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Name and sign the principal axes by matching them to reference directions.

    Parameters
    ----------
    ellipsoid : Ellipsoid
    references : ndarray, shape (3, 3)
        Unit reference directions for EN, LS, RF (rows).

    Returns
    -------
    axes : ndarray, shape (3, 3)
        Principal axes reordered to EN, LS, RF, each signed to agree with its reference.
    radii_mm : ndarray, shape (3,)
    """
    cos = np.abs(references @ ellipsoid.axes.T)  # [reference, principal]
    best = max(itertools.permutations(range(3)), key=lambda p: sum(cos[k, p[k]] for k in range(3)))
    axes = ellipsoid.axes[list(best)].copy()
    signs = np.sign(np.sum(axes * references, axis=1))
    signs[signs == 0] = 1.0
    return axes * signs[:, None], ellipsoid.radii_mm[list(best)].copy()


def cavity_ellipsoids(anatomy, moments: dict[int, VoxelMoments] | None = None) -> dict[str, Ellipsoid]:
    """Ellipsoid of each side's cavity region (sides without a nasal cavity label are left out)."""
    moments = label_moments(anatomy.labels) if moments is None else moments
    out = {}
    for side in SIDES:
        if not anatomy.has("nasal_cavity", side):
            continue
        m = region_moments(anatomy, CAVITY_STRUCTURES, side, moments)
        if m is not None and m.count > 0:
            out[side] = m.ellipsoid(anatomy.affine)
    return out


def cavity_frames(anatomy, moments: dict[int, VoxelMoments] | None = None) -> dict[str, CavityFrame]:
    """The labelled frame of each nasal cavity present.

    Parameters
    ----------
    anatomy : Anatomy
    moments : dict, optional
        Per-label voxel moments from :func:`endonav.scene.ellipsoid.label_moments`
        (computed here when not given).

    Returns
    -------
    dict of side -> CavityFrame

    Raises
    ------
    EndoNavError
        When the anatomy has no nasal cavity label at all.
    """
    moments = label_moments(anatomy.labels) if moments is None else moments
    ells = cavity_ellipsoids(anatomy, moments)
    if not ells:
        raise EndoNavError(
            "this anatomy has no nasal cavity; the scene graph needs nasal_cavity_left and/or nasal_cavity_right"
        )
    frames = {}
    for side, ell in ells.items():
        refs = reference_directions(anatomy, side, ell, moments, ells)
        axes, radii = label_axes(ell, refs)
        frames[side] = CavityFrame(side, ell.center_mm, axes, radii)
    return frames
