"""A small synthetic two-cavity head for scene-graph tests (1 mm voxels, RAS world).

Each cavity is a box beside a midline septum, with an inferior and a middle
turbinate hanging from the lateral wall, the meatus air under/lateral to
them, a nostril in front, a choana behind and a shared nasopharynx holding
the Eustachian tube cushions. ``shift_mm`` moves the right side's turbinates
so the head is not exactly symmetric.
"""

from __future__ import annotations

import numpy as np

from endonav.anatomy.meshing import label_meshes
from endonav.anatomy.model import Anatomy, LabelEntry, Nostril

IDS = {
    "nasal_cavity": (1, 2), "inferior_turbinate": (3, 4), "middle_turbinate": (5, 6),
    "inferior_meatus": (7, 8), "middle_meatus": (9, 10), "choana": (11, 12), "nostril": (13, 14),
    "eustachian_tube": (15, 16), "exterior": (17, 18),
}
SEPTUM, NASOPHARYNX = 19, 20
KINDS = {"inferior_turbinate": "tissue", "middle_turbinate": "tissue", "eustachian_tube": "tissue"}


def synthetic_head(shift_mm: float = 1.0, *, with_meshes: bool = True, nasalseg: bool = False) -> Anatomy:
    """The synthetic head; ``nasalseg=True`` keeps only cavities (meatuses merged in) and nasopharynx."""
    lo = np.array([-20.0, -52.0, -26.0])
    shape = (41, 111, 51)  # x -20..20, y -52..58, z -26..24
    affine = np.eye(4)
    affine[:3, 3] = lo
    x, y, z = np.meshgrid(*[lo[a] + np.arange(shape[a]) for a in range(3)], indexing="ij")
    labels = np.zeros(shape, np.int16)
    table = []
    nostrils = {}
    for side, sx, k in (("left", -1.0, 0), ("right", 1.0, 1)):
        d = shift_mm if side == "right" else 0.0
        ax = sx * x  # lateral distance from the midline, positive on both sides
        cav = (ax >= 2) & (ax <= 13) & (np.abs(y) <= 35) & (np.abs(z) <= 20)
        labels[cav] = IDS["nasal_cavity"][k]
        it = ((ax - 12) / 4.5) ** 2 + ((y - d) / 26) ** 2 + ((z + 9) / 4) ** 2 <= 1
        mt = ((ax - 12) / 4.5) ** 2 + ((y - 6 - d) / 18) ** 2 + ((z - 4) / 3.5) ** 2 <= 1
        im = cav & ~it & (ax >= 8) & (z <= -10) & (np.abs(y - d) <= 24)
        mm = cav & ~mt & ~it & (ax >= 8) & (z >= -3) & (z <= 2) & (np.abs(y - 6 - d) <= 16)
        labels[im] = IDS["inferior_meatus"][k]
        labels[mm] = IDS["middle_meatus"][k]
        labels[cav & it] = IDS["inferior_turbinate"][k]
        labels[cav & mt] = IDS["middle_turbinate"][k]
        nos = (ax >= 4) & (ax <= 11) & (y > 35) & (y <= 41) & (z >= -19) & (z <= -11)
        labels[nos] = IDS["nostril"][k]
        ext = (ax >= 0.5) & (y > 41) & (y <= 56) & (np.abs(z) <= 20)
        labels[ext] = IDS["exterior"][k]
        cho = (ax >= 2) & (ax <= 13) & (y < -35) & (y >= -39) & (z >= -20) & (z <= 4)
        labels[cho] = IDS["choana"][k]
        nostrils[side] = Nostril(side, np.array([sx * 7.5, 41.0, -15.0]), np.array([0.0, 1.0, 0.0]),
                                 np.array([[sx * 4, 41, -19], [sx * 11, 41, -19], [sx * 11, 41, -11],
                                           [sx * 4, 41, -11]], float))
        for s, ids in IDS.items():
            table.append(LabelEntry(ids[k], s, side, KINDS.get(s, "air")))
    labels[(np.abs(x) < 2) & (np.abs(y) <= 35) & (np.abs(z) <= 20)] = SEPTUM
    naso = (np.abs(x) <= 14) & (y < -39) & (y >= -50) & (z >= -20) & (z <= 4)
    labels[naso] = NASOPHARYNX
    for side, sx, k in (("left", -1.0, 0), ("right", 1.0, 1)):
        et = ((x - sx * 13) ** 2 + (y + 45) ** 2 + (z + 6) ** 2 <= 3.5**2) & naso
        labels[et] = IDS["eustachian_tube"][k]
    table += [LabelEntry(SEPTUM, "septum", None, "tissue"), LabelEntry(NASOPHARYNX, "nasopharynx", None, "air")]
    if nasalseg:
        merge = {IDS[s][k]: IDS["nasal_cavity"][k] for s in ("inferior_meatus", "middle_meatus", "choana", "nostril")
                 for k in (0, 1)}
        drop = [IDS[s][k] for s in ("exterior",) for k in (0, 1)] + [SEPTUM] + \
               [IDS[s][k] for s in ("inferior_turbinate", "middle_turbinate", "eustachian_tube") for k in (0, 1)]
        for a, b in merge.items():
            labels[labels == a] = b
        labels[np.isin(labels, drop)] = 0
        keep = {IDS["nasal_cavity"][0], IDS["nasal_cavity"][1], NASOPHARYNX}
        table = [e for e in table if e.id in keep]
        nostrils = {}
    meshes = label_meshes(labels, affine, table) if with_meshes else {}
    return Anatomy(labels, affine, tuple(table), nostrils, meshes, {"synthetic": True})
