"""Small hand-made two-cavity heads for loader tests (independent of the phantom).

Geometry (RAS mm): two nasal cavities with elliptical cross-sections at
x = ±7 mm running from y = 10 to y = 80 (anterior), a septum between them,
a nasopharynx behind them (y < 10) joining both, an inferior turbinate on each
lateral wall and, optionally, a maxillary sinus lateral to each cavity. Every
voxel has one label.
"""

from __future__ import annotations

import numpy as np

from endonav.anatomy.meshing import label_meshes
from endonav.anatomy.model import Anatomy, LabelEntry, Nostril

# default ids (any order may be chosen by the caller)
IDS = {
    "nasal_cavity_left": 1, "nasal_cavity_right": 2, "septum": 3, "nasopharynx": 4,
    "inferior_turbinate_left": 5, "inferior_turbinate_right": 6,
}
SINUS_IDS = {"maxillary_sinus_left": 7, "maxillary_sinus_right": 8}
CAVITY_Y = (10.0, 80.0)
CAVITY_X = 7.0  # |x| of the cavity axis
CAVITY_RX, CAVITY_RZ, CAVITY_Z = 4.5, 16.0, 22.0


def grid(spacing_mm=1.0, with_sinuses: bool = False):
    """World coordinates of the voxel centres and the voxel-to-RAS affine.

    ``spacing_mm`` is one voxel size or three (i, j, k), e.g. NasalSeg's (0.586, 0.586, 1.5).

    Returns
    -------
    xyz : ndarray, shape (I, J, K, 3)
    affine : ndarray, shape (4, 4)
    """
    half_x = 40.0 if with_sinuses else 16.0
    lo = np.array([-half_x, -16.0, 2.0])
    hi = np.array([half_x, 86.0, 44.0])
    sp = np.broadcast_to(np.asarray(spacing_mm, dtype=float), (3,))
    n = np.ceil((hi - lo) / sp).astype(int) + 1
    affine = np.diag([*sp, 1.0])
    affine[:3, 3] = lo
    ii, jj, kk = np.meshgrid(*[np.arange(m) for m in n], indexing="ij")
    xyz = np.stack([ii, jj, kk], -1) * sp + lo
    return xyz, affine


def masks(xyz: np.ndarray, with_sinuses: bool = False) -> dict[str, np.ndarray]:
    """Boolean mask per structure key (disjoint)."""
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    out = {}
    in_len = (y >= CAVITY_Y[0]) & (y <= CAVITY_Y[1])
    for side, sx in (("left", -1.0), ("right", 1.0)):
        cav = in_len & (((x - sx * CAVITY_X) / CAVITY_RX) ** 2 + ((z - CAVITY_Z) / CAVITY_RZ) ** 2 <= 1.0)
        turb = cav & (((x - sx * (CAVITY_X + 3.5)) / 2.5) ** 2 + ((z - 12.0) / 3.5) ** 2 <= 1.0) \
            & (y >= 25) & (y <= 65)
        out[f"nasal_cavity_{side}"] = cav & ~turb
        out[f"inferior_turbinate_{side}"] = turb
        if with_sinuses:
            out[f"maxillary_sinus_{side}"] = ((x - sx * 26.0) / 8.0) ** 2 + ((y - 50.0) / 14.0) ** 2 \
                + ((z - 18.0) / 10.0) ** 2 <= 1.0
    out["septum"] = in_len & (np.abs(x) <= 2.0) & (np.abs(z - CAVITY_Z) <= CAVITY_RZ + 1)
    out["nasopharynx"] = (y < CAVITY_Y[0]) & (y >= -12.0) & (np.abs(x) <= 12.0) & (z >= 8.0) & (z <= 36.0)
    return out


def label_volume(spacing_mm=1.0, ids: dict[str, int] | None = None, with_sinuses: bool = False):
    """Label volume and affine with the given ids per structure key (absent keys are left out)."""
    ids = dict(ids or {**IDS, **(SINUS_IDS if with_sinuses else {})})
    xyz, affine = grid(spacing_mm, with_sinuses)
    labels = np.zeros(xyz.shape[:3], np.int16)
    for key, m in masks(xyz, with_sinuses).items():
        if key in ids:
            labels[m] = ids[key]
    return labels, affine


def table_for(ids: dict[str, int]) -> tuple[LabelEntry, ...]:
    """Label table for structure-key -> id."""
    from endonav.anatomy.ontology import STRUCTURES, parse_structure_key

    out = []
    for key, i in ids.items():
        s, side = parse_structure_key(key)
        out.append(LabelEntry(i, s, side, STRUCTURES[s].kind))
    return tuple(sorted(out, key=lambda e: e.id))


def expected_nostril(side: str) -> Nostril:
    """The anterior opening of a cavity as drawn: ellipse at y = 80 mm."""
    sx = -1.0 if side == "left" else 1.0
    t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    outline = np.stack([sx * CAVITY_X + CAVITY_RX * np.cos(t), np.full_like(t, CAVITY_Y[1]),
                        CAVITY_Z + CAVITY_RZ * np.sin(t)], 1)
    return Nostril(side, np.array([sx * CAVITY_X, CAVITY_Y[1], CAVITY_Z]), np.array([0.0, 1.0, 0.0]), outline)


def two_cavity_anatomy(spacing_mm: float = 1.0) -> Anatomy:
    """A complete small Anatomy (labels, table, meshes, nostrils) for round-trip tests."""
    labels, affine = label_volume(spacing_mm)
    table = table_for(IDS)
    meshes = label_meshes(labels, affine, table)
    nostrils = {s: expected_nostril(s) for s in ("left", "right")}
    return Anatomy(labels, affine, table, nostrils, meshes, {"type": "synthetic", "spacing_mm": spacing_mm})
