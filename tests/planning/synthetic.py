"""A small synthetic two-sided nose for planning tests (independent of the phantom).

Each side: an exterior slab in front of the face, an elliptic nostril tube, a
box-shaped cavity with a cylindrical "turbinate" bulging from the lateral wall,
a shared nasopharynx behind both cavities, and a septum between the sides.
World frame RAS mm (nostrils anterior, +y), 0.5 mm voxels.
"""

from __future__ import annotations

import functools

import numpy as np

from endonav.anatomy.meshing import label_meshes
from endonav.anatomy.model import Anatomy, LabelEntry, Nostril

VOXEL_MM = 0.5
LO = np.array([-20.0, -60.0, -14.0])
HI = np.array([20.0, 30.0, 24.0])

IDS = {
    ("nasal_cavity", "left"): 1, ("nasal_cavity", "right"): 2,
    ("nostril", "left"): 3, ("nostril", "right"): 4,
    ("exterior", "left"): 5, ("exterior", "right"): 6,
    ("nasopharynx", None): 7, ("septum", None): 8,
    ("middle_turbinate", "left"): 9, ("middle_turbinate", "right"): 10,
}
NOSTRIL_Y = 15.0
NOSTRIL_SEMI = (5.0, 4.0)  # x, z semi-axes of the elliptic opening


@functools.lru_cache(maxsize=2)
def tube_nose(with_meshes: bool = True) -> Anatomy:
    shape = np.round((HI - LO) / VOXEL_MM).astype(int) + 1
    affine = np.eye(4)
    affine[:3, :3] *= VOXEL_MM
    affine[:3, 3] = LO
    ii, jj, kk = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij")
    x, y, z = (LO[0] + VOXEL_MM * ii, LO[1] + VOXEL_MM * jj, LO[2] + VOXEL_MM * kk)
    labels = np.zeros(shape, dtype=np.int16)
    for side, sx in (("left", -1.0), ("right", 1.0)):
        cx = 8.0 * sx
        lateral = (x * sx >= 2.0) & (x * sx <= 14.0)
        cavity = lateral & (y >= -40) & (y <= 10) & (z >= -10) & (z <= 20)
        turb = ((x - 14.0 * sx) ** 2 + (z - 2.0) ** 2 <= 4.0 ** 2) & (y >= -30) & (y <= 0)
        nos = (((x - cx) / NOSTRIL_SEMI[0]) ** 2 + (z / NOSTRIL_SEMI[1]) ** 2 <= 1) & (y > 10) & (y <= NOSTRIL_Y)
        ext = (y > NOSTRIL_Y) & (x * sx >= 0)
        labels[cavity & ~turb] = IDS[("nasal_cavity", side)]
        labels[cavity & turb] = IDS[("middle_turbinate", side)]
        labels[nos] = IDS[("nostril", side)]
        labels[ext & (labels == 0)] = IDS[("exterior", side)]
    naso = (y >= -55) & (y < -40) & (np.abs(x) <= 14) & (z >= -5) & (z <= 15)
    labels[naso] = IDS[("nasopharynx", None)]
    septum = (np.abs(x) < 2.0) & (y >= -40) & (y <= 10) & (z >= -10) & (z <= 20)
    labels[septum] = IDS[("septum", None)]
    kinds = {"nasal_cavity": "air", "nostril": "air", "exterior": "air", "nasopharynx": "air",
             "septum": "tissue", "middle_turbinate": "tissue"}
    table = tuple(LabelEntry(i, s, side, kinds[s]) for (s, side), i in IDS.items())
    t = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    nostrils = {}
    for side, sx in (("left", -1.0), ("right", 1.0)):
        c = np.array([8.0 * sx, NOSTRIL_Y + 0.25, 0.0])
        outline = np.stack([c[0] + NOSTRIL_SEMI[0] * np.cos(t), np.full_like(t, c[1]),
                            NOSTRIL_SEMI[1] * np.sin(t)], axis=1)
        nostrils[side] = Nostril(side, c, np.array([0.0, 1.0, 0.0]), outline)
    anatomy = Anatomy(labels, affine, table, nostrils, {}, {"synthetic": "tube_nose"})
    if with_meshes:
        anatomy.meshes = label_meshes(labels, affine, table, smooth_sigma_vox=0.0)
    return anatomy
