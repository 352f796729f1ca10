"""Region prediction: where the endoscope tip should be to see a structure through the nostril.

The region is one bucket per cavity axis (``EN``, ``LS``, ``RF``) of the
shared bucket table (:mod:`endonav.scene.buckets`); the viewpoint stage maps
each bucket to its normalized interval and scales it by the cavity radii.

The rule (in "bucket steps": the signed ordinal of a bucket along its axis,
from −4 = ``extremely_<negative end>`` through 0 = ``center`` to
+4 = ``extremely_<positive end>``), applied to the structure's location in its
cavity frame (:meth:`endonav.command.validate.SceneView.location`: the
structure's ellipsoid centre projected on the cavity axes and normalized by
the cavity radii; the scene graph's ``location`` descriptor, the surface point
closest to the cavity centre, is used only when the frames are missing, since
for large structures such as the inferior turbinate that point collapses onto
the cavity centre):

* ``EN``: one step toward the entry (the scope looks forward along the
  corridor, so it stands in front of what it looks at);
* ``LS``: one step toward the cavity centre (a lateral-wall turbinate is seen
  from a bit septal of it, the septum from a bit lateral of it; a central
  structure stays central);
* ``RF``: the structure's own level, kept off the wall (at most
  ``considerably``), so the tip looks at it level rather than from the roof or
  floor.

Structure parts add one more step on an axis ("head of the middle turbinate":
toward the entry; "nasal floor": toward the floor). This gives, for example,
the tip in front of and medial to a turbinate, and for the nasopharynx and
Eustachian tube a tip toward the nasopharynx end of the corridor at the
structure's (floor-ish) level.

Without a head, locations come from :data:`TYPICAL_LOCATIONS`, an atlas of
typical normalized locations of the phantom's structures (used by
``endonav interpret`` without ``--head``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from endonav.command.objective import Region
from endonav.scene.buckets import (
    AXES,
    DIRECTIONS,
    MAGNITUDE_ORDER,
    bucket_of,
    parse_bucket,
)

TYPICAL_LOCATIONS: dict[str, dict[str, float]] = {
    # Ellipsoid-centre locations measured on phantom heads 0 and 3 (both sides), rounded.
    "nasal_cavity": {"EN": 0.0, "LS": 0.13, "RF": -0.11},
    "septum": {"EN": -0.1, "LS": 0.78, "RF": -0.13},
    "inferior_turbinate": {"EN": 0.05, "LS": -0.49, "RF": 0.0},
    "middle_turbinate": {"EN": -0.2, "LS": -0.2, "RF": -0.65},
    "inferior_meatus": {"EN": 0.08, "LS": -0.43, "RF": 0.39},
    "middle_meatus": {"EN": -0.17, "LS": -0.4, "RF": -0.45},
    "nasopharynx": {"EN": 1.05, "LS": 0.95, "RF": 0.26},
    "eustachian_tube": {"EN": 1.0, "LS": -0.53, "RF": 0.24},
    "choana": {"EN": 0.79, "LS": 0.2, "RF": 0.18},
}
"""Atlas: structure → typical signed normalized location in its cavity frame (used without a head)."""

_MAX_STEP = len(MAGNITUDE_ORDER) - 1
_RF_MAX_STEP = MAGNITUDE_ORDER.index("considerably")


def bucket_step(axis: str, bucket: str) -> int:
    """Signed ordinal of a bucket on its axis: ``"slightly_septal"`` on LS → +1, ``"center"`` → 0."""
    mag, direction = parse_bucket(bucket)
    if direction is None:
        return 0
    d_axis, sign = DIRECTIONS[direction]
    if d_axis != axis:
        raise ValueError(f"bucket {bucket!r} is not on axis {axis}")
    return sign * MAGNITUDE_ORDER.index(mag)


def step_bucket(axis: str, step: int) -> str:
    """Inverse of :func:`bucket_step` (clamped to ±4)."""
    step = max(-_MAX_STEP, min(_MAX_STEP, int(step)))
    if step == 0:
        return "center"
    return f"{MAGNITUDE_ORDER[abs(step)]}_{AXES[axis][1 if step > 0 else 0]}"


def predict_region(location: Mapping[str, float], bias: Iterable[tuple[str, str]] = ()) -> Region:
    """Tip region from which a structure at ``location`` is best seen (rule in the module docstring).

    Parameters
    ----------
    location : mapping {"EN", "LS", "RF"} -> float
        The structure's signed normalized location in its cavity frame.
    bias : iterable of (axis, direction)
        Extra one-step shifts for structure parts, e.g. ``[("EN", "entry")]``.

    Returns
    -------
    Region
    """
    steps = {axis: bucket_step(axis, bucket_of(axis, float(location[axis]))) for axis in AXES}
    steps["EN"] -= 1
    if steps["LS"] != 0:
        steps["LS"] -= 1 if steps["LS"] > 0 else -1
    steps["RF"] = max(-_RF_MAX_STEP, min(_RF_MAX_STEP, steps["RF"]))
    for axis, direction in bias:
        d_axis, sign = DIRECTIONS[direction]
        steps[d_axis] += sign
    return Region(**{axis: step_bucket(axis, s) for axis, s in steps.items()})
