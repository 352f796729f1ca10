"""The planner's free space under the tissue-aware safety model: a navigable distance field.

Under :class:`endonav.anatomy.contact.SafetyModel` a shaft of radius ``r``
whose axis passes at ``p`` is admissible when its surface indents mucosa by
at most ``max_indentation_mm`` and keeps ``hard_clearance_mm`` from bone and
other non-mucosal tissue::

    r − φ_air(p) ≤ max_indentation      and      φ_hard(p) − r ≥ hard_clearance

with ``φ_air`` the airway's signed distance (:attr:`Anatomy.sdf`) and
``φ_hard`` the distance to the hard layer
(:func:`endonav.anatomy.contact.hard_distance`: fields of the head, read by
the planner and the checks alike, as the SDF is). Both read as one field,

    ψ(p) = min(φ_air(p) + max_indentation, φ_hard(p) − hard_clearance),

and the condition is ``ψ ≥ r``: the planner's "clearance ≥ radius" test with
ψ in place of the SDF. :func:`tissue_view` hands the planning kernel an
anatomy whose ``sdf`` is ψ (shifted by the kernel's standard margin), so free space, nostril shafts, viewpoints, the
orientation step and the upper bound all plan under the model unchanged; the
view remembers ``tissue_of = (anatomy, model)`` so the independent safety
check and the execution monitor measure the real indentation and hard
clearance on the real anatomy with their own code. Where the scope stays
clear of mucosa ψ exceeds the SDF by ``max_indentation_mm``. On a view the
free-space graph's edge costs add the real indentation of a tip at their ends
(:mod:`endonav.access.freespace`), so a contact-free corridor wins where one exists.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from endonav.anatomy.contact import (
    DEFAULT_SAFETY,
    SafetyModel,
    hard_distance,
    tissue_base,
)


def navigable_field(anatomy, model: SafetyModel) -> np.ndarray:
    """ψ = min(φ_air + max_indentation, φ_hard − hard_clearance), mm, float32 shape (I, J, K).

    A shaft of radius ``r`` may pass with its axis where ``ψ ≥ r``. A tissue view is read on its base.
    """
    base = tissue_base(anatomy)[0]
    key = ("navigable_field", model.max_indentation_mm, model.hard_clearance_mm)

    def build():
        return np.minimum(base.sdf + np.float32(model.max_indentation_mm),
                          hard_distance(base) - np.float32(model.hard_clearance_mm)).astype(np.float32)

    return base.derived(key, build)


#: The margin every planning stage adds to the scope's radius by default (PlannerConfig, ViewpointConfig,
#: the upper bound): on a tissue view it stands for the limits of the safety model plus ``slack_mm``.
PLANNER_MARGIN_MM = 0.5


#: The planner's slack on the tissue view: the safety model's limits with this much to spare, mm.
DEFAULT_SLACK_MM = 0.1


def tissue_view(anatomy, model: SafetyModel = DEFAULT_SAFETY, slack_mm: float = DEFAULT_SLACK_MM):
    """The anatomy the planner works on under ``model``: the same head with ``sdf`` = ψ + 0.5 − slack.

    Every planning stage asks for ``sdf ≥ radius + margin`` with the standard margin of
    :data:`PLANNER_MARGIN_MM`; on this view that test reads ``ψ ≥ radius + slack_mm``: the safety
    model's limits with ``slack_mm`` to spare (interpolating ψ and measuring the real contact differ by
    a fraction of a voxel). Labels, meshes, nostrils and the wall are shared with ``anatomy`` (nothing is
    copied but the caches); the view carries ``tissue_of = (anatomy, model)`` and ``slack_mm``. Built once
    per anatomy, model and slack.

    Returns
    -------
    Anatomy
    """
    base = tissue_base(anatomy)[0]
    shift = np.float32(PLANNER_MARGIN_MM - slack_mm)

    def build():
        view = copy.copy(base)  # shares labels, meshes, nostrils and cached lookups such as the wall
        for key in ("sdf", "_derived"):  # its own field and its own derived caches (free space, shafts)
            view.__dict__.pop(key, None)
        view.__dict__["sdf"] = navigable_field(base, model) + shift
        view.__dict__["tissue_of"] = (base, model)
        view.__dict__["slack_mm"] = float(slack_mm)
        return view

    return base.derived(("tissue_view", model, float(slack_mm)), build)



def view_slack_mm(anatomy) -> float:
    """The slack of a tissue view (:func:`tissue_view`: the default, or more with a robust margin), mm."""
    return float(getattr(anatomy, "slack_mm", DEFAULT_SLACK_MM))


def planning_limits(anatomy) -> SafetyModel | None:
    """The limits a leg planned on ``anatomy`` must keep when judged by a check instead of the field.

    On a tissue view: its safety model less the view's slack (hard clearance + slack, indentation
    limit − slack, at least 0), the same spare the field gives every other leg (a robust margin
    included: it is part of the slack). None off a tissue view (the check's clearance mode).
    """
    tissue = getattr(anatomy, "tissue_of", None)
    if tissue is None:
        return None
    model, slack = tissue[1], view_slack_mm(anatomy)
    return dataclasses.replace(model, hard_clearance_mm=model.hard_clearance_mm + slack,
                               max_indentation_mm=max(0.0, model.max_indentation_mm - slack))


def contact_estimate_mm(anatomy, radius_mm: float, clearance_mm) -> np.ndarray:
    """How far a shaft whose smallest planning-field value is ``clearance_mm`` (K,) may press into mucosa, (K,).

    On a tissue view the field is ψ + margin − slack with ψ = min(φ + max_indentation,
    φ_hard − hard_clearance): where ψ comes from the air side the shaft surface indents by
    ``r + max_indentation + margin − slack − clearance`` (at least 0); where the hard layer bounds ψ
    this over-estimates it (the safe side, for a preference between poses). Zero on an anatomy
    without a safety model (clearance is then kept from every wall). Used to prefer contact-free
    viewpoints and orientations; the independent check measures the real contact.
    """
    clearance = np.asarray(clearance_mm, dtype=float)
    tissue = getattr(anatomy, "tissue_of", None)
    if tissue is None:
        return np.zeros(clearance.shape)
    max_ind = tissue[1].max_indentation_mm
    free_at = radius_mm + max_ind + PLANNER_MARGIN_MM - view_slack_mm(anatomy)
    return np.clip(free_at - clearance, 0.0, max_ind)
