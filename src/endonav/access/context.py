"""The side context: one approach side of one anatomy with one scope and clearance, and its caches.

What the viewpoint stage and the planner learn about where the scope can be
(the free-space graph, which nodes a straight shaft through the nostril
reaches, the shafts at each node) depends only on the anatomy, the side, the
scope's radius and the clearance ``d_min``. A :class:`SideContext` names that
bundle once, so the kernel's functions (shaft proposals, shaft and face
clearance, pose certification, the entry axis) and the stages' internal steps
take one argument instead of four, and it holds
those caches on the anatomy (:meth:`Anatomy.derived`): they live and die with
the anatomy, and no module keeps state of its own.

Contexts of scopes that differ only in their optics share the caches (a
shaft through the nostril does not depend on where the optics look).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from endonav.access.freespace import FreeSpace, free_space
from endonav.anatomy.ontology import Side
from endonav.endoscope.scope import Endoscope

if TYPE_CHECKING:
    from endonav.anatomy.model import Anatomy

__all__ = ["SideContext", "side_context"]


class _NodeShafts:
    """Per free-space node: whether a straight shaft reaches it, and the shafts found (mutable, owned here)."""

    def __init__(self, n_nodes: int):
        self.n_nodes = n_nodes
        # n_proposals → per node: 0 not yet known, 1 a straight shaft through the nostril reaches it, −1 none
        # does. Kept per count of opening points: what a denser search found must not open a node to a
        # search with fewer points, or a second examination on the same anatomy would plan differently.
        self.status: dict[int, np.ndarray] = {}
        self.axes: dict[int, dict[int, np.ndarray]] = {}  # n_proposals → node → shaft axes (K, 3)


@dataclass(frozen=True, eq=False)
class SideContext:
    """One approach side of an anatomy, a scope and the clearance it keeps.

    Attributes
    ----------
    anatomy : Anatomy
    side : {"left", "right"}
    scope : Endoscope
    clearance_mm : float
        ``d_min``: the SDF the tip and the whole shaft keep inside the nose.
    grid_step_mm : float
        Free-space lattice spacing.
    """

    anatomy: "Anatomy"
    side: Side
    scope: Endoscope
    clearance_mm: float
    grid_step_mm: float = 1.0

    @property
    def free_space(self) -> FreeSpace:
        """The side's navigation graph for ``clearance_mm`` (built once per anatomy, side, clearance, step).

        On a tissue view its edge costs weigh the indentation of a tip of the scope's radius.
        """
        return free_space(self.anatomy, self.side, self.clearance_mm, self.grid_step_mm, self.scope.radius_mm)

    @property
    def _shafts(self) -> _NodeShafts:
        key = ("node_shafts", self.side, round(self.scope.radius_mm, 6), round(float(self.clearance_mm), 6),
               round(float(self.grid_step_mm), 6))
        return self.anatomy.derived(key, lambda: _NodeShafts(self.free_space.n_nodes))

    def shaft_status(self, n_proposals: int) -> np.ndarray:
        """Per free-space node: 0 unknown, 1 a straight shaft reaches it, −1 none does, shape (N,).

        Filled lazily by :func:`~endonav.access.shafts.probe_nodes` and
        :func:`~endonav.access.shafts.node_shafts` with ``n_proposals`` opening points
        per node; the planner blocks the −1 nodes.
        """
        shafts = self._shafts
        return shafts.status.setdefault(int(n_proposals), np.zeros(shafts.n_nodes, dtype=np.int8))

    def shaft_knowledge(self) -> dict[int, np.ndarray]:
        """A copy of what is known so far of every node's :meth:`shaft_status`, per count of opening points."""
        return {n: a.copy() for n, a in self._shafts.status.items()}

    def restore_shaft_knowledge(self, known: dict[int, np.ndarray]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Put back ``known`` (from :meth:`shaft_knowledge`); returns what was learned since.

        Returns
        -------
        dict
            ``n_proposals -> (nodes, status)``: the nodes whose status was found since, and what it is
            (for :meth:`learn_shafts`).
        """
        learned = {}
        for n, a in self._shafts.status.items():
            before = known.get(n)
            before = np.zeros_like(a) if before is None else before
            idx = np.flatnonzero(a != before)
            if len(idx):
                learned[n] = (idx, a[idx].copy())
            a[:] = before
        return learned

    def learn_shafts(self, learned: dict[int, tuple[np.ndarray, np.ndarray]]) -> None:
        """Add what :meth:`restore_shaft_knowledge` said was learned (a node's status depends on nothing else)."""
        for n, (idx, status) in learned.items():
            self.shaft_status(n)[idx] = status

    @property
    def shaft_axes_cache(self) -> dict[int, dict[int, np.ndarray]]:
        """``n_proposals → node → shaft axes (K, 3)`` found so far (filled by :func:`~endonav.access.shafts.node_shafts`)."""
        return self._shafts.axes


def side_context(anatomy, side: Side, scope: Endoscope, clearance_mm: float, grid_step_mm: float = 1.0) -> SideContext:
    """The context of one side, scope and clearance (cheap: its caches are held on the anatomy)."""
    return SideContext(anatomy, side, scope, float(clearance_mm), float(grid_step_mm))
