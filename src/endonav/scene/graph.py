"""The patient-specific semantic scene graph (paper, Methodology §B).

``G = {F_i}_{i∈I_L} ∪ {F_i}_{i∈I_R} ∪ {F_i}_{i∈I_shared}``: every structure's
ellipsoid and descriptors, expressed in its nasal cavity's labelled frame.

Conventions
-----------
* Sided structures are described in their own side's cavity frame.
* **Shared structures** (septum, nasopharynx) are described once *per cavity
  frame*: there is one :class:`StructureNode` per side, whose ``side`` is the
  cavity side it is expressed in (so ``graph.structure("septum", "left")`` is
  the septum as seen from the left cavity). :attr:`StructureNode.shared` tells
  them apart.
* The nasal cavity is the frame (``graph.cavity(side)``) and also a node, so
  commands can name it ("the floor of the nose"). Structures that are not
  inspection targets (air outside the face, sinuses, palate) are left out,
  except the nostril, which is the entry.
* Location: when the cavity centre lies *inside* a structure's voxels (the
  nasal cavity itself; on the phantom also the inferior turbinate, which the
  centroid of the C-shaped airway falls in), the closest point of the
  structure to the centre is the centre itself, so its location is 0 on
  every axis; otherwise it is the nearest surface vertex, as in the paper.
* A side whose nasal cavity is not labelled has no frame and no nodes; a
  structure that is not labelled has no node. An anatomy lacking structures
  (a NasalSeg-style volume) thus gives the graph of what it has.

Facing (see :mod:`endonav.scene.exposure` for the exposed-normal test): the
mean exposed normal is taken in two views of "the cavity", and the two unit
vectors are added:

1. the side's ``nasal_cavity`` label (the paper's ``φ_c ≤ 0``): which way the
   structure looks into the main channel;
2. the open lumen of the whole nasal fossa (cavity ∪ meatuses ∪ choana ∪
   nostril, ``φ ≤ −d``): which way its free surface opens once the meatus
   beside it counts as cavity.

Each view alone is fooled by one phantom feature: (1) by the thin band of
main channel over the inferior turbinate (it would "face the roof"), (2) by
the narrow olfactory strip beside the middle turbinate, whose medial face
then barely sees the lumen (it would "face the floor"). On a NasalSeg-style
head both views are the same cavity. A view in which less than
:data:`MIN_EXPOSED_FRACTION` of the surface is exposed is ignored; with no
view left (the Eustachian tube in the nasopharynx) the structure is tested
against the airway reachable from that nostril (that side's air and the
shared air, without the structure itself and the air outside the face);
failing that, its facing is the direction from it toward the cavity centre.
``StructureNode.facing_source`` records which ("cavity", "airway", "centre").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from endonav.anatomy.ontology import STRUCTURES, Side, check_side, structure_info
from endonav.errors import EndoNavError
from endonav.scene.buckets import bucket_of
from endonav.scene.describe import describe_scene, structure_sentence
from endonav.scene.descriptors import facing_direction, location, span
from endonav.scene.ellipsoid import label_moments
from endonav.scene.exposure import (
    LAMBDA_MAX_MM,
    LUMEN_DEPTH_MM,
    LUMEN_REACH_MM,
    CavityRegion,
    SurfaceSamples,
    facing_vector,
    lumen,
)
from endonav.scene.frames import (
    AXIS_NAMES,
    CAVITY_STRUCTURES,
    CavityFrame,
    cavity_frames,
)

EXCLUDED_STRUCTURES: frozenset[str] = frozenset()
"""Target structures left out of the graph (none: the nasal cavity is both a frame and a node)."""

INCLUDED_NON_TARGETS = frozenset({"nostril"})
"""Non-target structures that are still described (the entry)."""

MIN_EXPOSED_FRACTION = 0.05
"""Below this fraction of its surface exposed to the cavity lumen, a structure's facing comes from the airway."""


def is_described(structure: str) -> bool:
    """Whether a structure gets a node in the scene graph."""
    info = structure_info(structure)
    return structure not in EXCLUDED_STRUCTURES and (info.target or structure in INCLUDED_NON_TARGETS)


@dataclass(frozen=True)
class StructureNode:
    """One structure expressed in one cavity frame.

    Attributes
    ----------
    structure : str
        Canonical name (``"middle_turbinate"``).
    side : {"left", "right"}
        The cavity frame it is expressed in (its own side when sided).
    shared : bool
        True for a shared structure (septum, nasopharynx).
    center_mm : ndarray, shape (3,)
        Ellipsoid centre (world mm).
    axes : ndarray, shape (3, 3)
        Principal axes as rows, longest first, each signed to agree with the
        cavity axis it is closest to.
    radii_mm : ndarray, shape (3,)
        Semi-axis lengths, descending.
    location : dict of axis -> float
        Signed normalized location of the surface point closest to the
        cavity centre (positive toward nasopharynx, septum, floor).
    closest_point_mm : ndarray, shape (3,)
        That surface point.
    facing : str
        One of entry, nasopharynx, lateral, septal, roof, floor.
    facing_vector : ndarray, shape (3,)
        Unit mean exposed normal (world).
    facing_source : {"cavity", "airway", "centre"}
        What the normals were exposed to (see module docstring).
    span : tuple of float
        Normalized EN coordinates of the ends of the longest axis (entry-most first).
    text : str
        The descriptive sentence.
    """

    structure: str
    side: Side
    shared: bool
    center_mm: np.ndarray
    axes: np.ndarray
    radii_mm: np.ndarray
    location: dict
    closest_point_mm: np.ndarray
    facing: str
    facing_vector: np.ndarray
    facing_source: str
    span: tuple[float, float]
    text: str

    @property
    def location_buckets(self) -> dict[str, str]:
        """Bucket per axis, e.g. ``{"EN": "slightly_nasopharynx", "LS": "center", "RF": "moderately_roof"}``."""
        return {k: bucket_of(k, v) for k, v in self.location.items()}

    def to_json(self) -> dict:
        return {
            "structure": self.structure,
            "side": self.side,
            "center_mm": [float(v) for v in self.center_mm],
            "axes": [[float(v) for v in a] for a in self.axes],
            "radii_mm": [float(v) for v in self.radii_mm],
            "location": {k: float(v) for k, v in self.location.items()},
            "facing": self.facing,
            "span": [float(self.span[0]), float(self.span[1])],
            "text": self.text,
        }

    @staticmethod
    def from_json(d: dict) -> "StructureNode":
        try:
            structure = str(d["structure"])
            info = structure_info(structure)
            return StructureNode(
                structure=structure, side=str(d["side"]), shared=not info.sided,
                center_mm=np.asarray(d["center_mm"], dtype=float).reshape(3),
                axes=np.asarray(d["axes"], dtype=float).reshape(3, 3),
                radii_mm=np.asarray(d["radii_mm"], dtype=float).reshape(3),
                location={k: float(d["location"][k]) for k in AXIS_NAMES},
                closest_point_mm=np.full(3, np.nan), facing=str(d["facing"]),
                facing_vector=np.full(3, np.nan), facing_source="unknown",
                span=(float(d["span"][0]), float(d["span"][1])), text=str(d["text"]),
            )
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise EndoNavError(f"scene-graph structure entry is malformed ({exc!r}); see SceneGraph.to_json") from None


@dataclass(frozen=True)
class SceneGraph:
    """Cavity frames and structure nodes of one head.

    Attributes
    ----------
    cavities : dict of side -> CavityFrame
    structures : tuple of StructureNode
        Left cavity first, then right; within a cavity in ontology order.
    """

    cavities: dict
    structures: tuple

    def cavity(self, side: Side) -> CavityFrame:
        """The frame of one nasal cavity."""
        check_side(side, "side")
        if side not in self.cavities:
            raise EndoNavError(f"this head has no {side} nasal cavity; it has: {', '.join(self.cavities) or 'none'}")
        return self.cavities[side]

    def in_cavity(self, side: Side) -> tuple[StructureNode, ...]:
        """Nodes expressed in one cavity frame (sided ones of that side and the shared ones)."""
        return tuple(n for n in self.structures if n.side == side)

    def has(self, structure: str, side: Side | None = None) -> bool:
        try:
            self.structure(structure, side)
        except EndoNavError:
            return False
        return True

    def structure(self, structure: str, side: Side | None = None) -> StructureNode:
        """The node of a structure in a cavity frame.

        Parameters
        ----------
        structure : str
            Canonical name (``"middle_turbinate"``, ``"septum"``).
        side : {"left", "right"}, optional
            The cavity. May be omitted for a shared structure when the head
            has a single cavity.

        Raises
        ------
        EndoNavError
            Unknown structure, missing side, or a structure this head lacks.
        """
        info = structure_info(structure)
        if side is None:
            if info.sided or len(self.cavities) != 1:
                raise EndoNavError(f"{info.display} needs a side (which cavity); expected 'left' or 'right'")
            side = next(iter(self.cavities))
        check_side(side, "side")
        for n in self.structures:
            if n.structure == structure and n.side == side:
                return n
        present = ", ".join(sorted({n.structure for n in self.in_cavity(side)})) or "none"
        raise EndoNavError(f"the {side} cavity of this head has no {info.display}; it has: {present}")

    def description(self) -> str:
        """Whole-head description text (see :func:`endonav.scene.describe.describe_scene`)."""
        return describe_scene(self)

    def to_json(self) -> dict:
        return {
            "cavities": {side: f.to_json() for side, f in self.cavities.items()},
            "structures": [n.to_json() for n in self.structures],
        }

    @staticmethod
    def from_json(d: dict) -> "SceneGraph":
        if not isinstance(d, dict) or "cavities" not in d or "structures" not in d:
            raise EndoNavError("a scene graph needs 'cavities' and 'structures' (see SceneGraph.to_json)")
        cav = {side: CavityFrame.from_json(side, f) for side, f in d["cavities"].items()}
        return SceneGraph(cav, tuple(StructureNode.from_json(n) for n in d["structures"]))


def _surface(anatomy, entry, boxes):
    """Mesh of a label with voxels (the anatomy's, else meshed here at half resolution on its box)."""
    mesh = anatomy.meshes.get(entry.key)
    if mesh is None or len(mesh.faces) == 0:
        from endonav.anatomy.meshing import label_meshes

        mesh = label_meshes(anatomy.labels, anatomy.affine, [entry], step=2, boxes=boxes)[entry.key]
    return mesh


def _sign_axes(axes: np.ndarray, frame: CavityFrame) -> np.ndarray:
    """Sign each principal axis to agree with the cavity axis it is closest to (rigid-equivariant)."""
    c = axes @ frame.axes.T  # [principal, cavity axis]
    k = np.argmax(np.abs(c), axis=1)
    s = np.sign(c[np.arange(3), k])
    s[s == 0] = 1.0
    return axes * s[:, None]


def build_scene_graph(anatomy, *, lambda_max_mm: float = LAMBDA_MAX_MM, lumen_depth_mm: float = LUMEN_DEPTH_MM,
                      lumen_reach_mm: float = LUMEN_REACH_MM) -> SceneGraph:
    """Build the scene graph of a head.

    Parameters
    ----------
    anatomy : Anatomy
    lambda_max_mm : float
        How far along ± a normal the exposed-normal test looks for the cavity label.
    lumen_depth_mm, lumen_reach_mm : float
        The fossa lumen (``φ ≤ −depth``) and how far beyond that depth a face may
        look for it (see :mod:`endonav.scene.exposure`).

    Returns
    -------
    SceneGraph

    Raises
    ------
    EndoNavError
        When the anatomy has no nasal cavity label.
    """
    labels, affine = anatomy.labels, anatomy.affine
    # Only the labels the graph uses (the air outside the face is a third of the labelled voxels).
    used = [e.id for e in anatomy.label_table
            if e.structure in CAVITY_STRUCTURES or e.structure in ("choana", "nasopharynx")
            or is_described(e.structure)]
    moments = label_moments(labels, used)
    frames = cavity_frames(anatomy, moments)
    boxes = ndimage.find_objects(labels)
    step = 0.5 * float(anatomy.spacing_mm.min())  # half a voxel
    views = {}
    for side in frames:
        cavity_ids = anatomy.ids(structures=("nasal_cavity",), side=side)
        fossa_ids = [e.id for e in anatomy.label_table if e.structure in CAVITY_STRUCTURES and e.side == side]
        airway_ids = [e.id for e in anatomy.label_table
                      if e.kind == "air" and e.side in (side, None) and e.structure != "exterior"]
        fossa_lumen = lumen(labels, affine, fossa_ids, lumen_depth_mm, boxes, lumen_depth_mm + lumen_reach_mm)
        views[side] = (cavity_ids, fossa_ids, fossa_lumen, airway_ids)

    by_name: dict[str, list] = {}
    for e in anatomy.label_table:
        by_name.setdefault(e.structure, []).append(e)

    nodes = []
    surfaces = {}  # label id -> mesh: a shared structure has a node per side
    for side, frame in frames.items():
        cavity_ids, fossa_ids, fossa_lumen, airway_ids = views[side]
        for structure in STRUCTURES:
            if structure not in by_name or not is_described(structure):
                continue
            info = STRUCTURES[structure]
            for e in by_name[structure]:
                if (e.side != side) if info.sided else (e.side is not None):
                    continue
                if e.id not in moments:
                    continue  # listed in the table but no voxels
                others = lambda ids: [i for i in ids if i != e.id]  # noqa: E731 - a structure never sees itself
                exposures = (
                    (CavityRegion.of(anatomy, others(cavity_ids)), lambda_max_mm),
                    (CavityRegion.of(anatomy, others(fossa_ids), lumen=fossa_lumen), lumen_depth_mm + lumen_reach_mm),
                )
                airway = (CavityRegion.of(anatomy, others(airway_ids)), lambda_max_mm)
                if e.id not in surfaces:
                    surfaces[e.id] = _surface(anatomy, e, boxes)
                nodes.append(_node(anatomy, frame, e, surfaces[e.id], moments[e.id].ellipsoid(affine), step,
                                   exposures, airway))
    return SceneGraph(frames, tuple(nodes))


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else np.zeros(3)


def _facing(samples: SurfaceSamples, step: float, exposures, airway) -> tuple[np.ndarray, str]:
    """Facing vector (world, not normalized) and its source; see the module docstring."""
    need = MIN_EXPOSED_FRACTION * samples.area_mm2
    g, seen = np.zeros(3), False
    for region, reach in exposures:
        if region.empty:
            continue
        gi, area = facing_vector(samples, region, step, reach)
        if area >= need:
            g, seen = g + _unit(gi), True
    if seen and np.linalg.norm(g) > 1e-9:
        return g, "cavity"
    region, reach = airway
    if not region.empty:
        gi, area = facing_vector(samples, region, step, reach)
        if area > 0 and np.linalg.norm(gi) > 1e-9:
            return gi, "airway"
    return np.zeros(3), "centre"


def _node(anatomy, frame: CavityFrame, entry, mesh, ell, step: float, exposures, airway) -> StructureNode:
    """Descriptors and sentence of one label (surface ``mesh``) in one cavity frame."""
    info = STRUCTURES[entry.structure]
    if anatomy.label_at(frame.center_mm)[0] == entry.id:
        loc, q = location(frame, frame.center_mm[None])  # the centre lies inside the structure
    else:
        loc, q = location(frame, np.asarray(mesh.vertices))
    g, source = _facing(SurfaceSamples.from_mesh(mesh), step, exposures, airway)
    if source == "centre":
        g = frame.center_mm - q
    g = _unit(g) if np.linalg.norm(g) > 1e-12 else frame.axis("LS")
    facing = facing_direction(frame, g)
    sp = span(frame, ell)
    text = structure_sentence(entry.structure, frame.side if info.sided else None, frame.side, loc, facing, sp)
    return StructureNode(
        structure=entry.structure, side=frame.side, shared=not info.sided, center_mm=ell.center_mm,
        axes=_sign_axes(ell.axes, frame), radii_mm=ell.radii_mm, location=loc, closest_point_mm=q,
        facing=facing, facing_vector=g, facing_source=source, span=sp, text=text,
    )
