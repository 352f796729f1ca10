"""The straight entry and exit stretch on the nostril axis.

Every pass starts outside the face with the shaft on the nostril's inward
axis and advances just past the opening; the viewpoint stage starts its
searches from the same inside pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from endonav.access.freespace import narrowest_note, segment_clearance
from endonav.endoscope.frames import ROOF_UP, roll_for
from endonav.endoscope.scope import ScopePose
from endonav.errors import EndoNavError

if TYPE_CHECKING:
    from endonav.access.context import SideContext

__all__ = ["EntryAxis", "entry_axis"]


@dataclass(frozen=True)
class EntryAxis:
    """The straight entry/exit stretch on the nostril axis.

    Attributes
    ----------
    outside : ScopePose
        Tip in the exterior slab, shaft along the inward nostril axis.
    inside : ScopePose
        Tip just past the opening, same shaft.
    """

    outside: ScopePose
    inside: ScopePose

    def to_json(self) -> dict:
        return {"outside": self.outside.to_json(), "inside": self.inside.to_json()}


def entry_axis(ctx: SideContext, outside_mm: float = 10.0, inside_mm: float = 3.0, up=ROOF_UP) -> EntryAxis:
    """Entry start (outside the nostril) and entry end (inside it) on the nostril axis.

    Each distance is reduced (in 0.5 mm steps, to at least 0.5 mm) until the
    axis segment from it to the opening centre keeps ``φ ≥ ctx.clearance_mm``.

    Parameters
    ----------
    ctx : SideContext
        The anatomy, the nostril, the scope (its optics for the poses) and the clearance.
    outside_mm, inside_mm : float
        Longest distance of the entry start outside, and of its end inside, the opening.
    up : array_like, shape (3,)
        The anatomy's up for the image-up roll.

    Raises
    ------
    EndoNavError
        When the scope cannot pass the nostril on its axis.
    """
    anatomy, side, scope, clearance_mm = ctx.anatomy, ctx.side, ctx.scope, ctx.clearance_mm
    if side not in anatomy.nostrils:
        raise EndoNavError(f"this anatomy has no {side} nostril; it has: {', '.join(anatomy.nostrils) or 'none'}")
    nos = anatomy.nostrils[side]
    c, n = np.asarray(nos.center_mm, dtype=float), np.asarray(nos.normal, dtype=float)
    step = 0.25 * float(anatomy.spacing_mm.min())

    def longest(direction, dist):
        d = dist
        while d >= 0.5:
            # Every ¼ voxel, and at least the midpoint.
            if segment_clearance(anatomy, c[None], (c + direction * d)[None], min(step, 0.5 * d))[0] >= clearance_mm:
                return d
            d -= 0.5
        why = narrowest_note(anatomy, side, clearance_mm, scope.radius_mm, ctx.grid_step_mm)
        raise EndoNavError(
            f"the scope (clearance {clearance_mm:.2f} mm) cannot pass the {side} nostril along its axis; "
            f"expected a thinner scope or a smaller margin{why}")

    d_out = longest(n, outside_mm)
    d_in = longest(-n, inside_mm)
    axis = -n
    roll = roll_for(axis, None, np.asarray(up, dtype=float))
    mk = lambda p: ScopePose(p, axis.copy(), roll.copy(), scope.optics_deg)  # noqa: E731
    return EntryAxis(mk(c + d_out * n), mk(c - d_in * n))
