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
Proportions follow the airway-lumen references of anatomy.md ("Airway lumen"):
the passages of a living nose are slits a few millimetres wide, about 1–1.5 cm²
per side in coronal section, about 8 mL per side from the nostril to the
choana, with a surface-to-volume ratio near 1 per mm.

Per side: vestibule (the nostril label) → the internal nasal valve, the
narrowest section (a slit beside the septum over a rounded floor passage,
about 0.5 cm²) → the anterior cavum, a slit ``cavum_width_mm`` beside the
septum, from the floor to the roof → the turbinated cavity, narrowing above
the middle turbinate to the olfactory cleft under the roof. The septum
(cartilage or bone with its mucosa: thin over the floor, thick anterosuperiorly
where the swell body is; optionally deviated in a smooth bow to one side) is
the medial wall. On the lateral wall hang the inferior turbinate (a scroll
attached along its upper edge and leaning 15° so its free medial part hangs
lower: bulbous medially, its lower edge curled laterally over the inferior
meatus, blunt head, tapering tail) and the middle turbinate (a vertical lamina
from the skull base with a rounded lower edge curling laterally, heights
decreasing posteriorly, its posterior half joined to the lateral wall by the
basal lamella), with the middle meatus as the slot lateral to and under it
(its label includes the 5 mm entrance in front of the turbinate head; behind
the basal lamella only its lower 3.5 mm stay open). The common meatus is a
slit ``common_meatus_mm`` wide between the septum and the turbinates; below
the middle turbinate's free edge the lateral wall wraps the inferior
turbinate, so the inferior meatus is a curved slit ``inferior_meatus_mm``
wide round it (opening behind its head, whose bulk gives the cross-section's
dip there, the cavum having widened over the 3 mm in front of it), not a
box under it. Posteriorly each cavity opens through its
choana into the shared nasopharynx (a rounded box), whose lateral walls carry
the Eustachian tube orifice (a pit) in a raised torus tubarius (a ridge,
steep in front of the orifice, sloping back), with the fossa of Rosenmüller
behind it. Along the floor, from the valve to the choana, runs the widest part
of the airway: a straight passage of ``floor_passage_radius_mm`` round the line
from the nostril centre to the choana (a 4 mm scope just fits there, as in
living noses, and touches mucosa everywhere else): where a hypertrophic
inferior turbinate would reach into it, its underside is grooved, and a low
septal bow is held back from it (rising with at most 45° above it, so the
septum never overhangs and stays whole).

Parameters (each seed draws them uniformly in these ranges)
------------------------------------------------------------
Per-side parameters are (left, right) pairs.

=============================  ===============  ==========================================================
parameter                      range            meaning
=============================  ===============  ==========================================================
``nostril_to_np_wall_mm``      88 – 110         nostril sill to posterior nasopharyngeal wall along the floor
``cavity_height_mm``           44 – 55          nasal floor to olfactory roof
``vestibule_length_mm``        12 – 16          nostril plane to the internal nasal valve (depth)
``valve_to_it_mm``             14 – 19          nasal valve to inferior turbinate head
``it_length_mm``               40 – 50          inferior turbinate length (shortened to end before the choana)
``it_center_height_mm``        15 – 17          height of the inferior turbinate axis above the floor
``it_height_mm``               12 – 16          inferior turbinate vertical size (head +6 %, tail −24 %)
``it_hypertrophy``             0.80 – 1.00      per side; scales the transverse widths 12.4 / 13.4 / 11.9 mm
``common_meatus_mm``           0.8 – 1.6        per side; septum to the inferior turbinate's medial face
``inferior_meatus_mm``         0.9 – 1.8        per side; width of the inferior meatus slit round the turbinate
``cavum_width_mm``             2.2 – 3.4        septum to lateral wall between the valve and the turbinates
``valve_slit_mm``              0.8 – 1.6        width of the valve's slit above the floor passage
``floor_passage_radius_mm``    1.9 – 2.5        radius of the floor passage (nostril centre → choana)
``mt_offset_mm``               14 – 20          nasal valve to middle turbinate head
``mt_length_mm``               17 – 25          middle turbinate length
``mt_bottom_mm``               24 – 27          height of the middle turbinate's free lower edge
``mt_height_scale``            0.85 – 1.10      scales the heights 13.1 / 9.7 / 6.1 mm (anterior / middle / posterior third)
``mt_thickness_mm``            3.0 – 4.5        middle turbinate thickness (bone and mucosa)
``mm_gap_scale``               0.90 – 1.05      per side; scales the middle meatus gap 2.3 / 3.0 / 4.4 mm
``cleft_width_mm``             1.3 – 2.8        olfactory cleft width (septum to middle turbinate)
``septum_half_thickness_mm``   1.8 – 2.6        half the septal thickness at mid-height (cartilage and mucosa)
``septal_swell_mm``            1.5 – 3.0        extra half-thickness of the anterosuperior septal swell body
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
A side's common and inferior meatus are together at least 2.2 mm wide (both
widened in proportion where the draws are narrower): with both at their
narrowest the air round the inferior turbinate's tapering tail, in front of
the choana, would be narrower than the nasal valve.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import edt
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


# Reference shapes (anatomy.md): inferior turbinate transverse width, middle turbinate
# heights and middle meatus gap at the anterior / middle / posterior third.
IT_WIDTHS_MM = (12.4, 13.4, 11.9)
MT_HEIGHTS_MM = (13.1, 9.7, 6.1)
MM_GAPS_MM = (2.3, 3.0, 4.4)

#: Fraction of the inferior turbinate's length behind which its tail tapers off the lateral wall.
TAIL_TAPER_T = 0.72

#: Lean of the inferior turbinate's cross-section (its free medial part lower than the attachment), degrees.
IT_TILT_DEG = 15.0
#: Vertical semi-axis of the leaning cross-section / half the turbinate height (keeps its height about
#: ``it_height_mm``: 2–5 % less).
IT_MINOR_SCALE = 0.85
#: Height of the middle meatus left under the posterior middle turbinate, behind its basal lamella (mm).
MT_FREE_EDGE_MM = 3.5
#: Width of the slit lateral to the olfactory cleft behind the middle turbinate (posterior ethmoid region), mm.
POSTERIOR_SLIT_MM = 3.0
#: Air kept round the middle turbinate below its free edge, where the lateral wall wraps the turbinates, mm.
MT_SLIT_MM = 1.5
#: Posterior semi-axis of the torus tubarius (its anterior one is 4.5 mm), mm.
TORUS_BACK_MM = 8.0
#: The cavum widens at the latest this far in front of the inferior turbinate's head, mm: the head stands in
#: the open cavity. Widened only 1 mm behind the head (where the middle turbinate's head lies more than 1 mm
#: behind it), the slit kept the head in its wall while the middle meatus's atrium widened the cavity above:
#: no notch at the head (0.98 ± 0.31 cm² there, Gomes 2008, anatomy.md "Airway lumen").
CAVUM_OPENS_BEFORE_IT_MM = 3.0

# (low, high) of every drawn parameter; per-side ones are drawn once per side.
PARAM_RANGES: dict[str, tuple[float, float]] = {
    "nostril_to_np_wall_mm": (88.0, 110.0),
    "cavity_height_mm": (44.0, 55.0),
    "vestibule_length_mm": (12.0, 16.0),
    "valve_to_it_mm": (14.0, 19.0),
    "it_length_mm": (40.0, 50.0),
    "it_center_height_mm": (15.0, 17.0),
    "it_height_mm": (12.0, 16.0),
    "it_hypertrophy": (0.80, 1.0),
    "common_meatus_mm": (0.8, 1.6),
    "inferior_meatus_mm": (0.9, 1.8),
    "cavum_width_mm": (2.2, 3.4),
    "valve_slit_mm": (0.8, 1.6),
    "floor_passage_radius_mm": (1.9, 2.5),
    "mt_offset_mm": (14.0, 20.0),
    "mt_length_mm": (17.0, 25.0),
    "mt_bottom_mm": (24.0, 27.0),
    "mt_height_scale": (0.85, 1.10),
    "mt_thickness_mm": (3.0, 4.5),
    "mm_gap_scale": (0.90, 1.05),
    "cleft_width_mm": (1.3, 2.8),
    "septum_half_thickness_mm": (1.8, 2.6),
    "septal_swell_mm": (1.5, 3.0),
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
#: Least width of a side's common and inferior meatus together, mm: 1 mm each on average, the narrow end of
#: the 1–4 mm the meatus of a living nose are wide (slits a few millimetres wide, anatomy.md "Airway lumen";
#: 1–4 mm in tests/anatomy/test_phantom_lumen.py), and enough that the air round the turbinate's tail stays
#: wider than the valve up to the choana (at 2.0 mm seed 16's left side narrowed to 0.625 cm² 1 mm before
#: its choana, under its 0.647 cm² valve).
MEATUS_SUM_MIN_MM = 2.2
PER_SIDE = ("it_hypertrophy", "common_meatus_mm", "inferior_meatus_mm", "mm_gap_scale",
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
    common_meatus_mm: tuple[float, float] = (1.9, 1.9)
    inferior_meatus_mm: tuple[float, float] = (2.5, 2.5)
    cavum_width_mm: float = _mid("cavum_width_mm")
    valve_slit_mm: float = _mid("valve_slit_mm")
    floor_passage_radius_mm: float = _mid("floor_passage_radius_mm")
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
        # A side with both meatus at their narrowest left the air round the turbinate's tapering tail, in front
        # of the choana, narrower than the nasal valve (posterior sections are larger: 1.42 ± 0.44 cm² at
        # 58.5 mm, Gomes 2008 / Trindade 2013): both widen in proportion to MEATUS_SUM_MIN_MM together.
        cm, im = list(values["common_meatus_mm"]), list(values["inferior_meatus_mm"])
        for i in (0, 1):
            total = cm[i] + im[i]
            if total < MEATUS_SUM_MIN_MM:
                cm[i], im[i] = cm[i] * MEATUS_SUM_MIN_MM / total, im[i] * MEATUS_SUM_MIN_MM / total
        values["common_meatus_mm"], values["inferior_meatus_mm"] = tuple(cm), tuple(im)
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
    # A short nose keeps a turbinate of adult length (at least 38 mm before the choana): its head comes forward.
    g.d_it0 = max(min(g.d_valve + p.valve_to_it_mm, g.d_choana - 3.0 - 38.0), g.d_valve + 10.0)
    g.d_mt0 = g.d_valve + p.mt_offset_mm
    g.d_mt1 = g.d_mt0 + p.mt_length_mm
    H = p.cavity_height_mm
    ch_h = min(p.choana_height_mm, p.np_height_mm + 2.0)
    g.roof = _profile(g.d, [(-5.0, 12.0), (g.d_valve - 1.0, 16.0), (g.d_valve + 6.0, 0.72 * H),
                            (g.d_mt0 + 4.0, H), (g.d_mt1 + 4.0, H), (g.d_choana - 7.0, ch_h + 1.0),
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
    # Septal mucosa is thin over the floor (< 0.5 mm) and thick higher up (3.5 mm on average anterosuperiorly,
    # anatomy.md): the half-thickness grows from 70 % of its mid-height value at the floor to 130 % at the roof.
    rise = 0.7 + 0.6 * np.clip(Z / H, 0.0, 1.0)
    g.half_thickness = (p.septum_half_thickness_mm * rise + swell).astype(np.float32)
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
        r = p.floor_passage_radius_mm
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


@dataclass
class _Walls:
    """One side's walls along depth (mm; lateral positions are distances from the midline).

    The arrays are depth profiles: shape (ny,) over the grid, or (by,) once cropped to the side's block.

    Attributes
    ----------
    W_lo : ndarray
        Lower lateral wall: piriform aperture, nasal valve, the inferior turbinate's attachment, the choana.
    W_mt : ndarray
        Lateral wall of the middle meatus (never outside ``W_lo``).
    ell_m : ndarray
        Medial surface of the middle turbinate (the lateral side of the olfactory cleft).
    z_mt_top : ndarray
        Height of the middle turbinate's skull-base attachment.
    sept_it : ndarray
        Septal surface at its widest over the inferior turbinate's height band.
    d_it1 : float
        Depth of the inferior turbinate's tail (it ends 3 mm or more before the choana).
    """

    W_lo: np.ndarray
    W_mt: np.ndarray
    ell_m: np.ndarray
    z_mt_top: np.ndarray
    sept_it: np.ndarray
    d_it1: float

    def cropped(self, ysl: slice) -> _Walls:
        """The same walls on the depth slice ``ysl`` of the grid."""
        return _Walls(self.W_lo[ysl], self.W_mt[ysl], self.ell_m[ysl], self.z_mt_top[ysl], self.sept_it[ysl],
                      self.d_it1)


@dataclass
class _SideBlock:
    """The block of the grid that can hold one nasal cavity, with its coordinates, septum and walls.

    The block, shape (bx, by, bz), is much smaller than the volume: every 3-D field of a side is evaluated
    on it only. The 3-D coordinates are float32 and broadcast to the block shape.

    Attributes
    ----------
    side : {"left", "right"}
    xs : tuple of slice
        The block's (x, y, z) slices of the grid.
    x, y, d, z : ndarray, shapes (bx,), (by,), (by,), (bz,)
        Block coordinates (float64, mm): world x, world y, depth ``d = −y`` and height.
    ell, X : ndarray, shape (bx, 1, 1)
        Lateral distance from the midline (``s·x``; s = −1 left, +1 right) and world x.
    Y, D : ndarray, shape (1, by, 1)
        World y and depth.
    Z : ndarray, shape (1, 1, bz)
        Height above the nasal floor.
    sept : ndarray of float32, shape (by, bz)
        Lateral position (like ``ell``) of this side's septal mucosa.
    roof : ndarray, shape (by,)
        Height of the cavity roof.
    walls : _Walls
        The side's wall profiles on the block, shape (by,).
    """

    side: Side
    xs: tuple
    x: np.ndarray
    y: np.ndarray
    d: np.ndarray
    z: np.ndarray
    ell: np.ndarray
    X: np.ndarray
    Y: np.ndarray
    D: np.ndarray
    Z: np.ndarray
    sept: np.ndarray
    roof: np.ndarray
    walls: _Walls

    @property
    def shape(self) -> tuple[int, int, int]:
        """(bx, by, bz)."""
        return len(self.x), len(self.d), len(self.z)


@dataclass(frozen=True)
class _ITSweep:
    """The inferior turbinate's cross-section swept along depth; each array has shape (by,).

    Attributes
    ----------
    t : ndarray
        Position along the turbinate: 0 at its head, 1 at its tail (outside [0, 1] beyond them).
    env : ndarray
        Envelope in [0, 1] that rounds the head and the tail; 0 outside the turbinate.
    width : ndarray
        Transverse width, mm (at least 1e-3).
    half_height : ndarray
        Vertical semi-axis, mm (at least 1e-3).
    """

    t: np.ndarray
    env: np.ndarray
    width: np.ndarray
    half_height: np.ndarray


def _it_band(p: PhantomParams) -> tuple[float, float]:
    """Height band (bottom, top) of the inferior turbinate above the nasal floor, mm."""
    return p.it_center_height_mm - 0.5 * p.it_height_mm, p.it_center_height_mm + 0.5 * p.it_height_mm


def _mt_curl(z, z_top, z_bottom: float, curl_mm: float = 1.6):
    """Lateral offset of the middle turbinate lamina: 0 at its attachment, ``curl_mm`` at its free edge."""
    u = np.clip((z_top - z) / np.maximum(z_top - z_bottom, 1.0), 0.0, 1.0)
    return (curl_mm * u * u).astype(np.float32)


def _septal_surface(g: _Design, side: Side) -> np.ndarray:
    """This side's septal mucosa: the deviated mid-surface plus the half-thickness, seen from the side.

    Returns
    -------
    ndarray of float32, shape (ny, nz)
        Lateral position ``s·x`` of the surface (mm; s = −1 left, +1 right): a bow into this side raises it.
    """
    s = _SIDE_SIGN[side]
    return (s * g.deviation + g.half_thickness).astype(np.float32)


def _wall_profiles(g: _Design, side: Side, sept: np.ndarray) -> _Walls:
    """The side's lateral wall and middle turbinate along depth, kept clear of the septum.

    Parameters
    ----------
    g : _Design
    side : {"left", "right"}
    sept : ndarray of float32, shape (ny, nz)
        The septal surface (:func:`_septal_surface`).

    Returns
    -------
    _Walls
        Profiles of shape (ny,) over the whole grid depth (cropped later: the smoothing needs the full range).
    """
    p = g.p
    # The septum's widest reach over each turbinate's height band bounds that turbinate.
    it_bottom, it_top = _it_band(p)
    mt_z = (g.z >= p.mt_bottom_mm - 1.0) & (g.z <= p.mt_bottom_mm + 14.0)
    it_z = (g.z >= it_bottom) & (g.z <= it_top)
    sept_mt = sept[:, mt_z].max(axis=1)
    sept_it = sept[:, it_z].max(axis=1)
    W_lo, d_it1 = _lower_lateral_wall(g, side, sept_it)
    ell_m, W_mt, z_mt_top = _middle_turbinate_walls(g, side, sept_mt, W_lo)
    return _Walls(W_lo, W_mt, ell_m, z_mt_top, sept_it, d_it1)


def _lower_lateral_wall(g: _Design, side: Side, sept_it: np.ndarray) -> tuple[np.ndarray, float]:
    """The lower lateral wall: piriform aperture → nasal valve → anterior cavum → inferior turbinate → choana.

    Behind the valve the wall keeps the narrow anterior cavum (``cavum_width_mm`` from the septum); from the
    inferior turbinate's head on it carries the turbinate at ``common_meatus_mm`` from the septum (so the
    wall follows a deviated septum, as the common meatus does in CT), and it narrows to the choana.

    Parameters
    ----------
    g : _Design
    side : {"left", "right"}
    sept_it : ndarray of float32, shape (ny,)
        Septal surface at its widest over the inferior turbinate's height band.

    Returns
    -------
    W_lo : ndarray, shape (ny,)
        Distance of the wall from the midline, mm.
    d_it1 : float
        Depth of the inferior turbinate's tail.
    """
    p = g.p
    i_side = 0 if side == "left" else 1
    ell_ch = p.septum_half_thickness_mm + _choana_width(g)
    d_it1 = min(g.d_it0 + p.it_length_mm, g.d_choana - 3.0)
    t_it = (g.d - g.d_it0) / (d_it1 - g.d_it0)
    w_it = np.interp(t_it, [1 / 6, 0.5, 5 / 6], [ww * p.it_hypertrophy[i_side] for ww in IT_WIDTHS_MM])
    sept_s = ndimage.gaussian_filter1d(sept_it.astype(float), 4.0 / g.voxel_mm, mode="nearest")
    # The turbinate's bulky head reaches closer to the septum than its body (the dip of the cross-section
    # behind the valve, anatomy.md): half the common meatus at the head, all of it a third of the way back.
    head_gap = np.interp(t_it, [0.1, 0.35], [0.5, 1.0])
    W_att = sept_s + p.common_meatus_mm[i_side] * head_gap + w_it
    W_cav = sept_s + p.cavum_width_mm
    W = W_cav.copy()
    W = np.where(g.d >= g.d_it0 + 2.0, W_att, W)
    W_tail = float(np.interp(d_it1 - 2.0, g.d[::-1], W_att[::-1]))  # g.d decreases along the grid
    W = np.where(g.d >= d_it1 - 2.0, np.interp(g.d, [d_it1 - 2.0, g.d_choana - 1.0], [W_tail, ell_ch]), W)
    W_lo = ndimage.gaussian_filter1d(W, 2.0 / g.voxel_mm, mode="nearest")
    return W_lo, d_it1


def _middle_turbinate_walls(g: _Design, side: Side, sept_mt: np.ndarray,
                            W_lo: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The middle turbinate's medial surface and attachment height, and the middle meatus's lateral wall.

    Parameters
    ----------
    g : _Design
    side : {"left", "right"}
    sept_mt : ndarray of float32, shape (ny,)
        Septal surface at its widest over the middle turbinate's height band.
    W_lo : ndarray, shape (ny,)
        The lower lateral wall (:func:`_lower_lateral_wall`).

    Returns
    -------
    ell_m, W_mt, z_mt_top : ndarray, shape (ny,) each
        Medial surface of the turbinate and lateral wall of the meatus (from the midline), and the height of
        the turbinate's skull-base attachment, mm.
    """
    p = g.p
    i_side = 0 if side == "left" else 1
    v = g.voxel_mm
    # Medial surface: the cleft width from a straight septum, and at least 2 mm from a bowed one.
    ell_m = np.maximum(p.septum_half_thickness_mm + p.cleft_width_mm, sept_mt + 2.0)
    ell_m = ndimage.gaussian_filter1d(ell_m, 2.0 / v, mode="nearest")
    t_mt = (g.d - g.d_mt0) / (g.d_mt1 - g.d_mt0)
    gap = np.interp(t_mt, [1 / 6, 0.5, 5 / 6], [gg * p.mm_gap_scale[i_side] for gg in MM_GAPS_MM])
    gap = np.clip(gap, 2.1, 4.6)
    W_mt = np.minimum(ell_m + p.mt_thickness_mm + gap, W_lo)
    # Behind the middle turbinate's tail the wall above the inferior turbinate closes in to a slit beside the
    # cleft (the posterior ethmoid region), opening again into the choana's last 5 mm.
    behind = np.interp(g.d, [g.d_mt1 + 1.0, g.d_mt1 + 5.0, g.d_choana - 8.0, g.d_choana - 3.0], [0.0, 1.0, 1.0, 0.0])
    W_mt = W_mt + behind * (np.minimum(ell_m + POSTERIOR_SLIT_MM, W_mt) - W_mt)
    mt_h = np.interp(t_mt, [1 / 6, 0.5, 5 / 6], [hh * p.mt_height_scale for hh in MT_HEIGHTS_MM])
    # The labelled turbinate reaches ~1 mm into its skull-base attachment: heights are its full extent.
    z_mt_top = ndimage.gaussian_filter1d(p.mt_bottom_mm + mt_h - 0.8, 1.0 / v, mode="nearest")
    return ell_m, W_mt, z_mt_top


def _side_block(g: _Design, side: Side, sept: np.ndarray, walls: _Walls) -> _SideBlock:
    """Crop the grid, the septal surface, the roof and the wall profiles to the block that can hold this cavity.

    Parameters
    ----------
    g : _Design
    side : {"left", "right"}
    sept : ndarray of float32, shape (ny, nz)
        The septal surface (:func:`_septal_surface`).
    walls : _Walls
        The wall profiles over the whole grid depth, shape (ny,).

    Returns
    -------
    _SideBlock
        From in front of the nostril to just behind the choana, floor to roof, and up to 10 mm past the midline.
    """
    p = g.p
    s = _SIDE_SIGN[side]
    xi = np.flatnonzero(s * g.x >= -10.0)  # past the midline too: a septum bowed away widens this cavity
    xsl = slice(int(xi.min()), int(xi.max()) + 1)
    ysl = _block((-4.0, g.d_choana + 1.0), g.d)
    zsl = _block((-3.0, p.cavity_height_mm + 4.0), g.z)
    x, y, d, z = g.x[xsl], g.y[ysl], g.d[ysl], g.z[zsl]
    return _SideBlock(
        side=side, xs=(xsl, ysl, zsl), x=x, y=y, d=d, z=z,
        ell=(s * x)[:, None, None].astype(np.float32),
        X=x[:, None, None].astype(np.float32),
        Y=y[None, :, None].astype(np.float32),
        D=d[None, :, None].astype(np.float32),
        Z=z[None, None, :].astype(np.float32),
        sept=np.ascontiguousarray(sept[ysl][:, zsl]),
        roof=g.roof[ysl],
        walls=walls.cropped(ysl),
    )


def _cavity_field(g: _Design, b: _SideBlock) -> tuple[np.ndarray, np.ndarray]:
    """Implicit function of the nasal cavity proper: floor, lateral wall, roof, nasal valve, choana and septum.

    Parameters
    ----------
    g : _Design
    b : _SideBlock

    Returns
    -------
    f, walls : ndarray of float32, shape (bx, by, bz) each
        Negative inside the cavity (about the distance to its wall, mm, near the wall); ``walls`` is the
        same without the cavum's narrowing in front of the turbinates (where turbinate tissue is labelled).
    """
    p, w = g.p, b.walls
    D, Z, ell = b.D, b.Z, b.ell
    W_lo3, W_mt3, ell_m3 = (a[None, :, None].astype(np.float32) for a in (w.W_lo, w.W_mt, w.ell_m))
    z_top3 = w.z_mt_top[None, :, None].astype(np.float32)
    t_mt = (b.d - g.d_mt0) / (g.d_mt1 - g.d_mt0)
    z_tr = _it_band(p)[1] - 1.5  # the lateral wall meets the inferior turbinate's upper edge (its attachment)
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
    f = _smax(f, Z - b.roof[None, :, None].astype(np.float32), 2.0)
    f = _smax(f, np.float32(g.d_valve) - D, 2.5)
    f = np.maximum(f, D - np.float32(g.d_choana))
    # In front of the turbinates the cavum is a slit beside the (local) septal surface, relaxing where the
    # turbinates take over: from CAVUM_OPENS_BEFORE_IT_MM in front of the inferior turbinate's head, so the head
    # stands in the open cavity and narrows it (the notch at the head, with the rise in front of it, of
    # acoustic rhinometry), or earlier from the middle meatus's entrance (its atrium, 4 mm in front of the middle
    # turbinate's head) so the meatus keeps its gap round that head.
    walls = np.maximum(f, b.sept[None] - ell)  # septum: sharp medial wall
    cavum = ell - (b.sept[None] + np.float32(p.cavum_width_mm))
    d_relax = np.float32(min(g.d_it0 - CAVUM_OPENS_BEFORE_IT_MM, g.d_mt0 - 4.0))
    return np.maximum(walls, cavum - 1.0 * np.maximum(D - d_relax, 0.0)), walls


def _open_floor_and_valve(g: _Design, b: _SideBlock, f: np.ndarray, passage: tuple[np.ndarray, np.ndarray]) -> None:
    """Open the floor passage along ``passage`` and narrow the cavity at the valve, in place.

    Parameters
    ----------
    g : _Design
    b : _SideBlock
    f : ndarray of float32, shape (bx, by, bz)
        The cavity's implicit function (:func:`_cavity_field`).
    passage : (ndarray, ndarray), shapes (3,) and (3,)
        Nostril centre and choana centroid (world mm).
    """
    f[...] = np.minimum(f, _floor_passage_field(g, b, passage))
    f[...] = np.maximum(f, b.sept[None] - b.ell)
    _narrow_at_valve(g, b, f, passage)


def _line_at_depth(b: _SideBlock, passage: tuple[np.ndarray, np.ndarray], D) -> tuple[np.ndarray, np.ndarray]:
    """Lateral position (``s·x``) and height of the floor passage's axis at depths ``D`` (broadcast)."""
    c, end = passage
    s = _SIDE_SIGN[b.side]
    t = (D - (-c[1])) / ((-end[1]) - (-c[1]))
    return s * c[0] + t * (s * end[0] - s * c[0]), c[2] + t * (end[2] - c[2])


def _floor_passage_field(g: _Design, b: _SideBlock, passage: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The floor of the common meatus: the floor passage and the floor between it and the septum.

    The widest part of a living nasal airway (anatomy.md, "Airway lumen"): from the valve to the choana a
    passage of ``floor_passage_radius_mm`` round the straight nostril → choana line, and the floor medial to it
    up to a little above its axis.

    Parameters
    ----------
    g : _Design
    b : _SideBlock
    passage : (ndarray, ndarray), shapes (3,) and (3,)
        Nostril centre and choana centroid (world mm).

    Returns
    -------
    ndarray of float32, shape (bx, by, bz)
        Negative inside.
    """
    p = g.p
    r = np.float32(p.floor_passage_radius_mm)
    ell_line, z_line = _line_at_depth(b, passage, b.D)
    line = np.sqrt((b.ell - ell_line) ** 2 + (b.Z - z_line) ** 2)
    floor = np.maximum(np.abs(b.Z - z_line) - 0.6 * r, b.ell - ell_line)
    # Behind the inferior turbinate's head the floor is the turbinate's: only the passage itself stays open.
    floor = np.maximum(floor, b.D - np.float32(g.d_it0 + 3.0))
    f = np.minimum(line - r, floor)
    return np.maximum(f, np.maximum(np.float32(g.d_valve - 0.5) - b.D, b.D - np.float32(g.d_choana))).astype(np.float32)


def _narrow_at_valve(g: _Design, b: _SideBlock, f: np.ndarray, passage: tuple[np.ndarray, np.ndarray]) -> None:
    """The internal nasal valve: the narrowest section, a slit along the septum over a rounded floor passage.

    In CT and acoustic rhinometry the airway is narrowest just behind the vestibule (0.54 ± 0.13 cm²,
    anatomy.md): a slit between the septum and the upper lateral cartilage, widening at the floor where the
    floor passage runs. In front of and behind the isthmus the constraint relaxes by 1 mm per mm (a funnel).

    Parameters
    ----------
    g : _Design
    b : _SideBlock
    f : ndarray of float32, shape (bx, by, bz)
        The cavity's implicit function, raised in place around the isthmus.
    passage : (ndarray, ndarray), shapes (3,) and (3,)
        The floor passage's ends (world mm).
    """
    p = g.p
    d_is = g.d_valve + 1.5
    vb = _block((g.d_valve - 1.0, g.d_valve + 9.0), b.d)
    r = p.floor_passage_radius_mm
    Db = b.D[:, vb]
    ell_line, z_line = _line_at_depth(b, passage, Db)
    line = np.sqrt((b.ell - ell_line) ** 2 + (b.Z - z_line) ** 2)  # the line runs almost along depth here
    slit = b.ell - (b.sept[None, vb] + p.valve_slit_mm)
    floor = np.maximum(np.abs(b.Z - z_line) - 0.7 * r, b.ell - ell_line)
    f_isth = np.minimum(np.minimum(slit, line - r), floor)
    relax = np.maximum(np.abs(Db - np.float32(d_is)) - 1.0, 0.0)
    f[:, vb] = np.maximum(f[:, vb], f_isth - relax)


def _choana_centroid(g: _Design, b: _SideBlock, cavity: np.ndarray, np_front: np.ndarray) -> np.ndarray:
    """Centroid of this side's choana: its air (cavity and the front of the nasopharynx) in the last 4 mm.

    Parameters
    ----------
    g : _Design
    b : _SideBlock
    cavity : ndarray of bool, shape (bx, by, bz)
    np_front : ndarray of bool, shape (nx, ny, nz)
        This side's part of the nasopharynx shape in front of the choana.

    Returns
    -------
    ndarray, shape (3,)
        World position, mm.
    """
    ch_mask = (cavity | np_front[b.xs]) & (b.D >= np.float32(g.d_choana - 4.0))
    ch_idx = np.argwhere(ch_mask)
    return np.array([b.x[ch_idx[:, 0]].mean(), b.y[ch_idx[:, 1]].mean(), b.z[ch_idx[:, 2]].mean()])


def _vestibule_field(g: _Design, side: Side, b: _SideBlock, choana_c: np.ndarray) -> tuple[np.ndarray, slice]:
    """Implicit function of the vestibule: an oblique elliptic cylinder from the nostril towards the choana.

    Parameters
    ----------
    g : _Design
    side : {"left", "right"}
    b : _SideBlock
    choana_c : ndarray, shape (3,)
        Centroid of this side's choana (world mm): the cylinder's axis aims at it.

    Returns
    -------
    fv : ndarray, shape (bx, bv, bz)
        Negative inside the vestibule, on the depth slice ``vb`` of the block.
    vb : slice
        The block's depth slice that holds the vestibule (3 mm in front of the nostrils to 6 mm behind the valve).
    """
    c, u_ax, v_ax, a_w, a_h = _nostril_geometry(g, side)
    axis = (choana_c - c) / np.linalg.norm(choana_c - c)
    n = g.face_normal
    vb = _block((-3.0, g.d_valve + 6.0), b.d)
    Yb, Zb, Xb = b.Y[:, vb], b.Z, b.X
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
    fv = np.maximum(fv, b.D[:, vb] - np.float32(g.d_valve + 0.5))  # the cavity's isthmus takes over
    fv = np.maximum(fv, b.sept[None, vb] - b.ell)
    return fv, vb


def _join_at_nasal_valve(b: _SideBlock, f: np.ndarray, cavity: np.ndarray, fv: np.ndarray,
                         vb: slice) -> np.ndarray:
    """The side's air: cavity and vestibule, joined smoothly at the nasal valve.

    Parameters
    ----------
    b : _SideBlock
    f : ndarray of float32, shape (bx, by, bz)
        The cavity's implicit function (:func:`_cavity_field`); ``cavity`` is ``f < 0``.
    cavity : ndarray of bool, shape (bx, by, bz)
    fv : ndarray, shape (bx, bv, bz)
        The vestibule's implicit function on the depth slice ``vb`` (:func:`_vestibule_field`).
    vb : slice

    Returns
    -------
    ndarray of bool, shape (bx, by, bz)
    """
    vest = np.zeros_like(cavity)
    vest[:, vb] = fv < 0
    # A smooth union (smooth minimum) fills the crease where they meet; the septum stays a sharp wall, and only
    # voxels within 2 mm of either shape are added.
    join = np.minimum(f[:, vb], fv)
    k = 2.0
    h = np.clip(0.5 + 0.5 * (fv - f[:, vb]) / k, 0.0, 1.0)
    smooth_union = fv + (f[:, vb] - fv) * h - k * h * (1.0 - h)
    smooth_union = np.maximum(smooth_union, b.sept[None, vb] - b.ell)
    air = cavity | vest
    air[:, vb] |= (smooth_union < 0) & (join < 2.0)
    return air


def _it_sweep(g: _Design, side: Side, b: _SideBlock) -> _ITSweep:
    """The inferior turbinate's width and height along depth: bulbous head, tapering tail.

    Parameters
    ----------
    g : _Design
    side : {"left", "right"}
    b : _SideBlock

    Returns
    -------
    _ITSweep
        Profiles of shape (by,) on the block's depths.
    """
    p, w = g.p, b.walls
    i_side = 0 if side == "left" else 1
    it_len = w.d_it1 - g.d_it0
    t_it = (b.d - g.d_it0) / it_len
    w_it = np.interp(t_it, [1 / 6, 0.5, 5 / 6], [ww * p.it_hypertrophy[i_side] for ww in IT_WIDTHS_MM])
    w_it = np.minimum(w_it, w.W_lo - (w.sept_it + 0.5 * p.common_meatus_mm[i_side]))  # the common meatus stays open
    env = np.ones_like(t_it)
    head = t_it < 0.12
    env[head] = np.sqrt(np.clip(1.0 - (1.0 - t_it[head] / 0.12) ** 2, 0.0, 1.0))
    tail = t_it > TAIL_TAPER_T
    env[tail] = np.sqrt(np.clip(1.0 - ((t_it[tail] - TAIL_TAPER_T) / (1.0 - TAIL_TAPER_T)) ** 2, 0.0, 1.0))
    env[(t_it < 0) | (t_it > 1)] = 0.0
    w_eff = np.maximum(w_it * env, 1e-3)
    # Bulbous head, tapering tail.
    b_eff = np.maximum(0.5 * p.it_height_mm * (1.06 - 0.3 * np.clip(t_it, 0, 1)) * np.sqrt(env), 1e-3)
    return _ITSweep(t_it, env, w_eff, b_eff)


def _inferior_turbinate(g: _Design, b: _SideBlock, sweep: _ITSweep,
                        passage: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The inferior turbinate: a leaning scroll swept along depth, grooved clear of the floor passage.

    Parameters
    ----------
    g : _Design
    b : _SideBlock
    sweep : _ITSweep
        Its cross-section along depth (:func:`_it_sweep`).
    passage : (ndarray, ndarray), shapes (3,) and (3,)
        The floor passage's ends (world mm): nostril centre and choana centroid.

    Returns
    -------
    ndarray of bool, shape (bx, by, bz)
        Turbinate tissue (also where it lies in the wall).
    """
    p, w = g.p, b.walls
    p0, p1 = passage
    ib = _block((g.d_it0 - 1.0, w.d_it1 + 1.0), b.d)
    zc = p.it_center_height_mm
    kb = _block((zc - 0.5 * p.it_height_mm - 2.0, zc + 0.5 * p.it_height_mm + 4.0), b.z)  # room for the lean
    Wb = w.W_lo[ib][None, :, None]
    wb = sweep.width[ib][None, :, None]
    bb = sweep.half_height[ib][None, :, None]
    El = b.ell
    Zk = b.Z[:, :, kb]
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
    live = sweep.env[ib][None, :, None] > 0
    it_block = (it_f < 0) & live
    clearance = _segment_distance(b.X, b.Y[:, ib], Zk, p0, p1)
    it_block &= clearance > p.floor_passage_radius_mm
    it_full = np.zeros(b.shape, dtype=bool)
    it_full[:, ib, kb] = it_block
    return it_full


def _middle_turbinate(g: _Design, b: _SideBlock) -> np.ndarray:
    """The middle turbinate: a lamina hanging from the skull base, its rounded lower edge curling laterally.

    Parameters
    ----------
    g : _Design
    b : _SideBlock

    Returns
    -------
    ndarray of bool, shape (bx, by, bz)
        Turbinate tissue (also where it lies in the wall).
    """
    p, w = g.p, b.walls
    mb = _block((g.d_mt0 - 1.0, g.d_mt1 + 1.0), b.d)
    kz = _block((p.mt_bottom_mm - 1.0, float(w.z_mt_top.max()) + 3.0), b.z)
    Dm = b.D[:, mb]
    Zm = b.Z[:, :, kz]
    ell = b.ell
    lm = w.ell_m[mb][None, :, None]
    th = p.mt_thickness_mm
    zb = p.mt_bottom_mm
    ztop = w.z_mt_top[mb][None, :, None]
    lm = lm + _mt_curl(Zm, ztop, zb)
    plate = np.maximum(np.maximum(lm - ell, ell - (lm + th)), np.maximum(zb + 2.0 - Zm, Zm - (ztop + 1.0)))
    bulb = _ellipse_f(ell - (lm + 0.55 * th), Zm - (zb + 2.2), 0.62 * th, 2.2)
    mt_f = np.minimum(plate, bulb)
    ends = _smax(np.float32(g.d_mt0) - Dm, Dm - np.float32(g.d_mt1), 1.0)
    mt_f = np.maximum(mt_f, _smax(ends, zb - Zm, 3.5))  # rounded head and tail
    mt_full = np.zeros(b.shape, dtype=bool)
    mt_full[:, mb, kz] = mt_f < 0
    return mt_full


def _lateral_tissue(g: _Design, b: _SideBlock, sweep: _ITSweep, it: np.ndarray, mt: np.ndarray,
                    passage: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The lateral wall's tissue around the turbinates: the meatus are slits that follow them.

    In coronal CT the inferior meatus is a curved slit a few millimetres wide under the turbinate scroll,
    not a box under it: lateral of the inferior turbinate's medial face and below the middle turbinate's
    free edge, air is kept only within ``inferior_meatus_mm`` of turbinate tissue. The slit opens behind
    the turbinate's head (its head meets the lateral wall: the dip of the cross-section there) and the floor
    passage stays open.

    Parameters
    ----------
    g : _Design
    b : _SideBlock
    sweep : _ITSweep
        The inferior turbinate's cross-section along depth.
    it, mt : ndarray of bool, shape (bx, by, bz)
        Inferior and middle turbinate tissue (the middle meatus keeps its own gap round the latter).
    passage : (ndarray, ndarray), shapes (3,) and (3,)
        The floor passage's ends (world mm).

    Returns
    -------
    ndarray of bool, shape (bx, by, bz)
        Where the air becomes lateral wall tissue.
    """
    p = g.p
    i_side = 0 if b.side == "left" else 1
    spacing = (g.voxel_mm,) * 3
    to_it = edt.edt(~it, anisotropy=spacing, black_border=False).astype(np.float32)
    to_mt = edt.edt(~mt, anisotropy=spacing, black_border=False).astype(np.float32)
    opening = np.clip((sweep.t - 0.08) / 0.12, 0.0, 1.0)  # the slit opens behind the head
    slit = (p.inferior_meatus_mm[i_side] * opening)[None, :, None].astype(np.float32)
    in_it = ((sweep.t >= 0.0) & (sweep.t <= 1.0))[None, :, None]
    common = b.sept[None] + np.float32(p.common_meatus_mm[i_side])
    # Along the tail the turbinate tapers off the lateral wall and the passage widens into the choana (the
    # nasopharyngeal meatus): the wall's tissue gives way laterally as far as the turbinate's face recedes.
    tail = (sweep.t > TAIL_TAPER_T) & (sweep.env > 0)
    recede = np.where(tail, sweep.width * (1.0 / np.maximum(sweep.env, 1e-3) - 1.0), 0.0)
    lateral = in_it & (b.ell > common + 0.3 + recede[None, :, None].astype(np.float32))
    lateral &= b.Z < np.float32(p.mt_bottom_mm + 1.0)
    p0, p1 = passage
    floor = _segment_distance(b.X, b.Y, b.Z, p0, p1) <= p.floor_passage_radius_mm
    tissue = lateral & (to_it > slit) & (to_mt > np.float32(MT_SLIT_MM)) & ~floor
    # Tissue must hang from the wall in its coronal section: a ridge left floating in the airway is air.
    solid = it | mt | (b.ell >= b.walls.W_lo[None, :, None] + 0.5) | (b.Z <= 0.0)
    in_plane = np.zeros((3, 3, 3), dtype=bool)
    in_plane[:, 1, :] = ndimage.generate_binary_structure(2, 1)
    comp, _ = ndimage.label(tissue | solid, structure=in_plane)
    attached = np.unique(comp[solid & ~tissue])
    return tissue & np.isin(comp, attached[attached > 0])


def _inferior_meatus(g: _Design, b: _SideBlock, sweep: _ITSweep) -> np.ndarray:
    """Where the side's air is inferior meatus: lateral to the turbinate's medial edge and below its axis.

    Returns
    -------
    ndarray of bool, shape (bx, by, bz)
    """
    zc = g.p.it_center_height_mm
    ell_it_med = (b.walls.W_lo - sweep.width)[None, :, None]
    in_it = ((sweep.t >= 0) & (sweep.t <= 1))[None, :, None]
    return in_it & (b.ell >= ell_it_med + 0.5) & (b.Z <= zc)


def _middle_meatus(g: _Design, b: _SideBlock) -> np.ndarray:
    """Where the side's air is middle meatus: lateral to the middle turbinate, above the inferior one.

    Returns
    -------
    ndarray of bool, shape (bx, by, bz)
    """
    ell_m3 = b.walls.ell_m[None, :, None].astype(np.float32)
    z_top3 = b.walls.z_mt_top[None, :, None].astype(np.float32)
    # The middle meatus and its entrance (atrium) just in front of the turbinate head.
    in_mt = ((b.d >= g.d_mt0 - 5.0) & (b.d <= g.d_mt1 + 0.5))[None, :, None]
    return in_mt & (b.ell >= ell_m3) & (b.Z >= _it_band(g.p)[1] + 1.0) & (b.Z <= z_top3 + 2.0)


def _build_side(g: _Design, side: Side, np_front: np.ndarray) -> _Side:
    """Build one nasal side: vestibule, nasal valve, cavity, turbinates and meatus, back to its choana.

    Parameters
    ----------
    g : _Design
        The head's design quantities on its grid of shape (nx, ny, nz).
    side : {"left", "right"}
    np_front : ndarray of bool, shape (nx, ny, nz)
        This side's part of the nasopharynx shape in front of the choana (the cavity opens into it).

    Returns
    -------
    _Side
        The side's air, labelled turbinate tissue and meatus regions on its block of the grid.
    """
    sept = _septal_surface(g, side)
    b = _side_block(g, side, sept, _wall_profiles(g, side, sept))
    # The cavity comes first: the vestibule and the floor passage aim at the centroid of its choana.
    f, f_walls = _cavity_field(g, b)
    choana_c = _choana_centroid(g, b, f < 0, np_front)
    passage = (_nostril_geometry(g, side)[0], choana_c)
    _open_floor_and_valve(g, b, f, passage)
    cavity = f < 0
    fv, vb = _vestibule_field(g, side, b, choana_c)
    air = _join_at_nasal_valve(b, f, cavity, fv, vb)
    # The turbinates hang from the lateral wall, clear of the floor passage from the nostril centre to the choana.
    it_sweep = _it_sweep(g, side, b)
    it_full = _inferior_turbinate(g, b, it_sweep, passage)
    mt_full = _middle_turbinate(g, b)
    air &= ~(it_full | mt_full)
    air &= ~_lateral_tissue(g, b, it_sweep, it_full, mt_full, passage)
    # Labelled tissue: in the cavity or its first 0.6 mm of wall, the walls taken without the cavum's narrowing
    # (the inferior turbinate's head fills the space the cavum gives up to it).
    near = np.minimum(f, f_walls) < 0.6
    return _Side(b.xs, air, it_full & near, mt_full & near, _inferior_meatus(g, b, it_sweep), _middle_meatus(g, b))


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


def _split_nasopharynx(g: _Design, np_air: np.ndarray) -> tuple[np.ndarray, dict[Side, np.ndarray]]:
    """Cut the nasopharynx shape at the choanae: in front of them each part joins its own side only.

    The septum reaches back to the choanae, so in front of them the shape is also cut along the septum.

    Parameters
    ----------
    g : _Design
    np_air : ndarray of bool, shape (nx, ny, nz)
        The nasopharynx shape (:func:`_nasopharynx`).

    Returns
    -------
    np_air : ndarray of bool, shape (nx, ny, nz)
        The nasopharynx proper, behind the choanae.
    np_front : dict of side -> ndarray of bool, shape (nx, ny, nz)
        Each side's part in front of the choanae.
    """
    X = g.x[:, None, None]
    D = g.d[None, :, None]
    mid = g.deviation[None]
    ahead = D < g.d_choana
    sept_band = np.abs(X - mid) <= g.half_thickness[None]
    np_air = np_air & ~(ahead & sept_band)
    front = np_air & ahead
    np_front = {"left": front & (X < mid), "right": front & (X >= mid)}
    return np_air & ~ahead, np_front


def _face_front(g: _Design) -> np.ndarray:
    """The exterior: the slab of outside air in front of the face plane (the same for every x).

    Returns
    -------
    ndarray of bool, shape (ny, nz)
    """
    fp, fn = g.face_point, g.face_normal
    front = ((g.y[:, None] - fp[1]) * fn[1] + (g.z[None, :] - fp[2]) * fn[2]) > 0
    # Cap the slab where it would thin out against the front of the volume (keeps it >= 10 mm deep).
    z_cap = fp[2] + (g.y[-1] - 10.0 - fp[1]) * fn[1] / -fn[2]
    front &= g.z[None, :] <= z_cap
    return front


def _reachable_air(exterior: np.ndarray, np_air: np.ndarray, sides: dict[Side, _Side],
                   air_side: dict[Side, np.ndarray], front: np.ndarray) -> np.ndarray:
    """All air that is connected to the outside: pockets not reachable from it become tissue.

    Parameters
    ----------
    exterior : ndarray of bool, shape (nx, ny, nz)
    np_air : ndarray of bool, shape (nx, ny, nz)
        The nasopharynx behind the choanae.
    sides : dict of side -> _Side
    air_side : dict of side -> ndarray of bool
        Each side's airway behind the face, on its block ``sides[side].xs``.
    front : ndarray of bool, shape (ny, nz)
        The exterior slab (:func:`_face_front`).

    Returns
    -------
    ndarray of bool, shape (nx, ny, nz)
    """
    any_air = exterior | np_air
    for side, sd in sides.items():
        any_air[sd.xs] |= air_side[side]
    # Connected with 6-connectivity (the strict one) to the exterior at the front of the volume.
    comp, _ = ndimage.label(any_air)
    outside_ids = np.unique(comp[:, -1, :][front[-1][None].repeat(any_air.shape[0], 0)])
    outside_ids = outside_ids[outside_ids > 0]
    return any_air if len(np.unique(comp)) - 1 == len(outside_ids) else np.isin(comp, outside_ids)


def _septum(g: _Design, front: np.ndarray) -> np.ndarray:
    """The septum: its mid-surface ± half-thickness (+1 mm of wall), floor to roof, nostrils to choanae.

    Returns
    -------
    ndarray of bool, shape (nx, ny, nz)
    """
    X = g.x[:, None, None]
    D = g.d[None, :, None]
    Z = g.z[None, None, :]
    mid = g.deviation[None]
    return (np.abs(X - mid) <= g.half_thickness[None] + 1.0) & (D <= g.d_choana + 0.5) \
        & (Z >= -1.5) & (Z <= g.roof[None, :, None] + 1.0) & ~front[None]


def _paint_tissue(g: _Design, labels: np.ndarray, sides: dict[Side, _Side], et: dict[Side, np.ndarray],
                  front: np.ndarray) -> None:
    """Label the tissue structures: turbinates, Eustachian tubes, then the septum where nothing else is.

    Parameters
    ----------
    g : _Design
    labels : ndarray of int16, shape (nx, ny, nz)
        The label volume, written in place.
    sides : dict of side -> _Side
    et : dict of side -> ndarray of bool, shape (nx, ny, nz)
        Eustachian tube tissue (:func:`_nasopharynx`).
    front : ndarray of bool, shape (ny, nz)
        The exterior slab (:func:`_face_front`).
    """
    for side, sd in sides.items():
        sub = labels[sd.xs]
        sub[sd.it] = _ID[("inferior_turbinate", side)]
        sub[sd.mt] = _ID[("middle_turbinate", side)]
        labels[et[side]] = _ID[("eustachian_tube", side)]
    labels[_septum(g, front) & (labels == 0)] = _ID[("septum", None)]


def _paint_air(g: _Design, labels: np.ndarray, sides: dict[Side, _Side], air_side: dict[Side, np.ndarray],
               np_air: np.ndarray, exterior: np.ndarray, keep: np.ndarray) -> None:
    """Label the air structures reachable from outside, over any tissue.

    Each side's airway is nostril in front of the nasal valve, choana in its last 4 mm, meatus in the meatus
    regions and nasal cavity elsewhere.

    Parameters
    ----------
    g : _Design
    labels : ndarray of int16, shape (nx, ny, nz)
        The label volume, written in place.
    sides : dict of side -> _Side
    air_side : dict of side -> ndarray of bool
        Each side's airway behind the face, on its block ``sides[side].xs``.
    np_air, exterior, keep : ndarray of bool, shape (nx, ny, nz)
        Nasopharynx behind the choanae, exterior, and the air reachable from outside (:func:`_reachable_air`).
    """
    X = g.x[:, None, None]
    D = g.d[None, :, None]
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


def _affine(g: _Design) -> np.ndarray:
    """Voxel index → world RAS mm of the phantom grid, shape (4, 4)."""
    affine = np.diag([g.voxel_mm, g.voxel_mm, g.voxel_mm, 1.0])
    affine[:3, 3] = [g.x[0], g.y[0], g.z[0]]
    return affine


def _nostril(g: _Design, side: Side) -> Nostril:
    """One nostril opening: centre, the face's outward normal and a 32-point elliptic rim."""
    c, u, vv, a_w, a_h = _nostril_geometry(g, side)
    th = np.linspace(0.0, 2.0 * np.pi, 32, endpoint=False)
    outline = c + (a_w * np.cos(th))[:, None] * u + (a_h * np.sin(th))[:, None] * vv
    return Nostril(side, c, g.face_normal.copy(), outline)


def _structure_boxes(labels: np.ndarray, seed: int) -> list:
    """Bounding slices of every label id (index id − 1), checking that every structure is present.

    Raises
    ------
    RuntimeError
        If a structure has no voxel: a construction bug, never a user mistake.
    """
    boxes = ndimage.find_objects(labels, max_label=max(e.id for e in LABEL_TABLE))
    missing = [e.key for e in LABEL_TABLE if boxes[e.id - 1] is None]
    if missing:
        raise RuntimeError(f"phantom seed {seed} lacks {missing}")
    return boxes


def generate_phantom(seed: int = 0, params: PhantomParams | None = None, voxel_mm: float = 0.5,
                     congestion: float = 0.0, nasal_cycle: str | None = None) -> Anatomy:
    """Generate a seeded sinonasal phantom head.

    The geometry is built decongested, as after the topical decongestant given before endoscopy;
    ``congestion`` swells the turbinate and septal mucosa towards the resting state
    (:func:`endonav.anatomy.layers.congest`, amounts in :data:`endonav.anatomy.layers.SOURCES`).

    Parameters
    ----------
    seed : int
        Seed of :meth:`PhantomParams.sample`; seed 0 is the demo head.
    params : PhantomParams, optional
        Explicit parameters (then ``seed`` is only recorded in ``source``).
    voxel_mm : float
        Isotropic voxel size in mm (0.5 by default; at most 1.0).
    congestion : float
        0 (decongested) to 1 (resting mucosa), both sides.
    nasal_cycle : {"left", "right"}, optional
        That side fully congested (1), the other at ``congestion``: the nasal cycle.

    Returns
    -------
    Anatomy
        Labels (int16, shape about 113 × 291 × 153 at 0.5 mm), RAS affine,
        the label table (a meatus swollen shut is left out), per-structure
        meshes, both nostrils and the tissue layers (:attr:`Anatomy.layers`).
    """
    from endonav.anatomy.layers import DEFAULT_MUCOSA, check_congestion, congest, congestion_by_side, layers_of

    if not (0.1 <= float(voxel_mm) <= 1.0):
        raise EndoNavError(f"phantom voxel size must be within 0.1–1.0 mm, got {voxel_mm}")
    levels = congestion_by_side(check_congestion(congestion), nasal_cycle)
    p = params if params is not None else PhantomParams.sample(seed)
    g = _design(p, float(voxel_mm))
    # Airways: the nasopharynx, cut at the choanae, and the two nasal sides that open into it.
    np_air, et = _nasopharynx(g)
    np_air, np_front = _split_nasopharynx(g, np_air)
    sides = {side: _build_side(g, side, np_front[side]) for side in ("left", "right")}
    # Outside air in front of the face; each side's airway (cavity, vestibule, front of the nasopharynx) behind it.
    front = _face_front(g)
    exterior = np.broadcast_to(front[None], (len(g.x), len(g.y), len(g.z)))
    air_side = {side: (sd.air | np_front[side][sd.xs]) & ~exterior[sd.xs] for side, sd in sides.items()}
    keep = _reachable_air(exterior, np_air, sides, air_side, front)
    # Tissue structures first (only where not air), then the air structures over them.
    labels = np.zeros(exterior.shape, dtype=np.int16)
    _paint_tissue(g, labels, sides, et, front)
    _paint_air(g, labels, sides, air_side, np_air, exterior, keep)

    affine = _affine(g)
    nostrils = {side: _nostril(g, side) for side in ("left", "right")}
    _structure_boxes(labels, seed)  # every structure is there before any swells shut
    source = {"kind": "phantom", "seed": int(seed), "params": p.to_json(), "voxel_mm": float(voxel_mm)}
    table = LABEL_TABLE
    if any(v > 0 for v in levels.values()):
        swollen = congest(labels, affine, LABEL_TABLE, levels, DEFAULT_MUCOSA)
        labels, table, layers = swollen.labels, swollen.label_table, swollen.layers
        source["congestion"] = swollen.to_json()
    else:
        layers = layers_of(labels, affine, LABEL_TABLE, DEFAULT_MUCOSA)
    boxes = ndimage.find_objects(labels, max_label=max(e.id for e in LABEL_TABLE))
    meshes = label_meshes(labels, affine, table, boxes=boxes)
    return Anatomy(labels, affine, table, nostrils, meshes, source, stored_layers=layers, mucosa=DEFAULT_MUCOSA)
