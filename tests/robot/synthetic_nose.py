"""A small box-shaped two-sided nose for robot/sim tests (real SDF, real nostrils).

Face plane at y = 10 mm (nostrils there, normal +y), cavities y in [-80, 0],
septum |x| < 2, nasopharynx y in [-95, -80]; exterior air in front of the face.
"""

from __future__ import annotations

import numpy as np

from endonav.anatomy.model import Anatomy, LabelEntry, Nostril

SPACING_MM = 0.75
FACE_Y_MM = 10.0


def synthetic_nose() -> Anatomy:
    origin = np.array([-25.0, -100.0, -25.0])
    shape = (67, 187, 73)
    i, j, k = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij")
    x, y, z = (origin[0] + SPACING_MM * i, origin[1] + SPACING_MM * j, origin[2] + SPACING_MM * k)
    labels = np.zeros(shape, dtype=np.int16)
    labels[(y > FACE_Y_MM) & (x < 0)] = 5
    labels[(y > FACE_Y_MM) & (x >= 0)] = 6
    for sid, sx, lab_cav, lab_nos in ((-1, -9.0, 1, 3), (1, 9.0, 2, 4)):
        side_x = (x * sid > 2) & (x * sid < 16)
        labels[side_x & (y > -80) & (y <= 0) & (z > -15) & (z < 25)] = lab_cav
        hole = ((x - sx) / 5.5) ** 2 + (z / 9.5) ** 2 <= 1
        labels[hole & (y > 0) & (y <= FACE_Y_MM)] = lab_nos
    labels[(np.abs(x) < 16) & (y > -95) & (y <= -80) & (z > -15) & (z < 15)] = 7
    labels[(np.abs(x) <= 2) & (y > -80) & (y <= 0)] = 8
    table = (
        LabelEntry(1, "nasal_cavity", "left", "air"), LabelEntry(2, "nasal_cavity", "right", "air"),
        LabelEntry(3, "nostril", "left", "air"), LabelEntry(4, "nostril", "right", "air"),
        LabelEntry(5, "exterior", "left", "air"), LabelEntry(6, "exterior", "right", "air"),
        LabelEntry(7, "nasopharynx", None, "air"), LabelEntry(8, "septum", None, "tissue"),
    )
    affine = np.eye(4)
    affine[:3, :3] *= SPACING_MM
    affine[:3, 3] = origin
    nostrils = {}
    for side, sx in (("left", -9.0), ("right", 9.0)):
        t = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        outline = np.stack([sx + 5.5 * np.cos(t), np.full_like(t, FACE_Y_MM), 9.5 * np.sin(t)], axis=1)
        nostrils[side] = Nostril(side, np.array([sx, FACE_Y_MM, 0.0]), np.array([0.0, 1.0, 0.0]), outline)
    return Anatomy(labels, affine, table, nostrils, {}, {"synthetic": "box nose"})
