"""An independent safety monitor for executed scope motion.

It re-checks, at every control step, what the planner is supposed to
guarantee, with its own code (it does not import :mod:`endonav.planning`), on
the pose the robot actually reaches (forward kinematics):

* ``shaft_clearance``: every point of the shaft inside the patient, from the
  tip back to where the shaft crosses the nostril plane, is at least
  ``radius + clearance_margin`` from tissue (anatomy SDF, sampled every
  ``shaft_step_mm``); a tip still outside the nostril plane must itself be
  clear (a tip beyond the scanned volume is away from the head: not checked);
* ``face_clearance``: the first ``external_check_mm`` of shaft outside the
  nostril plane does not touch the face (nose tip, lip), where the anatomy
  labels the air outside the face (``exterior``; skipped otherwise, since an
  unlabelled outside reads as tissue);
* ``nostril``: where the shaft crosses the nostril plane it lies inside the
  opening by at least the shaft radius (the nostril is the pivot), and the
  shaft does leave the nose through that plane;
* ``insertion_depth``: no more than the working length is inside;
* ``joint_limit`` / ``joint_velocity``: every joint within the robot's limits.

The first failed check stops the run; :class:`SafetyViolation` says where
(step, time, which check, the value and the limit).

Tissue-aware mode
-----------------
With a :class:`~endonav.anatomy.contact.SafetyModel` (``safety_model=``, or
the one a planner's tissue view carries in ``tissue_of``) the monitor
measures on the *base* anatomy (never the view's navigable ``sdf``) and
replaces ``shaft_clearance`` by the contact limits of
:func:`~endonav.anatomy.contact.shaft_contact` on the same shaft samples
(the tip alone while it is outside the nostril plane):

* ``indentation``: the shaft's surface reaches into tissue by at most
  ``min(max_indentation_mm, mucosa − hard_clearance_mm)``;
* ``hard_clearance``: it keeps ``hard_clearance_mm`` from bone, cartilage and
  other non-mucosal tissue;
* ``contact_force``: the estimated force of the shaft stays ≤ ``max_force_n``.

When several break at once the stop names the hard clearance first (an
indentation beyond a thin mucosa is a breach of it), then the indentation,
then the force. The millimetre limits are judged with ``SafetyLimits.contact_tolerance_mm``
of slack (the planner's check uses the same default). The face, nostril,
depth and joint checks are unchanged. The monitor also keeps contact
statistics over the steps it checks (:meth:`SafetyMonitor.contact_stats`):
deepest indentation, least hard clearance, peak force, tip travel and time
while any part of the scope indents tissue (a step counts half for each end
in contact), the longest stretch of shaft in contact and the structures
touched.

Where the scope presses is kept too (:meth:`SafetyMonitor.contact_points`, a
:class:`ContactPoints`): the vertices of the airway wall (``anatomy.wall``)
inside the shaft where it indents tissue, each with the deepest indentation
there (see :meth:`SafetyMonitor.contact_points`). The execution log carries
them and saves them as ``contact_map.npz``.

Batched checks
--------------
:meth:`SafetyMonitor.check_steps` judges a block of consecutive control steps
at once (all their shaft samples through one field read, the joint limits of
all steps in one comparison) and finds the same first violation
:meth:`SafetyMonitor.check` would, step by step: the failing step itself is
re-checked by :meth:`~SafetyMonitor.check` (so its violation and its contact
record come from the step-by-step code), and the steps before it are added to
the contact statistics in order, with the same floating-point operations (see
:func:`_rowdot`), so the statistics and contact points are bit-identical.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from endonav.anatomy.contact import (
    SafetyModel,
    ShaftContact,
    nearest_tissue_label,
    shaft_contact,
    structure_name,
    tissue_base,
)
from endonav.anatomy.ontology import Side
from endonav.endoscope.scope import Endoscope
from endonav.errors import EndoNavError

#: A shaft crossing the nostril plane this close to the nostril centre is treated as inserted.
NEAR_NOSTRIL_MM = 30.0

#: Pressing shaft samples are merged on a grid of this spacing (mm), keeping the deepest press per cell,
#: before their footprint on the wall is found (a shaft sliding along a passage presses the same spots
#: again and again). Finer than the shaft sampling: a footprint moves by less than a cell's diagonal.
AXIS_CELL_MM = 0.25

#: A sample whose nearest wall vertex is this much farther than the SDF says (mm) has no wall mesh near
#: (the mesh and the field disagree by less than a voxel elsewhere): it is projected onto the field instead.
_NO_WALL_MM = 1.0

#: Raw contact samples held before they are merged (bounds the memory).
_CONTACT_BUFFER = 50_000


def _rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products, bit-identical to ``a[k] @ b[k]`` (and to ``np.linalg.norm`` squared).

    Parameters
    ----------
    a : ndarray, shape (K, 3)
    b : ndarray, shape (K, 3) or (3,)
        One vector for every row when 1-D.

    Returns
    -------
    ndarray, shape (K,)

    Notes
    -----
    A stack of ``(1, 3) @ (3, 1)`` products runs the same BLAS dot, on contiguous rows, as the
    1-D ``@`` (and ``norm``) of the step-by-step checks; ``a @ b`` (a matrix-vector product),
    ``einsum`` or a written-out sum round differently in about half of the rows.
    """
    a = np.ascontiguousarray(a, dtype=float)
    b = np.ascontiguousarray(b, dtype=float)
    return np.matmul(a[:, None, :], b[..., None])[:, 0, 0]


def _rownorm(a: np.ndarray) -> np.ndarray:
    """Row-wise Euclidean norms of an (K, 3) array, bit-identical to ``np.linalg.norm(a[k])``, shape (K,)."""
    return np.sqrt(_rowdot(a, a))


def _cell_groups(cell: np.ndarray) -> np.ndarray:
    """Index of each row's cell among the distinct cells in lexicographic order, shape (N,).

    The inverse of ``np.unique(cell, axis=0, return_inverse=True)``, by one integer key per
    row that orders as the rows do (a 1-D unique is about ten times faster than the row-wise one).

    Parameters
    ----------
    cell : ndarray of int, shape (N, 3)
    """
    lo = cell.min(axis=0)
    span = cell.max(axis=0) - lo + 1
    if float(span[0]) * float(span[1]) * float(span[2]) >= 2.0 ** 62:  # no room for one key: rows
        return np.unique(cell, axis=0, return_inverse=True)[1].ravel()
    key = ((cell[:, 0] - lo[0]) * span[1] + (cell[:, 1] - lo[1])) * span[2] + (cell[:, 2] - lo[2])
    return np.unique(key, return_inverse=True)[1].ravel()


def _first_extreme(values: np.ndarray, largest: bool) -> int | None:
    """Index of the first largest (or smallest) of ``values``, NaN ignored; None when all are NaN or none.

    Where a running maximum (minimum) that a strictly larger (smaller) value replaces ends, over
    ``values`` in order: a comparison with NaN is false, so NaN never replaces.
    """
    ok = ~np.isnan(values)
    if not ok.any():
        return None
    best = values[ok].max() if largest else values[ok].min()
    return int(np.flatnonzero(ok & (values == best))[0])


@dataclass(frozen=True, eq=False)
class _BlockContact:
    """The tissue contact of the sampled shafts of a block of steps (:meth:`SafetyMonitor._shaft_steps`).

    Attributes
    ----------
    shaft_of_step : ndarray of int, shape (K,)
        Index of each step's shaft (``0 … G−1``), −1 where nothing was measured.
    starts, counts : ndarray of int, shape (G,)
        First sample and number of samples of each shaft; a shaft's samples are contiguous,
        the shafts in step order.
    contact : ShaftContact
        :func:`shaft_contact` of all the samples, ``shaft_index`` the shaft of each.
    max_indentation_mm, min_hard_clearance_mm : ndarray, shape (G,)
        Per shaft, what ``ShaftContact.max_indentation_mm`` / ``min_hard_clearance_mm`` of the
        shaft alone are.
    """

    shaft_of_step: np.ndarray
    starts: np.ndarray
    counts: np.ndarray
    contact: ShaftContact
    max_indentation_mm: np.ndarray
    min_hard_clearance_mm: np.ndarray


@dataclass(frozen=True, eq=False)
class ContactPoints:
    """Where the scope pressed the wall during a run: wall points with the deepest indentation there.

    One entry per vertex of the airway wall (``anatomy.wall``) the shaft
    pressed at a checked step (tissue mode; see
    :meth:`SafetyMonitor.contact_points`). All in world (RAS) mm.

    Attributes
    ----------
    points_mm : ndarray, shape (M, 3)
        The pressed wall point.
    normals : ndarray, shape (M, 3)
        Unit wall normal there, pointing into the airway.
    indentation_mm : ndarray, shape (M,)
        Deepest indentation of the shaft's surface into the tissue there (> 0); the largest is
        the monitor's ``max_indentation_mm``.
    structure_index : ndarray of int, shape (M,)
        Index into :attr:`structures` of the tissue pressed.
    structures : tuple of str
        Structure keys (``"unlabelled tissue"`` for label 0).
    step : ndarray of int, shape (M,)
        Control step of the deepest press there.
    first_step : ndarray of int, shape (M,)
        Control step the scope first pressed there (presses are merged on an :data:`AXIS_CELL_MM` grid of the
        shaft axis first, so this is the first press of the merged cell).
    """

    points_mm: np.ndarray
    normals: np.ndarray
    indentation_mm: np.ndarray
    structure_index: np.ndarray
    structures: tuple[str, ...]
    step: np.ndarray
    first_step: np.ndarray

    #: The arrays of the ``.npz`` (besides ``structures``).
    ARRAYS = ("points_mm", "normals", "indentation_mm", "structure_index", "step", "first_step")

    @staticmethod
    def empty() -> ContactPoints:
        """No contact."""
        z = np.zeros(0, np.int64)
        return ContactPoints(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), z, (), z, z.copy())

    def __len__(self) -> int:
        return len(self.indentation_mm)

    @property
    def max_indentation_mm(self) -> float:
        """Deepest indentation of the run (0 without contact)."""
        return float(self.indentation_mm.max()) if len(self) else 0.0

    @property
    def structure(self) -> np.ndarray:
        """Structure key of each point, shape (M,) of str."""
        return np.array(self.structures, dtype=object)[self.structure_index] if len(self) else np.zeros(0, object)

    def to_json(self) -> dict:
        """Summary (the points go to the ``.npz``)."""
        return {"points": len(self), "max_indentation_mm": self.max_indentation_mm,
                "structures": sorted(set(self.structure.tolist()))}

    def save(self, path: Path | str) -> Path:
        """Write the points to an ``.npz`` (see :meth:`load`)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **{k: getattr(self, k) for k in self.ARRAYS},
                            structures=np.array(self.structures, dtype=str))
        return path

    @staticmethod
    def load(path: Path | str) -> ContactPoints:
        """Read what :meth:`save` wrote."""
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in ContactPoints.ARRAYS}
            return ContactPoints(**arrays, structures=tuple(str(s) for s in z["structures"]))

    @staticmethod
    def concatenate(items) -> ContactPoints:
        """The points of several runs together (no merging: a vertex pressed in two runs appears twice)."""
        items = [c for c in items if c is not None]
        if not items:
            return ContactPoints.empty()
        names = tuple(sorted({s for c in items for s in c.structures}))
        where = {s: i for i, s in enumerate(names)}
        index = [np.array([where[s] for s in c.structures], np.int64)[c.structure_index] if len(c)
                 else np.zeros(0, np.int64) for c in items]
        cat = {k: np.concatenate([getattr(c, k) for c in items]) for k in ContactPoints.ARRAYS
               if k != "structure_index"}
        return ContactPoints(**cat, structure_index=np.concatenate(index), structures=names)


@dataclass(frozen=True)
class SafetyLimits:
    """Thresholds of the monitor.

    Attributes
    ----------
    clearance_margin_mm : float
        Extra distance to tissue beyond the shaft radius (0: the shaft must not touch). Not used in
        tissue mode, where the safety model's contact limits judge the shaft instead.
    nostril_margin_mm : float
        Extra distance to the nostril rim beyond the shaft radius.
    shaft_step_mm : float
        Spacing of the clearance samples along the shaft.
    joint_tolerance_rad : float
        Numerical slack on joint position limits.
    velocity_tolerance : float
        Allowed fraction over the joint velocity limits.
    external_check_mm : float
        Length of shaft outside the nostril plane checked against the face (0: off).
    contact_tolerance_mm : float
        Tissue mode: numerical slack on the indentation and hard-clearance limits
        (a trilinear field between samples; the planner's check uses 0.01 too).
        Not used without a safety model (``clearance_margin_mm`` is, instead).
    """

    clearance_margin_mm: float = 0.0
    nostril_margin_mm: float = 0.0
    shaft_step_mm: float = 0.5
    joint_tolerance_rad: float = 1e-6
    velocity_tolerance: float = 0.01
    external_check_mm: float = 20.0
    contact_tolerance_mm: float = 0.01

    def to_json(self) -> dict:
        return {"clearance_margin_mm": self.clearance_margin_mm, "nostril_margin_mm": self.nostril_margin_mm,
                "shaft_step_mm": self.shaft_step_mm, "joint_tolerance_rad": self.joint_tolerance_rad,
                "velocity_tolerance": self.velocity_tolerance, "external_check_mm": self.external_check_mm,
                "contact_tolerance_mm": self.contact_tolerance_mm}


@dataclass(frozen=True)
class SafetyViolation:
    """Why and where the monitor stopped a run.

    Attributes
    ----------
    step : int
        Control step index.
    time_s : float
    check : str
        ``shaft_clearance``, ``face_clearance``, ``nostril``, ``insertion_depth``, ``joint_limit``
        or ``joint_velocity``; in tissue mode ``indentation``, ``hard_clearance`` or
        ``contact_force`` instead of ``shaft_clearance``.
    value, limit : float
        Measured value and the limit it broke (mm, rad, rad/s or N).
    detail : str
        Where on the shaft / which joint, in words.
    point_mm : list of float or None
        The offending point (clearance, nostril checks).
    """

    step: int
    time_s: float
    check: str
    value: float
    limit: float
    detail: str
    point_mm: list | None = None

    def message(self) -> str:
        return (f"safety stop at step {self.step} (t = {self.time_s:.2f} s): {self.check} "
                f"{self.value:.3f} vs limit {self.limit:.3f}; {self.detail}")

    def to_json(self) -> dict:
        return {"step": self.step, "time_s": self.time_s, "check": self.check, "value": self.value,
                "limit": self.limit, "detail": self.detail, "point_mm": self.point_mm, "message": self.message()}


class SafetyMonitor:
    """Checks each executed step of one pass through one nostril.

    Parameters
    ----------
    anatomy : Anatomy
    side : {"left", "right"}
        The nostril the shaft must pass.
    endoscope : Endoscope
    q_lower, q_upper, velocity_limit : ndarray, shape (nq,)
        Robot joint limits.
    joint_names : sequence of str
    limits : SafetyLimits
    safety_model : SafetyModel, optional
        Tissue mode with these limits (module docstring). Default: the model of
        a tissue view (``anatomy.tissue_of``), else none (the clearance checks).
        A tissue view is always measured on its base anatomy.
    """

    def __init__(self, anatomy, side: Side, endoscope: Endoscope, q_lower, q_upper, velocity_limit=None,
                 joint_names=(), limits: SafetyLimits = SafetyLimits(),
                 safety_model: SafetyModel | None = None) -> None:
        anatomy, view_model = tissue_base(anatomy)  # measure on the real anatomy, never a navigable field
        self.safety_model = safety_model or view_model
        if self.safety_model is not None and not isinstance(self.safety_model, SafetyModel):
            raise EndoNavError(f"safety_model must be a SafetyModel, got {type(self.safety_model).__name__}")
        if side not in anatomy.nostrils:
            raise EndoNavError(f"the anatomy has no {side} nostril; it has {sorted(anatomy.nostrils)}")
        self.anatomy, self.side, self.endoscope, self.limits = anatomy, side, endoscope, limits
        self.nostril = anatomy.nostrils[side]
        self.q_lower, self.q_upper = np.asarray(q_lower, float), np.asarray(q_upper, float)
        self.velocity_limit = None if velocity_limit is None else np.asarray(velocity_limit, float)
        self.joint_names = list(joint_names) or [f"joint {i + 1}" for i in range(len(self.q_lower))]
        self._bounds = anatomy.bounds_mm()
        self._check_face = limits.external_check_mm > 0 and anatomy.has("exterior", side)
        # The opening in its plane's 2-D coordinates, prepared once (same test as Nostril.contains).
        from matplotlib.path import Path as _Path

        self._u, self._v = self.nostril.plane_basis()
        rel = self.nostril.outline_mm - self.nostril.center_mm
        self._poly = np.stack([rel @ self._u, rel @ self._v], axis=1)
        self._poly_path = _Path(self._poly)
        self._seg_a = self._poly
        self._seg_ab = np.roll(self._poly, -1, axis=0) - self._poly
        self._seg_len2 = (self._seg_ab ** 2).sum(1)
        self.reset_contact_stats()

    @property
    def tissue(self) -> bool:
        """Whether the shaft is judged by a tissue safety model."""
        return self.safety_model is not None

    def to_json(self) -> dict:
        out = {"side": self.side, "scope_radius_mm": self.endoscope.radius_mm, "limits": self.limits.to_json()}
        if self.tissue:
            out["safety_model"] = self.safety_model.to_json()
            out["contact"] = self.contact_stats()
        return out

    # --------------------------------------------------------- contact statistics
    def reset_contact_stats(self) -> None:
        """Forget the contact statistics (a new run with the same monitor)."""
        self._stats = {"steps": 0, "steps_in_contact": 0, "max_indentation_mm": 0.0, "max_indentation_step": None,
                       "max_indentation_point_mm": None, "min_hard_clearance_mm": float("inf"),
                       "min_hard_clearance_step": None, "peak_force_n": 0.0, "peak_force_step": None,
                       "contact_length_mm": 0.0, "contact_time_s": 0.0, "max_shaft_contact_mm": 0.0}
        self._touched: set[str] = set()
        self._last: tuple[float, np.ndarray, bool] | None = None  # time, tip, in contact at the last checked step
        self._measured = None  # the contact of the step being checked
        self._raw: list[tuple] = []  # (axis points, indentation, step) of pressing samples, not merged yet
        self._raw_n = 0
        self._axis: dict | None = None  # the pressing samples merged so far, one per AXIS_CELL_MM cell

    def contact_stats(self) -> dict:
        """Contact over the steps checked so far (tissue mode; plain numbers, JSON-ready).

        Returns
        -------
        dict
            ``steps`` checked and ``steps_in_contact``; ``max_indentation_mm``
            (with its step and point), ``min_hard_clearance_mm`` (with its
            step), ``peak_force_n`` (with its step), ``contact_length_mm`` (tip
            travel while any part of the scope indents tissue), ``contact_time_s``,
            ``max_shaft_contact_mm`` (longest shaft stretch in contact at one
            step), ``structures_touched`` (sorted keys).
        """
        out = dict(self._stats)
        if not np.isfinite(out["min_hard_clearance_mm"]):
            out["min_hard_clearance_mm"] = None  # nothing measured (JSON has no inf)
        out["structures_touched"] = sorted(self._touched)
        return out

    def _record_contact(self, step: int, time_s: float, p_tip_mm: np.ndarray, contact) -> None:
        """Add one checked step to the statistics (``contact`` None: nothing inside was measured)."""
        st = self._stats
        st["steps"] += 1
        touching = contact is not None and contact.max_indentation_mm > 0
        if contact is not None:
            if contact.max_indentation_mm > st["max_indentation_mm"]:
                i = int(np.argmax(contact.indentation_mm))  # the deepest sample (worst["indentation"] is the
                # one furthest beyond its allowance, which a thin mucosa can put elsewhere)
                st.update(max_indentation_mm=contact.max_indentation_mm, max_indentation_step=step,
                          max_indentation_point_mm=contact.points_mm[i].tolist())
            if contact.min_hard_clearance_mm < st["min_hard_clearance_mm"]:
                st.update(min_hard_clearance_mm=contact.min_hard_clearance_mm, min_hard_clearance_step=step)
            if contact.force_n > st["peak_force_n"]:
                st.update(peak_force_n=contact.force_n, peak_force_step=step)
            st["max_shaft_contact_mm"] = max(st["max_shaft_contact_mm"], contact.contact_length_mm)
            self._touched.update(contact.structures_touched)
        if touching:
            st["steps_in_contact"] += 1
            m = contact.in_contact
            self._raw.append((contact.points_mm[m], contact.indentation_mm[m], np.full(int(m.sum()), step, np.int64)))
            self._raw_n += int(m.sum())
            if self._raw_n > _CONTACT_BUFFER:
                self._merge_contact()
        if self._last is not None:
            t0, p0, was = self._last
            w = 0.5 * (float(was) + float(touching))  # a step counts half for each end in contact
            st["contact_length_mm"] += w * float(np.linalg.norm(p_tip_mm - p0))
            st["contact_time_s"] += w * max(0.0, time_s - t0)
        self._last = (time_s, p_tip_mm.copy(), touching)

    def contact_points(self) -> ContactPoints:
        """Where the scope pressed the wall over the steps checked so far (tissue mode; empty otherwise).

        Every shaft sample that indents tissue at a checked step (the step a
        run stops at included) presses the wall vertices inside its disc: a
        sample at ``p`` indenting ``δ`` (``r − sdf``, the monitor's measure)
        gives the wall vertex nearest to it the indentation ``δ`` and every
        vertex ``v`` farther off ``δ − (|v − p| − d_min)`` where that is
        positive (a shaft filling a slit presses both of its walls). Each
        vertex keeps its deepest press, so the largest indentation equals
        ``contact_stats()["max_indentation_mm"]``; the tissue is the nearest
        tissue label at the vertex. Samples are first merged on an
        :data:`AXIS_CELL_MM` grid (the deepest per cell). Sorted by the step
        the scope first pressed there.
        """
        self._merge_contact()
        a = self._axis
        if a is None:
            return ContactPoints.empty()
        from scipy.spatial import cKDTree

        base = self.anatomy
        V, N = base.derived(("wall_vertices",), lambda: (np.asarray(base.wall.mesh.vertices, float),
                                                          np.asarray(base.wall.mesh.vertex_normals, float)))
        tree = base.derived(("wall_vertex_tree",), lambda: cKDTree(V))
        P, depth = a["p"], a["depth"]
        r = self.endoscope.radius_mm
        near, _ = tree.query(P) if len(V) else (np.full(len(P), np.inf), None)
        on_mesh = near <= (r - depth) + _NO_WALL_MM  # the field's distance to tissue is r − δ
        cells = np.flatnonzero(on_mesh)
        hits = tree.query_ball_point(P[cells], r=near[cells] + depth[cells] + 1e-9) if len(cells) else []
        counts = np.fromiter((len(h) for h in hits), np.int64, len(hits))
        c = np.repeat(cells, counts)
        v = np.concatenate([np.asarray(h, np.int64) for h in hits]) if len(hits) else np.zeros(0, np.int64)
        dist = np.linalg.norm(V[v] - P[c], axis=1)
        starts = np.r_[0, np.cumsum(counts)[:-1]]
        d_min = np.minimum.reduceat(dist, starts) if len(dist) else np.zeros(0)
        value = depth[c] - (dist - np.repeat(d_min, counts))  # exactly δ at the nearest vertex
        keep = value > 0
        points, normals, value, c = V[v[keep]], N[v[keep]], value[keep], c[keep]
        vertex = v[keep]
        # per vertex: the deepest press (the earliest of equal ones), and when it was first pressed
        order = np.lexsort((a["step"][c], -value, vertex))
        first = order[np.r_[True, vertex[order][1:] != vertex[order][:-1]]] if len(order) else order
        first_step = np.full(len(V), np.iinfo(np.int64).max)
        np.minimum.at(first_step, vertex, a["first_step"][c])
        out = {"p": points[first], "n": normals[first], "d": value[first], "step": a["step"][c[first]],
               "first": first_step[vertex[first]]}
        lost = np.flatnonzero(~on_mesh)
        if len(lost):  # no wall mesh near (should not happen): the nearest point of the field's zero level
            w, g = self._project(P[lost], r - depth[lost])
            out = {"p": np.r_[out["p"], w], "n": np.r_[out["n"], g], "d": np.r_[out["d"], depth[lost]],
                   "step": np.r_[out["step"], a["step"][lost]], "first": np.r_[out["first"], a["first_step"][lost]]}
        ijk = np.rint(base.world_to_voxel(out["p"])).astype(np.int64)
        ijk = np.clip(ijk, 0, np.array(base.labels.shape) - 1)
        labels = nearest_tissue_label(base)[tuple(ijk.T)] if len(ijk) else np.zeros(0, np.int64)
        lab, index = np.unique(labels, return_inverse=True)
        names = [structure_name(base, int(i)) for i in lab]
        structures = tuple(sorted(set(names)))
        remap = np.array([structures.index(n) for n in names], np.int64)
        o = np.lexsort((out["step"], out["first"]))
        return ContactPoints(out["p"][o], out["n"][o], out["d"][o], remap[index.ravel()][o] if len(o) else
                             np.zeros(0, np.int64), structures, out["step"][o], out["first"][o])

    def _project(self, p: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points ``p`` at distance ``phi`` from tissue moved onto the SDF's zero level, and the normals there."""
        g = self.anatomy.sdf_gradient_at(p)
        w = p - phi[:, None] * g
        for _ in range(3):  # the gradient at the axis is poor where a lumen is about as wide as the shaft
            g = self.anatomy.sdf_gradient_at(w)
            w = w - self.anatomy.sdf_at(w)[:, None] * g
        return w, g

    def _merge_contact(self) -> None:
        """Merge the buffered pressing samples into the :data:`AXIS_CELL_MM` cells kept so far."""
        if not self._raw:
            return
        p, depth, step = (np.concatenate(x) for x in zip(*self._raw))
        self._raw, self._raw_n = [], 0
        new = {"p": p, "depth": depth, "step": step, "first_step": step.copy()}
        g = new if self._axis is None else {k: np.concatenate([self._axis[k], new[k]]) for k in new}
        group = _cell_groups(np.floor(g["p"] / AXIS_CELL_MM).astype(np.int64))
        order = np.lexsort((g["step"], -g["depth"], group))
        first = order[np.r_[True, group[order][1:] != group[order][:-1]]]
        first_step = np.full(int(group.max()) + 1, np.iinfo(np.int64).max)
        np.minimum.at(first_step, group, g["first_step"])
        self._axis = {k: v[first] for k, v in g.items()}
        self._axis["first_step"] = first_step[group[first]]

    def _contact_violation(self, step: int, time_s: float, pts: np.ndarray, s_mm: np.ndarray, contact):
        """The first broken contact limit of a measured shaft as a :class:`SafetyViolation`, or None."""
        if not contact.violated:
            return None
        m = self.safety_model
        # Bone first: an indentation beyond a thin mucosa is the hard clearance's breach, reported as such.
        kind = "hard_clearance" if "hard_clearance" in contact.violated else contact.violated[0]
        line = contact.violations[contact.violated.index(kind)]
        if kind == "hard_clearance":
            i = contact.worst["hard_clearance"]
            return SafetyViolation(step, time_s, "hard_clearance", float(contact.hard_clearance_mm[i]),
                                   m.hard_clearance_mm, f"shaft {s_mm[i]:.1f} mm behind the tip comes too near "
                                   f"bone or other hard tissue ({line})", pts[i].tolist())
        if kind == "indentation":
            i = contact.worst["indentation"]
            allowed = min(m.max_indentation_mm, float(contact.mucosa_mm[i]) - m.hard_clearance_mm)
            return SafetyViolation(step, time_s, "indentation", float(contact.indentation_mm[i]), allowed,
                                   f"shaft {s_mm[i]:.1f} mm behind the tip presses too far into tissue ({line})",
                                   pts[i].tolist())
        i = int(np.argmax(contact.indentation_mm))
        return SafetyViolation(step, time_s, "contact_force", contact.force_n, m.max_force_n,
                               f"the scope presses too hard ({line})", pts[i].tolist())

    def _shaft_contact(self, pts: np.ndarray, s_mm: np.ndarray):
        """:func:`shaft_contact` of shaft samples at distances ``s_mm`` behind the tip (trapezoid lengths)."""
        lengths = np.zeros(len(s_mm))
        if len(s_mm) > 1:
            ds = np.diff(s_mm)
            lengths[:-1] += 0.5 * ds
            lengths[1:] += 0.5 * ds
        return shaft_contact(self.anatomy, self.safety_model, pts, self.endoscope.radius_mm, lengths,
                             tolerance_mm=self.limits.contact_tolerance_mm)

    # ----------------------------------------------------------------- checks
    def check_joints(self, step: int, time_s: float, q: np.ndarray, qd: np.ndarray | None = None):
        """Joint position (and velocity) limits; a :class:`SafetyViolation` or None."""
        tol = self.limits.joint_tolerance_rad
        below, above = q < self.q_lower - tol, q > self.q_upper + tol
        if below.any() or above.any():
            j = int(np.argmax(below | above))
            lim = self.q_lower[j] if below[j] else self.q_upper[j]
            return SafetyViolation(step, time_s, "joint_limit", float(q[j]), float(lim),
                                   f"{self.joint_names[j]} {'below' if below[j] else 'above'} its limit")
        if qd is not None and self.velocity_limit is not None:
            ratio = np.abs(qd) / self.velocity_limit
            j = int(np.argmax(ratio))
            if ratio[j] > 1.0 + self.limits.velocity_tolerance:
                return SafetyViolation(step, time_s, "joint_velocity", float(abs(qd[j])),
                                       float(self.velocity_limit[j]), f"{self.joint_names[j]} too fast")
        return None

    def check_shaft(self, step: int, time_s: float, world_T_tip_mm: np.ndarray):
        """Shaft clearance (tissue mode: contact limits), nostril pivot and insertion depth; a violation or None.

        In tissue mode every call also adds the step to :meth:`contact_stats`.
        """
        if not self.tissue:
            return self._check_shaft(step, time_s, world_T_tip_mm)
        self._measured = None
        try:
            return self._check_shaft(step, time_s, world_T_tip_mm)
        finally:
            self._record_contact(step, time_s, np.asarray(world_T_tip_mm[:3, 3], float), self._measured)

    def _check_shaft(self, step: int, time_s: float, world_T_tip_mm: np.ndarray):
        p_tip_mm = world_T_tip_mm[:3, 3]
        shaft = world_T_tip_mm[:3, 2] / np.linalg.norm(world_T_tip_mm[:3, 2])
        n = self.nostril
        radius = self.endoscope.radius_mm
        need = radius + self.limits.clearance_margin_mm
        height_mm = float((p_tip_mm - n.center_mm) @ n.normal)  # > 0: tip outside the nostril plane
        inside_volume = bool(np.all((p_tip_mm >= self._bounds[0]) & (p_tip_mm <= self._bounds[1])))
        if height_mm >= 0:  # tip in front of the nostril plane: only the tip and shaft can touch the face
            if inside_volume and self.tissue:
                self._measured = self._shaft_contact(p_tip_mm[None], np.zeros(1))
                stop = self._contact_violation(step, time_s, p_tip_mm[None], np.zeros(1), self._measured)
                if stop is not None:
                    return stop
            elif inside_volume:
                phi = float(self.anatomy.sdf_at(p_tip_mm[None])[0])
                if phi < need:
                    return SafetyViolation(step, time_s, "shaft_clearance", phi, need,
                                           "the tip (outside the nostril) is too close to tissue",
                                           p_tip_mm.tolist())
            return self._check_face_clearance(step, time_s, p_tip_mm, shaft, 0.0)
        along = float(shaft @ n.normal)  # < 0 when the shaft points into the nose
        through_nose = along < -1e-6 and np.linalg.norm(
            p_tip_mm - (height_mm / along) * shaft - n.center_mm) < NEAR_NOSTRIL_MM
        if not inside_volume and not through_nose:
            return None  # behind the nostril plane but nowhere near the head
        if along > -1e-6:
            return SafetyViolation(step, time_s, "nostril", along, 0.0,
                                   "the tip is inside but the shaft does not leave through the nostril plane",
                                   p_tip_mm.tolist())
        s_cross = height_mm / along  # distance from the tip back to the nostril plane
        if s_cross > self.endoscope.working_length_mm:
            return SafetyViolation(step, time_s, "insertion_depth", s_cross, self.endoscope.working_length_mm,
                                   "more than the working length is inside the nose")
        s = np.append(np.arange(0.0, s_cross, self.limits.shaft_step_mm), s_cross)
        pts = p_tip_mm[None] - s[:, None] * shaft[None]
        if self.tissue:
            self._measured = self._shaft_contact(pts, s)
            stop = self._contact_violation(step, time_s, pts, s, self._measured)
            if stop is not None:
                return stop
        else:
            phi = self.anatomy.sdf_at(pts)
            k = int(np.argmin(phi))
            if phi[k] < need:
                return SafetyViolation(step, time_s, "shaft_clearance", float(phi[k]), need,
                                       f"shaft {s[k]:.1f} mm behind the tip is too close to tissue", pts[k].tolist())
        crossing = pts[-1]
        rim_need = radius + self.limits.nostril_margin_mm
        rim = self._rim_distance(crossing)  # equivalent to n.contains(crossing, margin_mm=rim_need)
        if rim < rim_need:
            return SafetyViolation(step, time_s, "nostril", rim, rim_need,
                                   f"the shaft crosses the {self.side} nostril plane outside the opening "
                                   f"(less than {rim_need:.2f} mm inside the rim)", crossing.tolist())
        return self._check_face_clearance(step, time_s, p_tip_mm, shaft, s_cross)

    def _check_face_clearance(self, step, time_s, p_tip_mm, shaft, s_from_mm: float):
        """The shaft from ``s_from_mm`` behind the tip, for ``external_check_mm``, keeps a radius from tissue."""
        if not self._check_face:
            return None
        s = np.arange(s_from_mm + self.limits.shaft_step_mm, s_from_mm + self.limits.external_check_mm + 1e-9,
                      self.limits.shaft_step_mm)
        pts = p_tip_mm[None] - s[:, None] * shaft[None]
        pts = pts[np.all((pts >= self._bounds[0]) & (pts <= self._bounds[1]), axis=1)]
        if not len(pts):
            return None
        phi = self.anatomy.sdf_at(pts)
        k = int(np.argmin(phi))
        radius = self.endoscope.radius_mm
        if phi[k] < radius:
            return SafetyViolation(step, time_s, "face_clearance", float(phi[k]), radius,
                                   "the shaft outside the nose touches the face", pts[k].tolist())
        return None

    def _rim_distance(self, p_mm: np.ndarray) -> float:
        """Signed distance of a nostril-plane point to the rim (mm, positive inside the opening)."""
        rel = p_mm - self.nostril.center_mm
        q = np.array([rel @ self._u, rel @ self._v])
        a, ab = self._seg_a, self._seg_ab
        t = np.clip(((q - a) * ab).sum(1) / self._seg_len2, 0, 1)
        diff = q - (a + t[:, None] * ab)
        d = float(np.sqrt((diff ** 2).sum(1).min()))
        return d if bool(self._poly_path.contains_point(q)) else -d

    def check(self, step: int, time_s: float, q: np.ndarray, world_T_tip_mm: np.ndarray,
              qd: np.ndarray | None = None):
        """All checks for one control step; the first :class:`SafetyViolation` or None."""
        return self.check_joints(step, time_s, q, qd) or self.check_shaft(step, time_s, world_T_tip_mm)

    # --------------------------------------------------------- batched checks
    def check_steps(self, steps, times_s, q, world_T_tip_mm, qd=None) -> tuple[int, SafetyViolation] | None:
        """All checks for K consecutive control steps; the first failing one, as :meth:`check` finds it.

        The same as calling :meth:`check` for each step in order and stopping at the first
        violation, faster: the joint limits of all steps are compared at once and the shaft
        samples of all poses go through one read of the fields. The failing step is judged by
        :meth:`check` itself (its violation, and in tissue mode its contact record, are the
        step-by-step ones); the steps before it are added to :meth:`contact_stats` and
        :meth:`contact_points` in order, bit-identically. Steps after it are not recorded.

        Parameters
        ----------
        steps : array_like of int, shape (K,)
            Control step indices (what :class:`SafetyViolation` and the contact record name).
        times_s : array_like of float, shape (K,)
        q : ndarray, shape (K, nq)
            Joint positions.
        world_T_tip_mm : ndarray, shape (K, 4, 4)
            Tip frames (world mm), by forward kinematics.
        qd : ndarray, shape (K, nq), optional
            Joint velocities (not checked without).

        Returns
        -------
        (int, SafetyViolation) or None
            Index into the K steps of the first violation and the violation; None when all pass.
        """
        steps = np.asarray(steps).reshape(-1)
        times_s = np.asarray(times_s, dtype=float).reshape(-1)
        world_T_tip_mm = np.asarray(world_T_tip_mm, dtype=float).reshape(-1, 4, 4)
        k_steps = len(world_T_tip_mm)
        if k_steps == 0:
            return None
        q = np.asarray(q, dtype=float).reshape(k_steps, -1)
        qd = None if qd is None else np.asarray(qd, dtype=float).reshape(k_steps, -1)
        shaft_bad, measured = self._shaft_steps(world_T_tip_mm)
        if shaft_bad is None:  # the batch disagrees with shaft_contact's own verdict: step by step
            return self._check_stepwise(steps, times_s, q, world_T_tip_mm, qd)
        bad = self._joint_steps(q, qd) | shaft_bad
        first = int(np.argmax(bad)) if bad.any() else k_steps
        if self.tissue and first:
            self._record_steps(steps[:first], times_s[:first], world_T_tip_mm[:first, :3, 3], measured)
        if first == k_steps:
            return None
        k = first
        stop = self.check(int(steps[k]), float(times_s[k]), q[k], world_T_tip_mm[k], None if qd is None else qd[k])
        if stop is not None:
            return k, stop
        # Not a violation after all (the batch only decides where to look; check() is the judge): go on.
        rest = self.check_steps(steps[k + 1:], times_s[k + 1:], q[k + 1:], world_T_tip_mm[k + 1:],
                                None if qd is None else qd[k + 1:])
        return None if rest is None else (k + 1 + rest[0], rest[1])

    def _check_stepwise(self, steps, times_s, q, world_T_tip_mm, qd) -> tuple[int, SafetyViolation] | None:
        """:meth:`check_steps` by :meth:`check`, one step after another (the reference)."""
        for k in range(len(world_T_tip_mm)):
            stop = self.check(int(steps[k]), float(times_s[k]), q[k], world_T_tip_mm[k],
                              None if qd is None else qd[k])
            if stop is not None:
                return k, stop
        return None

    def _joint_steps(self, q: np.ndarray, qd: np.ndarray | None) -> np.ndarray:
        """Which of K steps :meth:`check_joints` stops, bool shape (K,) (the same comparisons, row-wise)."""
        tol = self.limits.joint_tolerance_rad
        bad = ((q < self.q_lower - tol) | (q > self.q_upper + tol)).any(axis=1)
        if qd is not None and self.velocity_limit is not None:
            ratio = np.abs(qd) / self.velocity_limit
            bad |= ratio.max(axis=1) > 1.0 + self.limits.velocity_tolerance  # NaN: neither stops
        return bad

    def _shaft_steps(self, world_T_tip_mm: np.ndarray):
        """Which of K poses :meth:`check_shaft` stops, and the contact measured (the same branches, row-wise).

        Parameters
        ----------
        world_T_tip_mm : ndarray, shape (K, 4, 4)

        Returns
        -------
        bad : ndarray of bool, shape (K,), or None
            None when the batch's limits disagree with :func:`shaft_contact`'s verdict on the same
            samples (the caller then checks step by step).
        measured : _BlockContact or None
            Tissue mode: the contact of each step whose shaft (or tip) was measured.
        """
        n, lim = self.nostril, self.limits
        radius = self.endoscope.radius_mm
        need = radius + lim.clearance_margin_mm
        k_steps = len(world_T_tip_mm)
        p_tip = np.ascontiguousarray(world_T_tip_mm[:, :3, 3])
        z = np.ascontiguousarray(world_T_tip_mm[:, :3, 2])
        shaft = z / _rownorm(z)[:, None]
        height = _rowdot(p_tip - n.center_mm, n.normal)  # > 0: tip outside the nostril plane
        inside_volume = np.all((p_tip >= self._bounds[0]) & (p_tip <= self._bounds[1]), axis=1)
        along = _rowdot(shaft, n.normal)
        with np.errstate(divide="ignore", invalid="ignore"):  # along = 0 only where it is not used
            s_cross = height / along
            through_nose = (along < -1e-6) & (
                _rownorm(p_tip - s_cross[:, None] * shaft - n.center_mm) < NEAR_NOSTRIL_MM)
        front = height >= 0
        probe = ~front & (inside_volume | through_nose)  # behind the plane, near the head
        bad = probe & (along > -1e-6)  # the shaft does not leave through the nostril plane
        bad |= probe & ~bad & (s_cross > self.endoscope.working_length_mm)
        inner = probe & ~bad  # the shaft inside is sampled from the tip back to the plane
        tip_only = front & inside_volume  # in front of the plane: the tip alone
        sampled = np.flatnonzero(inner | tip_only)

        # The samples of every sampled step, in step order: np.arange as check_shaft builds them.
        s_list = [np.append(np.arange(0.0, float(s_cross[k]), lim.shaft_step_mm), float(s_cross[k])) if inner[k]
                  else np.zeros(1) for k in sampled]
        counts = np.fromiter((len(s) for s in s_list), np.int64, len(s_list))
        starts = np.r_[0, np.cumsum(counts)[:-1]].astype(np.int64)
        g = np.repeat(np.arange(len(sampled)), counts)  # shaft of each sample
        s = np.concatenate(s_list) if s_list else np.zeros(0)
        step_of = sampled[g]
        pts = p_tip[step_of] - s[:, None] * shaft[step_of]
        tips = tip_only[step_of]
        pts[tips] = p_tip[step_of[tips]]  # the tip itself, as check_shaft takes it
        measured = None
        if len(sampled) and self.tissue:
            # trapezoid lengths within each shaft (as _shaft_contact): half of each neighbouring gap
            half = 0.5 * np.diff(s)
            same_next = np.zeros(len(s), bool)
            same_next[:-1] = g[1:] == g[:-1]
            lengths = np.where(same_next, np.r_[half, 0.0], 0.0) + np.where(
                np.r_[False, same_next[:-1]], np.r_[0.0, half], 0.0)
            contact = shaft_contact(self.anatomy, self.safety_model, pts, radius, lengths, shaft_index=g,
                                    tolerance_mm=lim.contact_tolerance_mm)
            m, tol = self.safety_model, lim.contact_tolerance_mm
            delta, h_clear = contact.indentation_mm, contact.hard_clearance_mm
            # the limits of shaft_contact, per sample, then per shaft
            allowed = np.minimum(m.max_indentation_mm, contact.mucosa_mm - m.hard_clearance_mm)
            excess = np.where(delta > 0, delta - allowed, -np.inf)
            over = (excess > tol) | (h_clear < m.hard_clearance_mm - tol)
            shaft_over = np.logical_or.reduceat(over, starts) | (contact.shaft_force_n > m.max_force_n)
            if bool(shaft_over.any()) != bool(contact.violated):
                return None, None
            shaft_of_step = np.full(k_steps, -1, np.int64)
            shaft_of_step[sampled] = np.arange(len(sampled))
            measured = _BlockContact(shaft_of_step, starts, counts, contact, np.maximum.reduceat(delta, starts),
                                     np.minimum.reduceat(h_clear, starts))
            bad[sampled] |= shaft_over
        elif len(sampled):
            phi = self.anatomy.sdf_at(pts)
            bad[sampled] |= np.minimum.reduceat(phi, starts) < need  # NaN stops neither way

        # Nostril rim where the shaft crosses the plane (the last sample of an inner shaft).
        inner_shafts = np.flatnonzero(inner[sampled])
        if len(inner_shafts):
            crossing = pts[starts[inner_shafts] + counts[inner_shafts] - 1]
            rim = self._rim_distances(crossing)
            bad[sampled[inner_shafts]] |= rim < radius + lim.nostril_margin_mm

        # Face: the shaft outside the plane, from the tip (in front) or from the crossing (inside).
        if self._check_face:
            faced = np.flatnonzero(front | inner)
            step_mm, ext = lim.shaft_step_mm, lim.external_check_mm
            f_list = []
            for k in faced:
                s_from = float(s_cross[k]) if inner[k] else 0.0
                f_list.append(np.arange(s_from + step_mm, s_from + ext + 1e-9, step_mm))
            f_counts = np.fromiter((len(f) for f in f_list), np.int64, len(f_list))
            if f_counts.sum():
                fg = np.repeat(np.arange(len(faced)), f_counts)
                f_step = faced[fg]
                f_pts = p_tip[f_step] - np.concatenate(f_list)[:, None] * shaft[f_step]
                in_vol = np.all((f_pts >= self._bounds[0]) & (f_pts <= self._bounds[1]), axis=1)
                phi = np.full(len(f_pts), np.inf)  # beyond the volume: not judged
                phi[in_vol] = self.anatomy.sdf_at(f_pts[in_vol])
                least = np.full(len(faced), np.inf)
                has = f_counts > 0
                least[has] = np.minimum.reduceat(phi, np.r_[0, np.cumsum(f_counts)[:-1]][has])
                bad[faced] |= least < radius
        return bad, measured

    def _rim_distances(self, p_mm: np.ndarray) -> np.ndarray:
        """:meth:`_rim_distance` of many nostril-plane points, shape (K,) (the same operations, row-wise)."""
        rel = p_mm - self.nostril.center_mm
        q = np.stack([_rowdot(rel, self._u), _rowdot(rel, self._v)], axis=1)  # (K, 2)
        a, ab = self._seg_a, self._seg_ab
        t = np.clip(((q[:, None, :] - a) * ab).sum(2) / self._seg_len2, 0, 1)  # (K, M)
        diff = q[:, None, :] - (a + t[..., None] * ab)
        d = np.sqrt((diff ** 2).sum(2).min(axis=1))
        return np.where(self._poly_path.contains_points(q), d, -d)

    def _record_steps(self, steps: np.ndarray, times_s: np.ndarray, p_tip_mm: np.ndarray,
                      measured: _BlockContact | None) -> None:
        """:meth:`_record_contact` of the first J steps of a block, in order, in one go.

        Parameters
        ----------
        steps : ndarray of int, shape (J,)
        times_s : ndarray, shape (J,)
        p_tip_mm : ndarray, shape (J, 3)
        measured : _BlockContact or None
            The block's contact (its first J steps are recorded); None: nothing was measured.
        """
        st = self._stats
        j_steps = len(steps)
        st["steps"] += j_steps
        touching = np.zeros(j_steps, bool)
        if measured is not None:
            shaft = measured.shaft_of_step[:j_steps]
            on = np.flatnonzero(shaft >= 0)  # steps with a measured contact
            sh = shaft[on]
            c = measured.contact
            deepest, least = measured.max_indentation_mm[sh], measured.min_hard_clearance_mm[sh]
            force, shaft_contact_mm = c.shaft_force_n[sh], c.shaft_contact_mm[sh]
            touching[on] = deepest > 0
            # running extremes, replaced by a strictly better value: the block's first best, if better
            i = _first_extreme(deepest, largest=True)
            if i is not None and deepest[i] > st["max_indentation_mm"]:
                a = measured.starts[sh[i]]
                seg = c.indentation_mm[a:a + measured.counts[sh[i]]]
                st.update(max_indentation_mm=float(deepest[i]), max_indentation_step=int(steps[on[i]]),
                          max_indentation_point_mm=c.points_mm[a + int(np.argmax(seg))].tolist())
            i = _first_extreme(least, largest=False)
            if i is not None and least[i] < st["min_hard_clearance_mm"]:
                st.update(min_hard_clearance_mm=float(least[i]), min_hard_clearance_step=int(steps[on[i]]))
            i = _first_extreme(force, largest=True)
            if i is not None and force[i] > st["peak_force_n"]:
                st.update(peak_force_n=float(force[i]), peak_force_step=int(steps[on[i]]))
            if len(shaft_contact_mm):
                st["max_shaft_contact_mm"] = max(st["max_shaft_contact_mm"], float(shaft_contact_mm.max()))
            # the samples of the steps recorded, and of those in contact the pressing ones, in step order
            n_samples = int(measured.starts[sh[-1]] + measured.counts[sh[-1]]) if len(sh) else 0
            sample_shaft = c.shaft_index[:n_samples]
            step_touching = np.zeros(len(measured.starts), bool)
            step_touching[sh] = touching[on]
            sid = c.structure_id[:n_samples]
            self._touched.update(structure_name(self.anatomy, int(x)) for x in np.unique(sid[sid >= 0]))
            press = (c.indentation_mm[:n_samples] > 0) & step_touching[sample_shaft]
            if press.any():
                step_of_sample = np.empty(len(measured.starts), np.int64)
                step_of_sample[sh] = steps[on]
                self._raw.append((c.points_mm[:n_samples][press], c.indentation_mm[:n_samples][press],
                                  step_of_sample[sample_shaft[press]].astype(np.int64)))
                self._raw_n += int(press.sum())
                if self._raw_n > _CONTACT_BUFFER:  # merging later or sooner keeps the same points
                    self._merge_contact()
        st["steps_in_contact"] += int(touching.sum())
        # Tip travel and time in contact, added step after step (the same sums as _record_contact).
        p_tip_mm = np.ascontiguousarray(p_tip_mm, dtype=float)
        times = [float(t) for t in times_s]
        if self._last is not None:
            t0, p0, was = self._last
            prev_p, prev_t, prev_touch = np.vstack([p0[None], p_tip_mm[:-1]]), [t0] + times[:-1], \
                np.r_[was, touching[:-1]]
        else:  # the first step recorded since the reset adds nothing
            prev_p, prev_t, prev_touch = p_tip_mm[:-1], times[:-1], touching[:-1]
        later = len(prev_t)
        if later:
            w = 0.5 * (prev_touch.astype(float) + touching[j_steps - later:].astype(float))
            travel = w * _rownorm(p_tip_mm[j_steps - later:] - prev_p)
            length, duration = st["contact_length_mm"], st["contact_time_s"]
            for wi, di, t, t_prev in zip(w.tolist(), travel.tolist(), times[j_steps - later:], prev_t):
                length += di
                duration += wi * max(0.0, t - t_prev)
            st["contact_length_mm"], st["contact_time_s"] = length, duration
        self._last = (times[-1], p_tip_mm[-1].copy(), bool(touching[-1]))
