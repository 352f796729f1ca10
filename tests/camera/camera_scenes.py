"""Small synthetic scenes with known geometry for camera tests."""

import numpy as np
import trimesh


def inward_sphere(radius_mm: float = 10.0, subdivisions: int = 6) -> trimesh.Trimesh:
    """Icosphere with normals pointing inward (toward the "air" a camera sits in)."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius_mm)
    m.invert()
    return m


def two_boxes() -> dict:
    """Two boxes in front of a camera at the origin looking along +z (left one nearer)."""
    a = trimesh.creation.box(extents=(10, 20, 4), transform=trimesh.transformations.translation_matrix((-10, 0, 50)))
    b = trimesh.creation.box(extents=(10, 20, 4), transform=trimesh.transformations.translation_matrix((10, 2, 60)))
    return {"left_box": a, "right_box": b}


def box_hit_distance(lo, hi, o, d):
    """Analytic slab-method ray/box entry distance per ray (inf = miss), shape (N,)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (np.asarray(lo) - o) / d
        t2 = (np.asarray(hi) - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return np.where((tmax >= tmin) & (tmax > 0), np.maximum(tmin, 0), np.inf)


def open_tube(radius_mm: float = 5.0, y0: float = 0.0, y1: float = 30.0, sections: int = 256) -> trimesh.Trimesh:
    """Cylinder wall along +y without caps, normals inward."""
    m = trimesh.creation.cylinder(radius=radius_mm, height=y1 - y0, sections=sections)
    m.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    m.apply_translation([0, 0.5 * (y0 + y1), 0])
    side = np.abs(m.face_normals[:, 1]) < 0.5
    m.update_faces(side)
    m.remove_unreferenced_vertices()
    m.invert()
    return m
