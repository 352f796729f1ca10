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

_PAD = 3  # voxels of context kept around a structure's bounding box before smoothing


def _box_crop(box, shape) -> tuple[np.ndarray, np.ndarray]:
    """Voxel range ``[lo, hi)`` of a bounding box (slices) grown by ``_PAD`` and clipped to the volume."""
    lo = np.maximum([b.start - _PAD for b in box], 0)
    hi = np.minimum([b.stop + _PAD for b in box], shape)
    return lo, hi


def _crop_surface(crop: np.ndarray, lo: np.ndarray, affine: np.ndarray, faces_air: bool, smooth_sigma_vox: float,
                  step: int) -> trimesh.Trimesh:
    """Closed surface of a boolean crop whose first voxel is ``lo`` of the full volume."""
    crop = np.pad(crop.astype(np.float32), 2)  # guarantees a closed surface at the volume border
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
    mask = np.asarray(mask, dtype=bool)
    (box,) = ndimage.find_objects(mask.view(np.uint8), max_label=1)
    if box is None:
        raise EndoNavError("cannot mesh an empty label: it has no voxels")
    lo, hi = _box_crop(box, mask.shape)
    return _crop_surface(mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]], lo, affine, faces_air, smooth_sigma_vox, step)


def label_meshes(labels: np.ndarray, affine: np.ndarray, label_table, *, smooth_sigma_vox: float = 0.6,
                 step: int = 1, boxes: list | None = None) -> dict[str, trimesh.Trimesh]:
    """One mesh per label-table entry present, keyed by structure key.

    Each label is meshed on a crop around its bounding box, as :func:`mask_surface`
    would mesh ``labels == id``; the boxes come from one ``scipy.ndimage.find_objects``
    pass over the volume (``boxes``, when the caller already has them).
    """
    labels = np.asarray(labels)
    if boxes is None:
        boxes = ndimage.find_objects(labels)
    out = {}
    for e in label_table:
        if e.id <= 0:  # not boxed by find_objects (0 is background): mesh the whole volume's mask
            mask = labels == e.id
            if mask.any():
                out[e.key] = mask_surface(mask, affine, faces_air=(e.kind == "air"),
                                          smooth_sigma_vox=smooth_sigma_vox, step=step)
            continue
        box = boxes[e.id - 1] if e.id <= len(boxes) else None
        if box is None:
            continue
        lo, hi = _box_crop(box, labels.shape)
        crop = labels[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] == e.id
        out[e.key] = _crop_surface(crop, lo, affine, e.kind == "air", smooth_sigma_vox, step)
    return out
