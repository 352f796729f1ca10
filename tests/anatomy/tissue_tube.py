"""A one-nostril straight tube nose with explicit tissue layers, for the tissue-aware safety tests.

Local frame (RAS mm, before :func:`tube_anatomy`'s optional placement): the
left nostril opens at ``y = NOSTRIL_Y`` (a voxel face) with normal +y, a
cylindrical vestibule of radius ``VESTIBULE_MM`` runs back to ``y = −4`` and
a cavity tube of air radius ``air_mm`` back to ``y = −36`` along the axis
``x = z = 0``. The tube's wall is mucosa ``mucosa_mm`` thick, then bone; the
vestibule and the face are hard (skin over cartilage, other tissue). Air in
front of the face is ``exterior``. Tissue medial to the axis (x > 0) is the
septum, lateral tissue is unlabelled (label 0). Voxels of ``VOXEL_MM``.
"""

from __future__ import annotations

import functools

import numpy as np

from endonav.anatomy.layers import LAYER_AIR, LAYER_HARD, LAYER_MUCOSA, LAYER_OTHER
from endonav.anatomy.model import Anatomy, LabelEntry, Nostril

VOXEL_MM = 0.25
NOSTRIL_Y = 0.125  # the face between the voxel centres y = 0 and y = 0.25
VESTIBULE_MM = 3.0
VESTIBULE_END_Y = -4.0
CAVITY_END_Y = -36.0
IDS = {("nasal_cavity", "left"): 1, ("nostril", "left"): 2, ("exterior", "left"): 3, ("septum", None): 4}
KINDS = {"nasal_cavity": "air", "nostril": "air", "exterior": "air", "septum": "tissue"}


def voxel_grid(lo: np.ndarray, hi: np.ndarray, voxel_mm: float = VOXEL_MM):
    """A box from ``lo`` to ``hi`` (mm) sampled every ``voxel_mm``: its shape, affine and the x, y, z of each voxel."""
    shape = np.round((hi - lo) / voxel_mm).astype(int) + 1
    affine = np.diag([voxel_mm, voxel_mm, voxel_mm, 1.0])
    affine[:3, 3] = lo
    ii, jj, kk = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij")
    return shape, affine, lo[0] + voxel_mm * ii, lo[1] + voxel_mm * jj, lo[2] + voxel_mm * kk


@functools.lru_cache(maxsize=8)
def tube_anatomy(air_mm: float = 1.5, mucosa_mm: float = 1.5, world_T_local: tuple | None = None) -> Anatomy:
    """The tube nose; ``world_T_local`` (a flattened 4×4, hashable) places it rigidly in the world."""
    shape, affine, x, y, z = voxel_grid(np.array([-6.0, -40.0, -6.0]), np.array([6.0, 30.0, 6.0]))
    rho = np.hypot(x, z)
    labels = np.where(x > 0, IDS[("septum", None)], 0).astype(np.int16)
    vestibule = (y > VESTIBULE_END_Y) & (y < NOSTRIL_Y) & (rho <= VESTIBULE_MM)
    cavity = (y >= CAVITY_END_Y) & (y <= VESTIBULE_END_Y) & (rho <= air_mm)
    exterior = y > NOSTRIL_Y
    labels[cavity] = IDS[("nasal_cavity", "left")]
    labels[vestibule] = IDS[("nostril", "left")]
    labels[exterior] = IDS[("exterior", "left")]
    air = cavity | vestibule | exterior
    layers = np.full(shape, LAYER_HARD, np.uint8)
    layers[(y > VESTIBULE_END_Y) & (rho > VESTIBULE_MM + 1.0)] = LAYER_OTHER  # the face: skin over soft tissue
    lining = (y <= VESTIBULE_END_Y) & (y >= CAVITY_END_Y - mucosa_mm) & (rho <= air_mm + mucosa_mm)
    layers[lining] = LAYER_MUCOSA
    layers[air] = LAYER_AIR
    table = tuple(LabelEntry(i, s, side, KINDS[s]) for (s, side), i in IDS.items())
    t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    outline = np.stack([VESTIBULE_MM * np.cos(t), np.full_like(t, NOSTRIL_Y), VESTIBULE_MM * np.sin(t)], axis=1)
    nostrils = {"left": Nostril("left", np.array([0.0, NOSTRIL_Y, 0.0]), np.array([0.0, 1.0, 0.0]), outline)}
    head = Anatomy(labels, affine, table, nostrils, {}, {"synthetic": "tissue_tube", "air_mm": air_mm,
                                                         "mucosa_mm": mucosa_mm}, stored_layers=layers)
    if world_T_local is not None:
        head = head.transformed(np.asarray(world_T_local, dtype=float).reshape(4, 4))
    return head


def placed_like(nostril: Nostril) -> tuple:
    """``world_T_local`` putting the tube's nostril on ``nostril`` (centre and normal), as a hashable tuple."""
    n = np.asarray(nostril.normal, float)
    a = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    ex = np.cross(n, a)
    ex /= np.linalg.norm(ex)
    ez = np.cross(ex, n)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = ex, n, ez  # local +y → the nostril normal
    T[:3, 3] = np.asarray(nostril.center_mm, float) - T[:3, :3] @ np.array([0.0, NOSTRIL_Y, 0.0])
    return tuple(T.ravel())


def tissue_view(base: Anatomy, model, navigable_mm: float = 100.0) -> Anatomy:
    """A planner-style tissue view of ``base`` whose ``sdf`` claims everything is ``navigable_mm`` clear.

    An independent check that read the view's field would see no contact at all.
    """
    import copy

    view = copy.copy(base)
    view.__dict__ = {k: v for k, v in base.__dict__.items() if k != "_derived"}  # own caches
    view.__dict__["sdf"] = np.full(base.labels.shape, navigable_mm, np.float32)
    view.tissue_of = (base, model)
    return view
