"""Surface meshes of labelled structures by marching cubes.

Each structure's mesh is the boundary of its voxels, in world mm, closed
(the mask is padded before marching cubes) and oriented to face the airway
(see :mod:`endonav.anatomy.model`).
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy import ndimage
from skimage import measure

from endonav.errors import EndoNavError


def mask_surface(mask: np.ndarray, affine: np.ndarray, *, faces_air: bool, smooth_sigma_vox: float = 0.6,
                 step: int = 1) -> trimesh.Trimesh:
    """Closed surface of a boolean mask in world mm.

    Parameters
    ----------
    mask : ndarray of bool, shape (I, J, K)
    affine : ndarray, shape (4, 4)
        Voxel to world mm.
    faces_air : bool
        True for an air structure: normals point into the mask (the viewer is
        inside it). False for tissue: normals point out of the mask.
    smooth_sigma_vox : float
        Gaussian smoothing of the indicator before the 0.5 iso-surface, in
        voxels, so that the surface is not staircased (0 for none).
    step : int
        Marching-cubes step size in voxels (1 = full resolution).

    Returns
    -------
    trimesh.Trimesh
        Watertight mesh.
    """
    idx = np.argwhere(mask)
    if len(idx) == 0:
        raise EndoNavError("cannot mesh an empty label: it has no voxels")
    pad = 3
    lo = np.maximum(idx.min(0) - pad, 0)
    hi = idx.max(0) + pad + 1
    crop = mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]].astype(np.float32)
    crop = np.pad(crop, 2)  # guarantees a closed surface at the volume border
    if smooth_sigma_vox > 0:
        crop = ndimage.gaussian_filter(crop, smooth_sigma_vox)
    verts, faces, _, _ = measure.marching_cubes(crop, 0.5, step_size=step, allow_degenerate=False)
    verts = verts - 2 + lo  # back to voxel indices of the full volume
    world = verts @ np.asarray(affine)[:3, :3].T + np.asarray(affine)[:3, 3]
    mesh = trimesh.Trimesh(world, faces, process=True)
    # skimage orients normals toward decreasing values (out of the mask) in index space;
    # a reflecting affine flips that, so fix orientation by the signed volume instead.
    if mesh.volume < 0:
        mesh.invert()
    if faces_air:
        mesh.invert()
    return mesh


def label_meshes(labels: np.ndarray, affine: np.ndarray, label_table, *, smooth_sigma_vox: float = 0.6,
                 step: int = 1) -> dict[str, trimesh.Trimesh]:
    """One mesh per label-table entry, keyed by structure key."""
    out = {}
    for e in label_table:
        m = labels == e.id
        if not m.any():
            continue
        out[e.key] = mask_surface(m, affine, faces_air=(e.kind == "air"), smooth_sigma_vox=smooth_sigma_vox,
                                  step=step)
    return out
