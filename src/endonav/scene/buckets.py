"""The one table of qualitative magnitude buckets, shared by the scene graph and the interpreter.

Positions in a cavity are described along its three labelled axes by a
signed, normalized number: the displacement from the cavity centre projected
on the axis, divided by the cavity's semi-axis length on it (so −1 and +1 are
the ellipsoid's ends). Each axis has a negative and a positive named end:

=====  ==============  ===============
axis   negative end     positive end
=====  ==============  ===============
EN     ``entry``        ``nasopharynx``
LS     ``lateral``      ``septal``
RF     ``roof``         ``floor``
=====  ==============  ===============

A bucket is ``"center"`` or ``"<magnitude>_<direction>"`` (for example
``"slightly_septal"``); :func:`interval` maps it deterministically to the
normalized interval ``[l, u]`` that, scaled by the cavity radii, bounds the
tip search region (paper, eq. for ``B``).
"""

from __future__ import annotations

from endonav.errors import EndoNavError

AXES: dict[str, tuple[str, str]] = {
    "EN": ("entry", "nasopharynx"),
    "LS": ("lateral", "septal"),
    "RF": ("roof", "floor"),
}
"""Axis name → (direction at the negative end, direction at the positive end)."""

DIRECTIONS: dict[str, tuple[str, int]] = {
    d: (axis, sign) for axis, ends in AXES.items() for d, sign in zip(ends, (-1, +1))
}
"""Direction name → (axis, sign): ``"roof"`` → ``("RF", -1)``."""

MAGNITUDES: dict[str, tuple[float, float]] = {
    "center": (0.0, 0.15),
    "slightly": (0.15, 0.35),
    "moderately": (0.35, 0.60),
    "considerably": (0.60, 0.85),
    "extremely": (0.85, 1.00),
}
"""Magnitude name → interval of |normalized displacement| (the last one is open above)."""

MAGNITUDE_ORDER = tuple(MAGNITUDES)


def magnitude_of(value: float) -> str:
    """Bucket name of an absolute normalized displacement."""
    a = abs(float(value))
    for name, (lo, hi) in MAGNITUDES.items():
        if a < hi:
            return name
    return MAGNITUDE_ORDER[-1]


def bucket_of(axis: str, value: float) -> str:
    """Bucket of a signed normalized value on an axis: ``"center"`` or ``"<magnitude>_<direction>"``."""
    if axis not in AXES:
        raise EndoNavError(f"unknown cavity axis {axis!r}; expected EN, LS or RF")
    mag = magnitude_of(value)
    if mag == "center":
        return "center"
    return f"{mag}_{AXES[axis][1 if value > 0 else 0]}"


def parse_bucket(bucket: str) -> tuple[str, str | None]:
    """``"slightly_septal"`` → ``("slightly", "septal")``; ``"center"`` → ``("center", None)``."""
    if bucket == "center":
        return "center", None
    mag, _, direction = bucket.partition("_")
    if mag not in MAGNITUDES or direction not in DIRECTIONS:
        raise EndoNavError(
            f"unknown region bucket {bucket!r}; expected 'center' or <magnitude>_<direction> with magnitude in "
            f"{', '.join(m for m in MAGNITUDE_ORDER if m != 'center')} and direction in {', '.join(DIRECTIONS)}"
        )
    return mag, direction


def interval(axis: str, bucket: str) -> tuple[float, float]:
    """Signed normalized interval ``[l, u]`` of a bucket on an axis.

    Raises
    ------
    EndoNavError
        When the bucket's direction is not one of the axis's two ends.
    """
    mag, direction = parse_bucket(bucket)
    lo, hi = MAGNITUDES[mag]
    if direction is None:
        return (-hi, hi)
    b_axis, sign = DIRECTIONS[direction]
    if b_axis != axis:
        raise EndoNavError(f"bucket {bucket!r} is not on axis {axis} (its direction is on {b_axis})")
    return (lo, hi) if sign > 0 else (-hi, -lo)


def phrase(axis: str, value: float) -> str:
    """Words for a signed value: ``"slightly toward the septum"``, ``"at the center"``."""
    bucket = bucket_of(axis, value)
    mag, direction = parse_bucket(bucket)
    if direction is None:
        return "near the center"
    return f"{mag} toward the {DIRECTION_NOUNS[direction]}"


DIRECTION_NOUNS = {
    "entry": "entry side",
    "nasopharynx": "nasopharynx",
    "lateral": "lateral wall",
    "septal": "septum",
    "roof": "roof",
    "floor": "floor",
}
