"""What the 3-D view draws: the labelled airway wall, the scope, the path, coverage, contact.

Everything is in the anatomy's world frame (RAS mm), so viser's scene units
are millimetres.  The wall is drawn per structure (the air–tissue interface
the endoscope actually sees, coloured like the endoscope's label overlay) so
each structure can be toggled on its own.  The scope is *inside* the wall:
only the wall's airway-facing sides are drawn, so from outside one looks
through the near side into the cavity.  Where the scope presses, the wall is
coloured by how deep (:func:`contact_cloud`: the executed run's contact
points, a little off the wall on its airway side).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from endonav.anatomy.ontology import Side
from endonav.endoscope.scope import ScopePose

#: Length of shaft drawn behind the tip (mm); the rest is outside the patient.
SHAFT_DRAWN_MM = 120.0

SCOPE_RGB = (235, 235, 235)
GOAL_RGB = (255, 200, 0)
PATH_RGB = (255, 60, 200)

#: Opacity of the drawn wall. Opaque by default: the wall is drawn front-faces only (its normals face
#: the airway), so the near side of the cavity is culled and one looks *into* the airway, scope and path
#: included — a cutaway without translucency, which software WebGL renders several times faster.
WALL_OPACITY = 1.0

#: Contact points are drawn this far off the wall on its airway side (mm), so the wall does not hide them.
CONTACT_OFFSET_MM = 0.3

#: Colour map of the contact points (dark violet: a light touch, yellow: the safety model's limit).
CONTACT_CMAP = "plasma"

#: Structures hidden when the page opens (they hide the cavity from outside).
HIDDEN_AT_START = ("exterior_left", "exterior_right", "nasal_cavity_left", "nasal_cavity_right")


def wxyz_of(world_T_frame: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of the rotation of a 4×4 transform, shape (4,)."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(world_T_frame[:3, :3]).as_quat()
    return np.array([w, x, y, z])


def wall_colors(keys) -> dict[str, tuple[int, int, int]]:
    """Structure key → RGB, the same colours as the endoscope label overlay."""
    from endonav.camera.render import structure_colors

    return {k: tuple(int(c) for c in rgb) for k, rgb in zip(keys, structure_colors(keys))}


def cluster_decimate(vertices: np.ndarray, faces: np.ndarray, cell_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-clustering decimation for display: merge vertices sharing a ``cell_mm`` grid cell.

    Every page load sends the meshes to the browser, so the drawn wall is a
    lighter copy (about 4× fewer faces at 1 mm on a 0.5 mm head); the
    simulation keeps the full-resolution wall.

    Parameters
    ----------
    vertices : ndarray, shape (V, 3)
    faces : ndarray of int, shape (F, 3)
    cell_mm : float

    Returns
    -------
    vertices : ndarray, shape (V', 3)
        Mean position of each cell's vertices.
    faces : ndarray of int, shape (F', 3)
        Faces with three distinct cells, duplicates dropped, winding kept.
    """
    v = np.asarray(vertices, float)
    cell = np.floor(v / cell_mm).astype(np.int64)
    _, cluster = np.unique(cell, axis=0, return_inverse=True)
    cluster = cluster.ravel()
    n = int(cluster.max()) + 1 if len(cluster) else 0
    v_out = np.zeros((n, 3))
    np.add.at(v_out, cluster, v)
    v_out /= np.maximum(np.bincount(cluster, minlength=n), 1)[:, None]
    f = cluster[np.asarray(faces)]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    return v_out, f[np.sort(first)]


def shaft_segment(pose: ScopePose, length_mm: float = SHAFT_DRAWN_MM) -> np.ndarray:
    """The drawn shaft as one line segment, tip back along ``-shaft_axis``, shape (1, 2, 3)."""
    p_tip_mm = np.asarray(pose.position_mm, float)
    p_back_mm = p_tip_mm - length_mm * np.asarray(pose.shaft_axis, float)
    return np.stack([p_back_mm, p_tip_mm])[None]


def polyline_segments(points_mm: np.ndarray) -> np.ndarray:
    """Consecutive points as line segments, (N, 3) → (N-1, 2, 3)."""
    p = np.asarray(points_mm, float)
    return np.stack([p[:-1], p[1:]], axis=1)


def heat_colors(weight: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """Coverage heatmap colours: unseen grey, seen from yellow (little) to red (much), uint8 (N, 3)."""
    from matplotlib import colormaps

    out = np.full((len(weight), 3), 90, np.uint8)
    if observed.any():
        w = np.asarray(weight, float)[observed]
        t = np.clip(w / max(np.percentile(w, 95), 1e-9), 0.0, 1.0)
        out[observed] = (colormaps["YlOrRd"](0.3 + 0.7 * t)[:, :3] * 255).astype(np.uint8)
    return out


def contact_colors(indentation_mm: np.ndarray, max_indentation_mm: float) -> np.ndarray:
    """Contact colours: indentation from 0 to ``max_indentation_mm`` (clipped) on :data:`CONTACT_CMAP`, uint8 (N, 3)."""
    from matplotlib import colormaps

    t = np.clip(np.asarray(indentation_mm, float) / max(float(max_indentation_mm), 1e-9), 0.0, 1.0)
    return (colormaps[CONTACT_CMAP](t)[:, :3] * 255).round().astype(np.uint8).reshape(-1, 3)


def contact_cloud(contact, max_indentation_mm: float, upto_step: int | None = None,
                  offset_mm: float = CONTACT_OFFSET_MM) -> tuple[np.ndarray, np.ndarray]:
    """The pressed wall points of a run to draw, and their colours.

    Parameters
    ----------
    contact : ContactPoints
        Where the scope pressed (``ExecutionLog.contact``).
    max_indentation_mm : float
        The safety model's limit: the top of the colour scale.
    upto_step : int, optional
        Only the points the scope had pressed by this control step (while the run plays back);
        each is coloured by the deepest press of the run there.
    offset_mm : float
        Drawn this far off the wall along its normal (into the airway).

    Returns
    -------
    points : ndarray of float32, shape (K, 3)
    colors : ndarray of uint8, shape (K, 3)
    """
    keep = slice(None) if upto_step is None else np.asarray(contact.first_step) <= upto_step
    p = np.asarray(contact.points_mm, float)[keep] + offset_mm * np.asarray(contact.normals, float)[keep]
    return p.astype(np.float32).reshape(-1, 3), contact_colors(np.asarray(contact.indentation_mm)[keep],
                                                                max_indentation_mm)


@dataclass
class ScopeDrawing:
    """Handles of one drawn scope (shaft line + tip/camera frame)."""

    shaft: object
    camera: object

    def move(self, pose: ScopePose) -> None:
        """Put the drawing at ``pose`` (an atomic viser update per handle)."""
        self.shaft.points = shaft_segment(pose).astype(np.float32)
        T = pose.world_T_camera
        self.camera.wxyz = wxyz_of(T)
        self.camera.position = T[:3, 3]

    @property
    def visible(self) -> bool:
        return self.shaft.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self.shaft.visible = value
        self.camera.visible = value


def add_scope(scene, name: str, pose: ScopePose, rgb=SCOPE_RGB, diameter_mm: float = 4.0) -> ScopeDrawing:
    """Draw a scope at ``pose``: the shaft (world-thick line) and its camera frame (axes: x red, y green, z blue)."""
    shaft = scene.add_line_segments(f"{name}/shaft", shaft_segment(pose).astype(np.float32), rgb,
                                    thickness=diameter_mm, thickness_units="world")
    T = pose.world_T_camera
    camera = scene.add_frame(f"{name}/camera", axes_length=12.0, axes_radius=0.6, origin_radius=1.5,
                             origin_color=rgb, wxyz=wxyz_of(T), position=T[:3, 3])
    return ScopeDrawing(shaft, camera)


def add_wall(scene, wall, hidden=HIDDEN_AT_START, opacity: float = WALL_OPACITY,
             cell_mm: float | None = 1.5, side: Side = "front") -> dict[str, object]:
    """Draw each structure of the labelled wall; returns key → mesh handle.

    ``cell_mm`` is the display decimation (see :func:`cluster_decimate`; None: full resolution);
    ``side`` which faces are drawn ("front": the airway side only, a cutaway from outside).
    """
    colors = wall_colors(wall.keys)
    handles = {}
    for key in wall.keys:
        mesh = wall.submesh(key)
        if not len(mesh.faces):
            continue
        vertices, faces = mesh.vertices, mesh.faces
        if cell_mm:
            vertices, faces = cluster_decimate(vertices, faces, cell_mm)
        if not len(faces):
            continue
        handles[key] = scene.add_mesh_simple(
            f"/anatomy/{key}", vertices.astype(np.float32), faces.astype(np.uint32),
            color=colors[key], opacity=None if opacity >= 1.0 else opacity, side=side, cast_shadow=False, receive_shadow=False,
            visible=key not in hidden)
    return handles


__all__ = ["cluster_decimate", "SHAFT_DRAWN_MM", "HIDDEN_AT_START", "ScopeDrawing", "add_scope", "add_wall", "wall_colors",
           "shaft_segment", "polyline_segments", "heat_colors", "contact_colors", "contact_cloud", "wxyz_of"]
