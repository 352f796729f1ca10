"""The seeded sinonasal phantom: a realistic adult nose built from smooth implicit shapes.

No public CT of the nose has its turbinates labelled, so the built-in head is
generated. Each seed draws a :class:`PhantomParams` inside adult population
ranges (``/work/shared/reference/anatomy.md``); :func:`generate_phantom` turns
the parameters into a label volume by evaluating smooth profiles (swept along
the anterior–posterior axis), ellipses, superellipsoids and smooth maxima on
the voxel grid with numpy. Same seed → bit-identical head.

Frame (RAS mm)
--------------
* ``x``: patient right; the midsagittal plane is ``x = 0``, the left cavity at ``x < 0``.
* ``y``: anterior. ``y = 0`` is the coronal plane through the nostril centres;
  the nasopharynx is posterior (``y ≈ −85 … −115``). Depth from the nostrils
  is ``d = −y``.
* ``z``: superior. ``z = 0`` is the nasal floor (hard palate level).
* The face is a plane through the nostril centres whose outward normal points
  anterior and tilted inferiorly by ``face_tilt_deg``; in front of it lies a
  slab of outside air (labels 19/20, split at ``x = 0``) at least 20 mm deep,
  so the scope can start outside the nostril.

Anatomy
-------
Per side: vestibule (the nostril label) → nasal valve → a tall narrow cavity,
wide at the floor, narrowing above the middle turbinate to the olfactory
cleft under the roof, with the septum (thin, optionally deviated in a smooth
bow to one side) as medial wall. On the lateral wall hang the inferior
turbinate (a scroll attached along its upper edge and leaning 30° so its
free medial part hangs lower: bulbous medially, its lower edge curled
laterally over the inferior meatus, blunt head, tapering tail) and the middle
turbinate (a vertical lamina from the skull base with a rounded lower edge
curling laterally, heights decreasing posteriorly, its posterior half joined
to the lateral wall by the basal lamella), with the middle meatus as the
slot lateral to and under it (its label includes the 5 mm entrance in front of
the turbinate head; behind the basal lamella only its lower 3.5 mm stay
open). Posteriorly each cavity opens through its
choana into the shared nasopharynx (a rounded box), whose lateral walls carry
the Eustachian tube orifice (a pit) in a raised torus tubarius (a ridge,
steep in front of the orifice, sloping back), with the fossa of Rosenmüller
behind it. The straight floor passage from each nostril
centre to the centroid of its choana is kept clear within 3.6 mm of the line
(a 4 mm 0° scope passes there in real noses): where a hypertrophic inferior
turbinate would reach into it, its underside is grooved, and a low septal bow
is held back from it (rising with at most 45° above it, so the septum never
overhangs and stays whole).

Parameters (each seed draws them uniformly in these ranges)
------------------------------------------------------------
Per-side parameters are (left, right) pairs.

=============================  ===============  ==========================================================
parameter                      range            meaning
=============================  ===============  ==========================================================
``nostril_to_np_wall_mm``      88 – 110         nostril sill to posterior nasopharyngeal wall along the floor
``cavity_height_mm``           44 – 55          nasal floor to olfactory roof
``vestibule_length_mm``        9 – 13           nostril plane to nasal valve (depth)
``valve_to_it_mm``             14 – 19          nasal valve to inferior turbinate head
``it_length_mm``               40 – 50          inferior turbinate length (shortened to end before the choana)
``it_center_height_mm``        16 – 18          height of the inferior turbinate axis above the floor
``it_height_mm``               10.5 – 13        inferior turbinate vertical size (head +6 %, tail −24 %)
``it_hypertrophy``             0.80 – 1.00      per side; scales the transverse widths 12.4 / 13.4 / 11.9 mm
``lateral_wall_mm``            17 – 19.5        per side; midline to lateral wall at inferior turbinate level
``aperture_half_width_mm``     11 – 12.5        per side; half of the piriform aperture width
``mt_offset_mm``               14 – 20          nasal valve to middle turbinate head
``mt_length_mm``               17 – 25          middle turbinate length
``mt_bottom_mm``               26 – 28.5        height of the middle turbinate's free lower edge
``mt_height_scale``            0.85 – 1.10      scales the heights 13.1 / 9.7 / 6.1 mm (anterior / middle / posterior third)
``mt_thickness_mm``            3.0 – 4.5        middle turbinate thickness (bone and mucosa)
``mm_gap_scale``               0.90 – 1.05      per side; scales the middle meatus gap 2.3 / 3.0 / 4.4 mm
``cleft_width_mm``             3.5 – 5.0        olfactory cleft width (septum to middle turbinate)
``septum_half_thickness_mm``   1.0 – 1.5        half the septal thickness (cartilage and mucosa)
``septal_swell_mm``            0.3 – 1.2        extra half-thickness of the anterosuperior septal swell body
``septal_deviation_deg``       0 – 12           bow angle (crista galli to the most deviated point)
``deviation_side``             left / right     side the septum bows into (that cavity narrows)
``deviation_height_mm``        14 – 22          height of the most deviated point above the floor
``deviation_depth_frac``       0.35 – 0.65      its depth, as a fraction of the nostril-to-choana length
``choana_width_mm``            10 – 12.5        per side (kept inside the nasopharynx width)
``choana_height_mm``           19 – 24          (kept at most the nasopharynx height + 2 mm)
``np_depth_mm``                18 – 26          nasopharynx depth (choana to posterior wall)
``np_height_mm``               16 – 23          nasopharynx height
``np_width_mm``                22 – 29          nasopharynx width
``face_tilt_deg``              20 – 30          inferior tilt of the nostril plane's outward normal
``nostril_separation_mm``      13 – 17          distance between the nostril centres
``nostril_width_mm``           7.5 – 10         per side; nostril short axis (mediolateral)
``nostril_length_mm``          11 – 16          per side; nostril long axis
=============================  ===============  ==========================================================

The concave side of a deviated septum gets a compensatory turbinate
hypertrophy (+0.05 per 12° of deviation); on the convex side the turbinates
keep a common meatus of at least 1.8 mm (inferior) and 2 mm (middle).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from endonav.anatomy.meshing import label_meshes
from endonav.anatomy.model import Anatomy, LabelEntry, Nostril
from endonav.anatomy.ontology import Side
from endonav.errors import EndoNavError

# ----------------------------------------------------------------------------- label table
LABEL_TABLE: tuple[LabelEntry, ...] = (
    LabelEntry(1, "nasal_cavity", "left", "air"),
    LabelEntry(2, "nasal_cavity", "right", "air"),
    LabelEntry(3, "septum", None, "tissue"),
    LabelEntry(4, "inferior_turbinate", "left", "tissue"),
    LabelEntry(5, "inferior_turbinate", "right", "tissue"),
    LabelEntry(6, "middle_turbinate", "left", "tissue"),
    LabelEntry(7, "middle_turbinate", "right", "tissue"),
    LabelEntry(8, "inferior_meatus", "left", "air"),
    LabelEntry(9, "inferior_meatus", "right", "air"),
    LabelEntry(10, "middle_meatus", "left", "air"),
    LabelEntry(11, "middle_meatus", "right", "air"),
    LabelEntry(12, "nasopharynx", None, "air"),
    LabelEntry(13, "eustachian_tube", "left", "tissue"),
    LabelEntry(14, "eustachian_tube", "right", "tissue"),
    LabelEntry(15, "choana", "left", "air"),
    LabelEntry(16, "choana", "right", "air"),
    LabelEntry(17, "nostril", "left", "air"),
    LabelEntry(18, "nostril", "right", "air"),
    LabelEntry(19, "exterior", "left", "air"),
    LabelEntry(20, "exterior", "right", "air"),
)
_ID = {(e.structure, e.side): e.id for e in LABEL_TABLE}
_SIDE_SIGN = {"left": -1.0, "right": 1.0}

#: World extent of the phantom volume, mm: x, y, z (min, max).
VOLUME_EXTENT_MM = ((-28.0, 28.0), (-121.0, 24.0), (-8.0, 68.0))

#: Radius around the straight nostril → choana line kept free of turbinate tissue (mm).
FLOOR_PASSAGE_RADIUS_MM = 3.6

# Reference shapes (anatomy.md): inferior turbinate transverse width, middle turbinate
# heights and middle meatus gap at the anterior / middle / posterior third.
IT_WIDTHS_MM = (12.4, 13.4, 11.9)
MT_HEIGHTS_MM = (13.1, 9.7, 6.1)
MM_GAPS_MM = (2.3, 3.0, 4.4)

#: Lean of the inferior turbinate's cross-section (its free medial part lower than the attachment), degrees.
IT_TILT_DEG = 30.0
#: Vertical semi-axis of the leaning cross-section / half the turbinate height (keeps its height about
#: ``it_height_mm``: 2–5 % less).
IT_MINOR_SCALE = 0.85
#: Height of the middle meatus left under the posterior middle turbinate, behind its basal lamella (mm).
MT_FREE_EDGE_MM = 3.5
#: Posterior semi-axis of the torus tubarius (its anterior one is 4.5 mm), mm.
TORUS_BACK_MM = 8.0

# (low, high) of every drawn parameter; per-side ones are drawn once per side.
PARAM_RANGES: dict[str, tuple[float, float]] = {
    "nostril_to_np_wall_mm": (88.0, 110.0),
    "cavity_height_mm": (44.0, 55.0),
    "vestibule_length_mm": (9.0, 13.0),
    "valve_to_it_mm": (14.0, 19.0),
    "it_length_mm": (40.0, 50.0),
    "it_center_height_mm": (16.0, 18.0),
    "it_height_mm": (10.5, 13.0),
    "it_hypertrophy": (0.80, 1.0),
    "lateral_wall_mm": (17.0, 19.5),
    "aperture_half_width_mm": (11.0, 12.5),
    "mt_offset_mm": (14.0, 20.0),
    "mt_length_mm": (17.0, 25.0),
    "mt_bottom_mm": (26.0, 28.5),
    "mt_height_scale": (0.85, 1.10),
    "mt_thickness_mm": (3.0, 4.5),
    "mm_gap_scale": (0.90, 1.05),
    "cleft_width_mm": (3.5, 5.0),
    "septum_half_thickness_mm": (1.0, 1.5),
    "septal_swell_mm": (0.3, 1.2),
    "septal_deviation_deg": (0.0, 12.0),
    "deviation_height_mm": (14.0, 22.0),
    "deviation_depth_frac": (0.35, 0.65),
    "choana_width_mm": (10.0, 12.5),
    "choana_height_mm": (19.0, 24.0),
    "np_depth_mm": (18.0, 26.0),
    "np_height_mm": (16.0, 23.0),
    "np_width_mm": (22.0, 29.0),
    "face_tilt_deg": (20.0, 30.0),
    "nostril_separation_mm": (13.0, 17.0),
    "nostril_width_mm": (7.5, 10.0),
    "nostril_length_mm": (11.0, 16.0),
}
PER_SIDE = ("it_hypertrophy", "lateral_wall_mm", "aperture_half_width_mm", "mm_gap_scale",
            "nostril_width_mm", "nostril_length_mm")


def _mid(name: str) -> float:
    lo, hi = PARAM_RANGES[name]
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class PhantomParams:
    """Every parameter of one phantom head (see the module docstring for meanings and ranges).

    Per-side values are ``(left, right)`` tuples. The defaults are the middle
    of each range with a straight septum.
    """

    nostril_to_np_wall_mm: float = _mid("nostril_to_np_wall_mm")
    cavity_height_mm: float = _mid("cavity_height_mm")
    vestibule_length_mm: float = _mid("vestibule_length_mm")
    valve_to_it_mm: float = _mid("valve_to_it_mm")
    it_length_mm: float = _mid("it_length_mm")
    it_center_height_mm: float = _mid("it_center_height_mm")
    it_height_mm: float = _mid("it_height_mm")
    it_hypertrophy: tuple[float, float] = (0.9, 0.9)
    lateral_wall_mm: tuple[float, float] = (18.2, 18.2)
    aperture_half_width_mm: tuple[float, float] = (11.8, 11.8)
    mt_offset_mm: float = _mid("mt_offset_mm")
    mt_length_mm: float = _mid("mt_length_mm")
    mt_bottom_mm: float = _mid("mt_bottom_mm")
    mt_height_scale: float = 1.0
    mt_thickness_mm: float = _mid("mt_thickness_mm")
    mm_gap_scale: tuple[float, float] = (1.0, 1.0)
    cleft_width_mm: float = _mid("cleft_width_mm")
    septum_half_thickness_mm: float = _mid("septum_half_thickness_mm")
    septal_swell_mm: float = _mid("septal_swell_mm")
    septal_deviation_deg: float = 0.0
    deviation_side: str = "left"
    deviation_height_mm: float = _mid("deviation_height_mm")
    deviation_depth_frac: float = 0.5
    choana_width_mm: float = _mid("choana_width_mm")
    choana_height_mm: float = _mid("choana_height_mm")
    np_depth_mm: float = _mid("np_depth_mm")
    np_height_mm: float = _mid("np_height_mm")
    np_width_mm: float = _mid("np_width_mm")
    face_tilt_deg: float = _mid("face_tilt_deg")
    nostril_separation_mm: float = _mid("nostril_separation_mm")
    nostril_width_mm: tuple[float, float] = (8.8, 8.8)
    nostril_length_mm: tuple[float, float] = (13.5, 13.5)

    @staticmethod
    def sample(seed: int) -> "PhantomParams":
        """Draw a head's parameters from the population ranges (deterministic in ``seed``)."""
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise EndoNavError(f"phantom seed must be a non-negative integer, got {seed!r}")
        rng = np.random.default_rng([int(seed), 0x5EED])
        values: dict = {}
        for name, (lo, hi) in PARAM_RANGES.items():
            if name in PER_SIDE:
                values[name] = tuple(float(v) for v in rng.uniform(lo, hi, size=2))
            else:
                values[name] = float(rng.uniform(lo, hi))
        values["deviation_side"] = "left" if rng.random() < 0.5 else "right"
        # Compensatory hypertrophy of the turbinates on the concave side of a deviation.
        concave = 1 if values["deviation_side"] == "left" else 0
        hyp = list(values["it_hypertrophy"])
        hyp[concave] = min(hyp[concave] + 0.05 * values["septal_deviation_deg"] / 12.0, 1.02)
        values["it_hypertrophy"] = tuple(hyp)
        return PhantomParams(**values)

    def to_json(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    @staticmethod
    def from_json(d: dict) -> "PhantomParams":
        names = {f.name for f in dataclasses.fields(PhantomParams)}
        unknown = set(d) - names
        if unknown:
            raise EndoNavError(f"unknown phantom parameter(s) {sorted(unknown)}; expected some of {sorted(names)}")
        return PhantomParams(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})


# ----------------------------------------------------------------------------- smooth primitives
def _smax(a, b, k: float):
    """Polynomial smooth maximum of two implicit functions (rounds the intersection edge by ~k mm)."""
    h = np.clip(0.5 - 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h + k * h * (1.0 - h)


def _sigmoid(u):
    return 0.5 * (1.0 + np.tanh(u))


def _profile(d_mm: np.ndarray, knots: list[tuple[float, float]], smooth_mm: float, voxel_mm: float) -> np.ndarray:
    """A smooth 1-D profile along depth: piecewise-linear through ``knots`` then Gaussian-smoothed."""
    knots = sorted(knots)
    xs = np.array([k[0] for k in knots])
    ys = np.array([k[1] for k in knots])
    v = np.interp(d_mm, xs, ys)
    if smooth_mm > 0:
        # d_mm decreases with the array index (y increases); smoothing is symmetric so order does not matter.
        v = ndimage.gaussian_filter1d(v, smooth_mm / voxel_mm, mode="nearest")
    return v


def _ellipse_f(u, v, a, b):
    """Approximate signed distance (mm, < 0 inside) to an axis-aligned ellipse with semi-axes a, b."""
    r = np.sqrt((u / a) ** 2 + (v / b) ** 2)
    return (r - 1.0) * np.minimum(a, b)


# ----------------------------------------------------------------------------- geometry
@dataclass
class _Design:
    """Derived design quantities of one head (mm, depth ``d = −y``), shared by the builders."""

    p: PhantomParams
    voxel_mm: float
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    d: np.ndarray
    d_valve: float = 0.0
    d_choana: float = 0.0
    d_post: float = 0.0
    d_it0: float = 0.0
    d_mt0: float = 0.0
    d_mt1: float = 0.0
    face_point: np.ndarray = field(default_factory=lambda: np.zeros(3))
    face_normal: np.ndarray = field(default_factory=lambda: np.zeros(3))
    face_up: np.ndarray = field(default_factory=lambda: np.zeros(3))
    roof: np.ndarray | None = None  # (ny,)
    deviation: np.ndarray | None = None  # (ny, nz): septum mid-surface x
    half_thickness: np.ndarray | None = None  # (ny, nz)


def _design(p: PhantomParams, voxel_mm: float) -> _Design:
    (x0, x1), (y0, y1), (z0, z1) = VOLUME_EXTENT_MM
    x = np.arange(int(round((x1 - x0) / voxel_mm)) + 1) * voxel_mm + x0
    y = np.arange(int(round((y1 - y0) / voxel_mm)) + 1) * voxel_mm + y0
    z = np.arange(int(round((z1 - z0) / voxel_mm)) + 1) * voxel_mm + z0
    g = _Design(p, voxel_mm, x, y, z, -y)
    tilt = math.radians(p.face_tilt_deg)
    g.face_normal = np.array([0.0, math.cos(tilt), -math.sin(tilt)])
    g.face_up = np.array([0.0, math.sin(tilt), math.cos(tilt)])
    mean_len = 0.5 * sum(p.nostril_length_mm)
    z_ref = 0.5 + 0.5 * mean_len * math.cos(tilt)
    g.face_point = np.array([0.0, 0.0, z_ref])
    d_sill = 0.5 * mean_len * math.sin(tilt)
    g.d_valve = p.vestibule_length_mm
    g.d_post = p.nostril_to_np_wall_mm + d_sill
    g.d_choana = g.d_post - p.np_depth_mm
    g.d_it0 = g.d_valve + p.valve_to_it_mm
    g.d_mt0 = g.d_valve + p.mt_offset_mm
    g.d_mt1 = g.d_mt0 + p.mt_length_mm
    H = p.cavity_height_mm
    ch_h = min(p.choana_height_mm, p.np_height_mm + 2.0)
    g.roof = _profile(g.d, [(-5.0, 12.0), (g.d_valve - 1.0, 16.0), (g.d_valve + 6.0, 0.72 * H),
                            (g.d_mt0 + 4.0, H), (g.d_mt1 + 4.0, H), (g.d_choana - 7.0, ch_h + 5.0),
                            (g.d_choana, ch_h), (g.d_choana + 10.0, ch_h)], 3.0, voxel_mm)
    # Septum: mid-surface x = deviation(d, z), half-thickness(d, z).
    D = g.d[:, None]
    Z = g.z[None, :]
    d_dev = g.d_valve + p.deviation_depth_frac * (g.d_choana - g.d_valve)
    z_dev = p.deviation_height_mm
    # Bow amplitude per coronal slice: the angle seen from the septum's top is the deviation angle
    # at the most deviated slice and smaller elsewhere.
    amp = math.tan(math.radians(p.septal_deviation_deg)) * np.maximum(g.roof[:, None] - 1.0 - z_dev, 0.0)
    sigma_z = np.where(Z < z_dev, 5.5, 10.0)
    sigma_d = 0.2 * (g.d_choana - g.d_valve)
    bow = np.exp(-0.5 * ((D - d_dev) / sigma_d) ** 2) * np.exp(-0.5 * ((Z - z_dev) / sigma_z) ** 2)
    deviation = _SIDE_SIGN[p.deviation_side] * amp * bow
    swell = p.septal_swell_mm * np.exp(-0.5 * (((D - (g.d_valve + 16.0)) / 8.0) ** 2 + ((Z - 0.6 * H) / 7.0) ** 2))
    g.half_thickness = (p.septum_half_thickness_mm + swell).astype(np.float32)
    # A low bow must not close the floor passage: clamp it (smoothly) clear of the nostril → choana line.
    ch_w = _choana_width(g)
    for side in ("left", "right"):
        s = _SIDE_SIGN[side]
        c = _nostril_geometry(g, side)[0]
        d1 = g.d_choana - 2.0
        t = np.clip((D - (-c[1])) / (d1 + c[1]), 0.0, 1.0)
        ell_line = s * c[0] + t * (p.septum_half_thickness_mm + 0.5 * ch_w - s * c[0])
        z_line = c[2] + t * (0.5 * ch_h - c[2])
        dz = np.maximum(np.abs(Z - z_line) - 1.5, 0.0)
        r = FLOOR_PASSAGE_RADIUS_MM
        # Inside the circle of radius r round the line, rising with slope ≤ 1 above it (no overhang).
        clearance = np.where(dz < r, -r + dz * dz / (2.0 * r), dz - 1.5 * r)
        limit = ell_line + clearance - g.half_thickness  # allowed s·deviation
        sd = s * deviation
        sd = -_smax(-sd, -limit, 1.0)  # smooth min(sd, limit)
        deviation = s * sd
    g.deviation = deviation.astype(np.float32)
    return g


def _nostril_geometry(g: _Design, side: Side):
    """Centre, axes (u, v) and semi-axes of one nostril ellipse in the face plane."""
    p = g.p
    i = 0 if side == "left" else 1
    s = _SIDE_SIGN[side]
    w, h = p.nostril_width_mm[i], p.nostril_length_mm[i]
    lat = max(0.5 * p.nostril_separation_mm, p.septum_half_thickness_mm + 0.5 * w + 1.3)
    tilt = math.radians(p.face_tilt_deg)
    z_c = 0.5 + 0.5 * h * math.cos(tilt)
    # Keep the centre on the face plane: (c - face_point) · n = 0.
    y_c = (z_c - g.face_point[2]) * math.tan(tilt)
    center = np.array([s * lat, y_c, z_c])
    u = np.array([1.0, 0.0, 0.0])
    return center, u, g.face_up.copy(), 0.5 * w, 0.5 * h


def _choana_width(g: _Design) -> float:
    p = g.p
    return min(p.choana_width_mm, 0.5 * p.np_width_mm - 1.0 - p.septum_half_thickness_mm)


def _segment_distance(px, py, pz, a: np.ndarray, b: np.ndarray):
    """Distance from grid points to the segment a–b (broadcast arrays)."""
    ab = b - a
    t = ((px - a[0]) * ab[0] + (py - a[1]) * ab[1] + (pz - a[2]) * ab[2]) / float(ab @ ab)
    t = np.clip(t, 0.0, 1.0)
    return np.sqrt((px - a[0] - t * ab[0]) ** 2 + (py - a[1] - t * ab[1]) ** 2 + (pz - a[2] - t * ab[2]) ** 2)


def _block(lo_hi, coords):
    """Index slice of a sorted coordinate array covering [lo, hi]."""
    lo, hi = lo_hi
    inside = np.flatnonzero((coords >= lo) & (coords <= hi))  # works for descending depth too
    if len(inside) == 0:
        return slice(0, 0)
    return slice(int(inside.min()), int(inside.max()) + 1)


@dataclass
class _Side:
    """Masks of one side, on the block ``xs`` (a tuple of three slices) of the grid."""

    xs: tuple
    air: np.ndarray  # bool, block shape: cavity + vestibule air, turbinates removed
    it: np.ndarray  # bool: inferior turbinate tissue (labelled part)
    mt: np.ndarray  # bool: middle turbinate tissue (labelled part)
    im_region: np.ndarray  # bool: where air is inferior meatus
    mm_region: np.ndarray  # bool: where air is middle meatus


def _build_side(g: _Design, side: Side, np_front: np.ndarray) -> _Side:
    p = g.p
    i_side = 0 if side == "left" else 1
    s = _SIDE_SIGN[side]
    v = g.voxel_mm
    xs = np.flatnonzero(s * g.x >= -10.0)
    xs = slice(int(xs.min()), int(xs.max()) + 1)
    ell = (s * g.x[xs])[:, None, None].astype(np.float32)  # lateral distance from the midline
    Xw = g.x[xs][:, None, None].astype(np.float32)

    # --- septal surface (lateral coordinate of this side's septal mucosa), (ny, nz)
    sept = (s * g.deviation + g.half_thickness).astype(np.float32)
    mt_z = (g.z >= p.mt_bottom_mm - 1.0) & (g.z <= p.mt_bottom_mm + 14.0)
    it_top = p.it_center_height_mm + 0.5 * p.it_height_mm
    it_z = (g.z >= p.it_center_height_mm - 0.5 * p.it_height_mm) & (g.z <= it_top)
    sept_mt = sept[:, mt_z].max(axis=1)
    sept_it = sept[:, it_z].max(axis=1)

    # --- 1-D profiles along depth
    d = g.d
    ch_w = _choana_width(g)
    ell_ch = p.septum_half_thickness_mm + ch_w
    d_it1 = min(g.d_it0 + p.it_length_mm, g.d_choana - 3.0)
    in_it_range = (g.d >= g.d_it0) & (g.d <= d_it1)
    # On the convex side of a deviation the lateral wall gives way so the turbinate keeps >= 9 mm width.
    W_it = max(p.lateral_wall_mm[i_side], float(sept_it[in_it_range].max()) + 1.8 + 9.6)
    ap = p.aperture_half_width_mm[i_side]
    d_it1 = min(g.d_it0 + p.it_length_mm, g.d_choana - 3.0)
    W_lo = _profile(d, [(-5.0, ap - 3.0), (g.d_valve - 1.0, ap - 1.5), (g.d_valve + 4.0, ap),
                        (g.d_it0 + 7.0, W_it), (d_it1 - 8.0, W_it), (g.d_choana - 2.0, ell_ch),
                        (g.d_choana + 10.0, ell_ch)], 3.0, v)
    ell_m = np.maximum(p.septum_half_thickness_mm + p.cleft_width_mm, sept_mt + 2.0)  # MT medial surface
    ell_m = ndimage.gaussian_filter1d(ell_m, 2.0 / v, mode="nearest")
    t_mt = (d - g.d_mt0) / (g.d_mt1 - g.d_mt0)
    gap = np.interp(t_mt, [1 / 6, 0.5, 5 / 6], [gg * p.mm_gap_scale[i_side] for gg in MM_GAPS_MM])
    gap = np.clip(gap, 2.1, 4.6)
    W_mt = np.minimum(ell_m + p.mt_thickness_mm + gap, W_lo)
    mt_h = np.interp(t_mt, [1 / 6, 0.5, 5 / 6], [hh * p.mt_height_scale for hh in MT_HEIGHTS_MM])
    # The labelled turbinate reaches ~1 mm into its skull-base attachment: heights are its full extent.
    z_mt_top = ndimage.gaussian_filter1d(p.mt_bottom_mm + mt_h - 0.8, 1.0 / v, mode="nearest")
    z_tr = it_top - 1.5  # the lateral wall meets the inferior turbinate's upper edge (its attachment)

    # Work on the block that can hold this cavity (much smaller than the volume).
    ysl = _block((-4.0, g.d_choana + 1.0), g.d)
    zsl = _block((-3.0, p.cavity_height_mm + 4.0), g.z)
    d, zv, yv = g.d[ysl], g.z[zsl], g.y[ysl]
    W_lo, W_mt, ell_m, z_mt_top, sept_it = (a[ysl] for a in (W_lo, W_mt, ell_m, z_mt_top, sept_it))
    t_mt = (d - g.d_mt0) / (g.d_mt1 - g.d_mt0)
    sept = np.ascontiguousarray(sept[ysl][:, zsl])
    roof = g.roof[ysl]
    D = d[None, :, None].astype(np.float32)
    Z = zv[None, None, :].astype(np.float32)
    Y = yv[None, :, None].astype(np.float32)
    W_lo3, W_mt3, ell_m3 = (a[None, :, None].astype(np.float32) for a in (W_lo, W_mt, ell_m))
    z_top3 = z_mt_top[None, :, None].astype(np.float32)
    # Lateral wall: wide at the floor, stepping in at the middle meatus, then the olfactory cleft.
    # The middle turbinate's lamina curls laterally towards its free edge, and the middle meatus with it.
    curl3 = _mt_curl(Z, z_top3, p.mt_bottom_mm)
    W_mtc = W_mt3 + curl3
    # Posteriorly the turbinate's basal lamella joins the lateral wall: from 35 % to 70 % of its length
    # the attachment comes down, and behind that the meatus keeps only its lower 3.5 mm.
    u_att = np.clip((t_mt - 0.35) / 0.35, 0.0, 1.0)[None, :, None].astype(np.float32)
    z_att = z_top3 + u_att * ((p.mt_bottom_mm + MT_FREE_EDGE_MM) - z_top3)
    W_att = ell_m3 + curl3 + p.mt_thickness_mm - 0.3  # just inside the turbinate: no slit is left
    W_mtc = W_mtc + (W_att - W_mtc) * _sigmoid((Z - z_att) / 0.7) * (u_att > 0)
    ell_lat = W_lo3 + (W_mtc - W_lo3) * _sigmoid((Z - z_tr) / 1.5) + (ell_m3 - W_mtc) * _sigmoid((Z - z_top3) / 0.7)
    # The lower lateral wall bulges (maxillary wall) above a well-rounded inferior meatus floor.
    ell_lat = ell_lat + 1.2 * np.exp(-0.5 * ((Z - 9.0) / 5.0) ** 2)
    f = _smax(-Z, ell - ell_lat, 5.0)
    f = _smax(f, Z - roof[None, :, None].astype(np.float32), 2.0)
    f = _smax(f, np.float32(g.d_valve) - D, 2.5)
    f = np.maximum(f, D - np.float32(g.d_choana))
    f = np.maximum(f, sept[None] - ell)  # septum: sharp medial wall
    cavity = f < 0
    # The floor passage aims at the centroid of this side's choana (cavity and the front of the nasopharynx).
    ch_mask = (cavity | np_front[xs, ysl, zsl]) & (D >= np.float32(g.d_choana - 4.0))
    ch_idx = np.argwhere(ch_mask)
    ch_c = np.array([g.x[xs][ch_idx[:, 0]].mean(), yv[ch_idx[:, 1]].mean(), zv[ch_idx[:, 2]].mean()])

    # --- vestibule: oblique elliptic cylinder from the nostril towards the choana
    c, u_ax, v_ax, a_w, a_h = _nostril_geometry(g, side)
    axis = (ch_c - c) / np.linalg.norm(ch_c - c)
    n = g.face_normal
    vb = _block((-3.0, g.d_valve + 6.0), d)
    Yb, Zb, Xb = Y[:, vb], Z, Xw
    depth = -((Xb - c[0]) * n[0] + (Yb - c[1]) * n[1] + (Zb - c[2]) * n[2])  # behind the face plane
    along = depth / float(-(axis @ n))
    qx = Xb - (c[0] + along * axis[0])
    qy = Yb - (c[1] + along * axis[1])
    qz = Zb - (c[2] + along * axis[2])
    qu = qx * u_ax[0] + qy * u_ax[1] + qz * u_ax[2]
    qv = qx * v_ax[0] + qy * v_ax[1] + qz * v_ax[2]
    flare = 1.0 + 0.025 * np.clip(depth - 3.0, 0.0, None)  # the vestibule widens a little behind the rim
    fv = _ellipse_f(qu, qv, a_w * flare, a_h * flare)
    fv = np.maximum(fv, -depth - 1.5)  # pokes 1.5 mm out of the face (into the exterior)
    fv = np.maximum(fv, D[:, vb] - np.float32(g.d_valve + 5.0))
    fv = np.maximum(fv, sept[None, vb] - ell)
    vest = np.zeros_like(cavity)
    vest[:, vb] = fv < 0
    # Smoothly join vestibule and cavity (valve).
    join = np.minimum(f[:, vb], fv)
    k = 2.0
    h = np.clip(0.5 + 0.5 * (fv - f[:, vb]) / k, 0.0, 1.0)
    smooth_union = fv + (f[:, vb] - fv) * h - k * h * (1.0 - h)
    smooth_union = np.maximum(smooth_union, sept[None, vb] - ell)
    air = cavity | vest
    air[:, vb] |= (smooth_union < 0) & (join < 2.0)

    p0, p1 = c, ch_c  # floor passage kept clear of turbinates

    # --- inferior turbinate: a scroll swept along depth
    it_len = d_it1 - g.d_it0
    t_it = (d - g.d_it0) / it_len
    w_it = np.interp(t_it, [1 / 6, 0.5, 5 / 6], [ww * p.it_hypertrophy[i_side] for ww in IT_WIDTHS_MM])
    w_it = np.minimum(w_it, W_lo - (sept_it + 1.8))
    env = np.ones_like(t_it)
    head = t_it < 0.12
    env[head] = np.sqrt(np.clip(1.0 - (1.0 - t_it[head] / 0.12) ** 2, 0.0, 1.0))
    tail = t_it > 0.72
    env[tail] = np.sqrt(np.clip(1.0 - ((t_it[tail] - 0.72) / 0.28) ** 2, 0.0, 1.0))
    env[(t_it < 0) | (t_it > 1)] = 0.0
    w_eff = np.maximum(w_it * env, 1e-3)
    # Bulbous head, tapering tail.
    b_eff = np.maximum(0.5 * p.it_height_mm * (1.06 - 0.3 * np.clip(t_it, 0, 1)) * np.sqrt(env), 1e-3)
    ib = _block((g.d_it0 - 1.0, d_it1 + 1.0), d)
    zc = p.it_center_height_mm
    kb = _block((zc - 0.5 * p.it_height_mm - 2.0, zc + 0.5 * p.it_height_mm + 4.0), zv)  # room for the lean
    Wb = W_lo[ib][None, :, None]
    wb = w_eff[ib][None, :, None]
    bb = b_eff[ib][None, :, None]
    El = ell
    Zk = Z[:, :, kb]
    a_body = 0.5 * wb + 1.5
    # The scroll leans on its lateral attachment: the free medial part hangs lower, so its upper
    # surface slopes down medially instead of a flat shelf under the middle turbinate. The lean is
    # shared: the medial edge drops by half of what a turn about the centre would give, the rest
    # raises the cross-section (the inferior meatus under it keeps its height).
    ct, st = np.float32(math.cos(math.radians(IT_TILT_DEG))), np.float32(math.sin(math.radians(IT_TILT_DEG)))
    lat, up = El - (Wb - 0.5 * wb + 1.5), Zk - (zc + 0.5 * a_body * st)
    body = _ellipse_f(ct * lat + st * up, ct * up - st * lat, a_body, IT_MINOR_SCALE * bb)
    # The inferior meatus pocket under the lateral half: the lower edge curls laterally over it.
    pocket = _ellipse_f(El - (Wb + 0.5), Zk - (zc - 0.55 * bb), 0.35 * wb, 0.4 * bb)
    it_f = np.maximum(body, -pocket)
    live = env[ib][None, :, None] > 0
    it_block = (it_f < 0) & live
    passage = _segment_distance(Xw, Y[:, ib], Zk, p0, p1)
    it_block &= passage > FLOOR_PASSAGE_RADIUS_MM
    it_full = np.zeros_like(cavity)
    it_full[:, ib, kb] = it_block

    # --- middle turbinate: lamina hanging from the skull base, rounded lower edge curling laterally
    mb = _block((g.d_mt0 - 1.0, g.d_mt1 + 1.0), d)
    kz = _block((p.mt_bottom_mm - 1.0, float(z_mt_top.max()) + 3.0), zv)
    Dm = D[:, mb]
    Zm = Z[:, :, kz]
    lm = ell_m[mb][None, :, None]
    th = p.mt_thickness_mm
    zb = p.mt_bottom_mm
    ztop = z_mt_top[mb][None, :, None]
    lm = lm + _mt_curl(Zm, ztop, zb)
    plate = np.maximum(np.maximum(lm - ell, ell - (lm + th)), np.maximum(zb + 2.0 - Zm, Zm - (ztop + 1.0)))
    bulb = _ellipse_f(ell - (lm + 0.55 * th), Zm - (zb + 2.2), 0.62 * th, 2.2)
    mt_f = np.minimum(plate, bulb)
    ends = _smax(np.float32(g.d_mt0) - Dm, Dm - np.float32(g.d_mt1), 1.0)
    mt_f = np.maximum(mt_f, _smax(ends, zb - Zm, 3.5))  # rounded head and tail
    mt_full = np.zeros_like(cavity)
    mt_full[:, mb, kz] = mt_f < 0

    near = f < 0.6  # labelled tissue: in the cavity or its first 0.6 mm of wall
    it_lab = it_full & near
    mt_lab = mt_full & (f < 0.6)
    air &= ~(it_full | mt_full)

    # --- meatus regions
    ell_it_med = (W_lo - w_eff)[None, :, None]
    in_it = ((t_it >= 0) & (t_it <= 1))[None, :, None]
    im_region = in_it & (ell >= ell_it_med + 0.5) & (Z <= zc)
    # The middle meatus and its entrance (atrium) just in front of the turbinate head.
    in_mt = ((d >= g.d_mt0 - 5.0) & (d <= g.d_mt1 + 0.5))[None, :, None]
    mm_region = in_mt & (ell >= ell_m3) & (Z >= it_top + 1.0) & (Z <= z_top3 + 2.0)
    return _Side((xs, ysl, zsl), air, it_lab, mt_lab, im_region, mm_region)


def _mt_curl(z, z_top, z_bottom: float, curl_mm: float = 1.6):
    """Lateral offset of the middle turbinate lamina: 0 at its attachment, ``curl_mm`` at its free edge."""
    u = np.clip((z_top - z) / np.maximum(z_top - z_bottom, 1.0), 0.0, 1.0)
    return (curl_mm * u * u).astype(np.float32)


def _nasopharynx(g: _Design):
    """Nasopharynx air and Eustachian tube tissue (left, right), full-volume bool masks."""
    p = g.p
    ysl = _block((g.d_choana - 4.0, g.d_post + 1.0), g.d)
    zsl = _block((-3.0, p.np_height_mm + 1.0), g.z)
    X = g.x[:, None, None]
    D = g.d[ysl][None, :, None]
    Z = g.z[zsl][None, None, :]
    a, b, c = 0.5 * p.np_width_mm, 0.5 * p.np_depth_mm + 1.5, 0.5 * p.np_height_mm
    d_c = g.d_post - b
    z_c = -1.5 + c
    r = (np.abs(X) / a) ** 4 + (np.abs(D - d_c) / b) ** 4 + (np.abs(Z - z_c) / c) ** 3
    air = r < 1.0
    et = {}
    scale = p.np_height_mm / 19.5
    d_et = min(g.d_choana + 7.0, g.d_post - 10.0)
    z_et = -1.5 + 0.6 * p.np_height_mm
    rem = 1.0 - ((d_et - d_c) / b) ** 4 - (abs(z_et - z_c) / c) ** 3
    ell_w = a * max(rem, 0.05) ** 0.25  # lateral wall at the orifice
    d_fossa = min(d_et + TORUS_BACK_MM + 3.0, g.d_post - 3.0)  # the fossa of Rosenmüller, behind the torus
    shape = (len(g.x), len(g.y), len(g.z))
    for side in ("left", "right"):
        s = _SIDE_SIGN[side]
        L = s * X
        # The torus is a ridge: steep in front of the orifice, sloping gently back into the fossa.
        r_d = np.where(D > d_et, TORUS_BACK_MM, 4.5)
        torus = ((L - (ell_w + 1.0)) / 4.5) ** 2 + ((D - d_et) / r_d) ** 2 + ((Z - z_et) / (5.5 * scale)) ** 2 < 1.0
        pit_r = ((L - (ell_w - 1.8)) / 3.3) ** 2 + ((D - (d_et - 1.2)) / 2.0) ** 2 + ((Z - (z_et - 1.0)) / 2.6) ** 2
        pit = pit_r < 1.0
        ring = (pit_r < 2.2) & ~pit
        fossa = ((L - (ell_w + 0.3)) / 2.0) ** 2 + ((D - d_fossa) / 2.0) ** 2 + ((Z - (z_et + 1.5)) / 3.5) ** 2 < 1.0
        air = (air & ~torus) | pit | (fossa & (D < g.d_post - 1.0))
        full = np.zeros(shape, dtype=bool)
        full[:, ysl, zsl] = (torus | ring) & ~pit
        et[side] = full
    air_full = np.zeros(shape, dtype=bool)
    air_full[:, ysl, zsl] = air
    return air_full, et


def generate_phantom(seed: int = 0, params: PhantomParams | None = None, voxel_mm: float = 0.5) -> Anatomy:
    """Generate a seeded sinonasal phantom head.

    Parameters
    ----------
    seed : int
        Seed of :meth:`PhantomParams.sample`; seed 0 is the demo head.
    params : PhantomParams, optional
        Explicit parameters (then ``seed`` is only recorded in ``source``).
    voxel_mm : float
        Isotropic voxel size in mm (0.5 by default; at most 1.0).

    Returns
    -------
    Anatomy
        Labels (int16, shape about 113 × 291 × 153 at 0.5 mm), RAS affine,
        the fixed label table, per-structure meshes and both nostrils.
    """
    if not (0.1 <= float(voxel_mm) <= 1.0):
        raise EndoNavError(f"phantom voxel size must be within 0.1–1.0 mm, got {voxel_mm}")
    p = params if params is not None else PhantomParams.sample(seed)
    g = _design(p, float(voxel_mm))
    nx, ny, nz = len(g.x), len(g.y), len(g.z)
    labels = np.zeros((nx, ny, nz), dtype=np.int16)
    X = g.x[:, None, None]
    D = g.d[None, :, None]
    Z = g.z[None, None, :]

    np_air, et = _nasopharynx(g)
    # The nasopharynx shape in front of the choana joins its own side only (the septum reaches the choana).
    mid = g.deviation[None]
    ahead = D < g.d_choana
    sept_band = np.abs(X - mid) <= g.half_thickness[None]
    np_air &= ~(ahead & sept_band)
    np_front = np_air & ahead
    np_front_side = {"left": np_front & (X < mid), "right": np_front & (X >= mid)}
    np_air &= ~ahead
    sides = {side: _build_side(g, side, np_front_side[side]) for side in ("left", "right")}

    # Exterior: in front of the face plane.
    fp, fn = g.face_point, g.face_normal
    front = ((g.y[:, None] - fp[1]) * fn[1] + (g.z[None, :] - fp[2]) * fn[2]) > 0  # (ny, nz)
    # Cap the slab where it would thin out against the front of the volume (keeps it >= 10 mm deep).
    z_cap = fp[2] + (g.y[-1] - 10.0 - fp[1]) * fn[1] / -fn[2]
    front &= g.z[None, :] <= z_cap
    exterior = np.broadcast_to(front[None], (nx, ny, nz))

    # Side airways (cavity, vestibule, front of the nasopharynx), behind the face.
    air_side = {}
    for side, sd in sides.items():
        blk = sd.xs
        a = sd.air | np_front_side[side][blk]
        air_side[side] = a & ~exterior[blk]
    any_air = exterior | np_air
    for side, sd in sides.items():
        any_air[sd.xs] |= air_side[side]
    # Air pockets not reachable from outside become tissue (6-connectivity, the strict one).
    comp, _ = ndimage.label(any_air)
    outside_ids = np.unique(comp[:, -1, :][front[-1][None].repeat(nx, 0)])
    outside_ids = outside_ids[outside_ids > 0]
    keep = any_air if len(np.unique(comp)) - 1 == len(outside_ids) else np.isin(comp, outside_ids)

    # --- labels: tissue structures first (only where not air), then air structures
    for side, sd in sides.items():
        sub = labels[sd.xs]
        sub[sd.it] = _ID[("inferior_turbinate", side)]
        sub[sd.mt] = _ID[("middle_turbinate", side)]
        labels[et[side]] = _ID[("eustachian_tube", side)]
    septum = (np.abs(X - mid) <= g.half_thickness[None] + 1.0) & (D <= g.d_choana + 0.5) \
        & (Z >= -1.5) & (Z <= g.roof[None, :, None] + 1.0) & ~front[None]
    labels[septum & (labels == 0)] = _ID[("septum", None)]

    labels[keep & np_air] = _ID[("nasopharynx", None)]
    for side, sd in sides.items():
        blk = sd.xs
        a = air_side[side] & keep[blk]
        Db = D[:, blk[1]]
        lab = np.full(a.shape, _ID[("nasal_cavity", side)], dtype=np.int16)
        lab[sd.im_region] = _ID[("inferior_meatus", side)]
        lab[sd.mm_region] = _ID[("middle_meatus", side)]
        lab[np.broadcast_to(Db >= g.d_choana - 4.0, a.shape)] = _ID[("choana", side)]
        lab[np.broadcast_to(Db < g.d_valve, a.shape)] = _ID[("nostril", side)]
        sub = labels[blk]
        sub[a] = lab[a]
    ext = exterior & keep
    labels[ext & (X < 0)] = _ID[("exterior", "left")]
    labels[ext & (X >= 0)] = _ID[("exterior", "right")]

    affine = np.diag([g.voxel_mm, g.voxel_mm, g.voxel_mm, 1.0])
    affine[:3, 3] = [g.x[0], g.y[0], g.z[0]]

    nostrils = {}
    for side in ("left", "right"):
        c, u, vv, a_w, a_h = _nostril_geometry(g, side)
        th = np.linspace(0.0, 2.0 * np.pi, 32, endpoint=False)
        outline = c + (a_w * np.cos(th))[:, None] * u + (a_h * np.sin(th))[:, None] * vv
        nostrils[side] = Nostril(side, c, g.face_normal.copy(), outline)

    boxes = ndimage.find_objects(labels, max_label=max(e.id for e in LABEL_TABLE))
    missing = [e.key for e in LABEL_TABLE if boxes[e.id - 1] is None]
    if missing:  # a construction bug, never a user mistake
        raise RuntimeError(f"phantom seed {seed} lacks {missing}")
    meshes = label_meshes(labels, affine, LABEL_TABLE, boxes=boxes)
    source = {"kind": "phantom", "seed": int(seed), "params": p.to_json(), "voxel_mm": float(voxel_mm)}
    return Anatomy(labels, affine, LABEL_TABLE, nostrils, meshes, source)

