"""Where to put the robot base so a full bilateral examination stays inside the joint limits.

The search tries a small set of base poses around the head (beside it on
either side, at the head end, between them; several distances and heights),
each with the base's z axis pointing "up" in the room (the patient's anterior
for a supine patient) and its x axis facing the nose. Each candidate is scored
on representative scope poses of both nostrils: the shaft through the nostril
centre pointing posteriorly, tilted ±30° left/right and up/down, tip outside
and at two depths, and rolled ±45° at depth (for angled optics on to ±150°);
solved by sequential IK as the examination would. The best candidate reaches
every pose; among those, the one with the largest smallest joint-limit margin
up to :data:`COMFORTABLE_MARGIN`, then the largest smallest manipulability.

The placement is chosen once for the examination (both sides, its scope). Given
the stops of the examination's plans (``plan_poses``: per pass, the viewpoints and
extra views the planner chooses, entered and left through the nostril), the
:data:`PLAN_FINALISTS` best candidates on the representative poses are scored
again on those stops as well, and the base that serves the plans best is kept.
The passes are then planned with the arm at that base (:mod:`endonav.robot.reach`)
and each pass reports the margin and manipulability its planned joint path keeps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from endonav.anatomy.ontology import Side
from endonav.endoscope.frames import rotate_about
from endonav.endoscope.scope import ScopePose
from endonav.errors import EndoNavError
from endonav.robot.ik import (
    IKOptions,
    flange_reach_m,
    joint_margin,
    solve_ik,
    solve_ik_cold,
    substeps,
    tip_T_flange_m,
)
from endonav.robot.model import RobotSetup, world_poses_to_base_m

#: Smallest joint-limit margin (fraction of each joint's range) a good placement keeps.
DEFAULT_MIN_MARGIN = 0.05


@dataclass(frozen=True)
class BasePlacement:
    """The chosen robot base pose and how well it serves the examination.

    Attributes
    ----------
    world_T_base_mm : ndarray, shape (4, 4)
    description : str
        Where the base stands, in words.
    reached, total : int
        Poses reached / tried: the representative poses, and the plans' stops when given.
    min_margin : float
        Smallest joint-limit margin over the reached poses (fraction of range).
    ok : bool
        All poses reached with at least the required margin.
    candidates : int
        How many base poses were evaluated (0 for a user-given base).
    min_manipulability : float
        Smallest manipulability (:func:`~endonav.robot.reach.manipulability`) over the reached poses.
    plan_poses : int
        How many of ``total`` are stops of the examination's plans (0: scored on representative poses only).
    """

    world_T_base_mm: np.ndarray
    description: str
    reached: int
    total: int
    min_margin: float
    ok: bool
    candidates: int = 0
    min_manipulability: float = float("nan")
    plan_poses: int = 0

    def to_json(self) -> dict:
        return {"world_T_base_mm": np.round(self.world_T_base_mm, 6).tolist(), "description": self.description,
                "reached": self.reached, "total": self.total, "min_margin": self.min_margin, "ok": self.ok,
                "candidates": self.candidates, "min_manipulability": round(self.min_manipulability, 6),
                "plan_poses": self.plan_poses}


def _rotate(v, axis, angle_deg):
    return rotate_about(v, axis / np.linalg.norm(axis), np.deg2rad(angle_deg))


def representative_poses(anatomy, side: Side, optics_deg: float = 0.0) -> list[ScopePose]:
    """Scope poses one nostril's examination needs, ordered so each follows the last closely.

    The shaft passes the nostril centre, pointing posteriorly (−normal), and
    tilted ±30° about the vertical and lateral axes; tips 10 mm outside and
    40 / 80 mm inside; rolls ±45° at depth. An angled scope's view turns with its
    roll, so for angled optics the rolls at depth go on to ±90° and ±150°.
    """
    n = anatomy.nostrils[side]
    c, inward = n.center_mm, -n.normal
    up = np.array([0.0, 0.0, 1.0])
    lateral = np.cross(inward, up)
    poses = []

    def add(direction, depth, roll=0.0):
        p = ScopePose.from_axis(c + depth * direction, direction, up, optics_deg)
        if roll:
            p = ScopePose(p.position_mm, p.shaft_axis, _rotate(p.roll_up, p.shaft_axis, roll), optics_deg)
        poses.append(p)

    add(inward, -10.0)
    add(inward, 40.0)
    add(inward, 80.0)
    add(inward, 80.0, 45.0)
    add(inward, 80.0, -45.0)
    if optics_deg:
        for roll in (90.0, 150.0, -90.0, -150.0):
            add(inward, 80.0, roll)
    for axis in (up, lateral):
        for tilt in (30.0, -30.0):
            d = _rotate(inward, axis, tilt)
            add(d, 40.0)
            add(d, 80.0)
            add(inward, 40.0)
    add(inward, -10.0)
    return poses


def evaluate_base(setup: RobotSetup, poses: list[ScopePose], options: IKOptions = IKOptions(),
                  max_substep_mm: float = 10.0, max_substep_deg: float = 10.0,
                  max_failures: int | None = None) -> tuple[int, float, float]:
    """Poses reached (sequentially, warm-started), the smallest joint margin and manipulability over them.

    Stops early (returning what it has) after ``max_failures`` unreachable poses.
    """
    data = setup.model.createData()
    targets = world_poses_to_base_m(setup, poses)
    shoulder, reach = flange_reach_m(setup)
    tip_T_flange = tip_T_flange_m(setup)
    from endonav.robot.reach import manipulability

    reached, margin, manip, q, prev = 0, 1.0, np.inf, None, None
    for i, target in enumerate(targets):
        r = None
        if np.linalg.norm((target * tip_T_flange).translation - shoulder) > 0.98 * reach:
            if max_failures is not None and (i + 1 - reached) > max_failures:
                break
            continue  # out of reach: no need to try
        if q is not None:
            qq = q
            for sub in substeps(prev, target, max_substep_mm, max_substep_deg):
                r = solve_ik(setup, sub, qq, options, data)
                qq = r.q
        if r is None or not r.converged:
            r = solve_ik_cold(setup, target, options, data, q_seeds=[q] if q is not None else None)
        if r.converged:
            reached += 1
            margin = min(margin, joint_margin(setup, r.q))
            manip = min(manip, manipulability(setup, r.q, data))
            q, prev = r.q, target
        elif max_failures is not None and (i + 1 - reached) > max_failures:
            break
    return reached, margin, (manip if reached else 0.0)


#: How many of the best bases on the representative poses are scored again on the plans' stops.
PLAN_FINALISTS = 6


#: Joint-limit margins above this (fraction of range) are all comfortable: between bases that keep it,
#: the larger manipulability (the farther from a singularity) decides.
COMFORTABLE_MARGIN = 0.2


def _base_frame(origin_mm, up, toward_mm):
    """Base with z = ``up`` and x facing ``toward_mm`` horizontally, shape (4, 4)."""
    x = toward_mm - origin_mm
    x = x - (x @ up) * up
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(up, x), up, origin_mm
    return T


def candidate_bases(anatomy, patient_position: str = "supine") -> list[tuple[np.ndarray, str]]:
    """Base poses around the head, each with a description, in world mm."""
    if patient_position not in ("supine", "upright"):
        raise EndoNavError(f"patient position {patient_position!r} is not 'supine' or 'upright'")
    nose = np.mean([n.center_mm for n in anatomy.nostrils.values()], axis=0)
    if patient_position == "supine":  # patient's anterior is the room's up; cranial (+z) is the head end of the table
        up, a, b = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
        names = {0: "beside the patient's right", 45: "at the head end, right", 90: "at the head end",
                 135: "at the head end, left", 180: "beside the patient's left"}
    else:  # sitting: the room's up is superior; the robot stands in front or beside
        up, a, b = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
        names = {0: "at the patient's right", 45: "in front, right", 90: "in front of the patient",
                 135: "in front, left", 180: "at the patient's left"}
    out = []
    for phi, where in names.items():
        direction = np.cos(np.deg2rad(phi)) * a + np.sin(np.deg2rad(phi)) * b
        for r_mm in (450.0, 550.0, 650.0):
            for h_mm in (-350.0, -200.0, -50.0):
                origin = nose + r_mm * direction + h_mm * up
                out.append((_base_frame(origin, up, nose),
                            f"{where}, {r_mm / 1000:.2f} m from the nose, {-h_mm / 1000:.2f} m below it"))
    return out


def placed_arm(arm: str, endoscope, anatomy, *, sides=None, patient_position: str = "supine",
               plan_poses=None) -> tuple[RobotSetup, BasePlacement]:
    """The arm ``arm`` names (:func:`~endonav.robot.model.arm_for`) holding ``endoscope``, its base placed.

    ``sides`` defaults to every nostril of ``anatomy`` (the base serves the whole examination);
    ``plan_poses`` as for :func:`place_base`.
    """
    from endonav.robot.model import arm_for, load_arm

    setup = load_arm(arm_for(arm, endoscope.optics_deg), endoscope=endoscope)
    if sides is None:
        sides = tuple(s for s in ("left", "right") if s in anatomy.nostrils)
    return place_base(setup, anatomy, sides=sides, patient_position=patient_position, plan_poses=plan_poses)


def place_base(setup: RobotSetup, anatomy, *, sides=("left", "right"), patient_position: str = "supine",
               min_margin: float = DEFAULT_MIN_MARGIN, world_T_base_mm: np.ndarray | None = None,
               options: IKOptions = IKOptions(restarts=4),
               plan_poses=None) -> tuple[RobotSetup, BasePlacement]:
    """Choose (or check a user-given) robot base pose for a bilateral examination.

    Parameters
    ----------
    setup : RobotSetup
    anatomy : Anatomy
    sides : sequence of {"left", "right"}
    patient_position : {"supine", "upright"}
    min_margin : float
        Joint-limit margin (fraction of range) a placement must keep to be ``ok``.
    world_T_base_mm : ndarray, shape (4, 4), optional
        A user-given base: evaluated and reported, not searched.
    plan_poses : sequence of sequence of ScopePose, optional
        Per pass, the poses its plan visits in order (see the module docstring): the
        :data:`PLAN_FINALISTS` best bases on the representative poses are scored on
        these too, each pass solved sequentially from its first pose.

    Returns
    -------
    setup : RobotSetup
        The robot with the chosen base.
    placement : BasePlacement
    """
    for side in sides:
        if side not in anatomy.nostrils:
            raise EndoNavError(f"the anatomy has no {side} nostril; it has {sorted(anatomy.nostrils)}")
    from endonav.robot.reach import pose_key

    # The search is deterministic (seeded IK restarts) and takes seconds: an examination run again on the same
    # head (a resumed or repeated run in one process) asks the same question and gets the answer kept on the head.
    key = ("base placement", _setup_key(setup), tuple(sides), patient_position, float(min_margin),
           None if world_T_base_mm is None else np.asarray(world_T_base_mm, float).tobytes(), options,
           tuple(tuple(pose_key(p) for p in seq) for seq in (plan_poses or ())))
    found = anatomy.derived(key, lambda: _place_base(setup, anatomy, sides, patient_position, min_margin,
                                                     world_T_base_mm, options, plan_poses))
    found.world_T_base_mm.setflags(write=False)  # shared by every asker: read, never changed in place
    return setup.with_base(found.world_T_base_mm), found


def _setup_key(setup: RobotSetup) -> tuple:
    """What of a robot decides where its base goes: the arm, its mount, its home configuration, its joint limits."""
    return (setup.arm, setup.urdf, setup.flange_frame, setup.flange_T_tip_m.tobytes(), setup.q_home.tobytes(),
            setup.q_lower.tobytes(), setup.q_upper.tobytes())


def _place_base(setup: RobotSetup, anatomy, sides, patient_position: str, min_margin: float, world_T_base_mm,
                options: IKOptions, plan_poses) -> BasePlacement:
    """:func:`place_base`'s search, uncached; returns the placement (the base is its ``world_T_base_mm``)."""
    poses = [p for side in sides for p in representative_poses(anatomy, side, setup.endoscope.optics_deg)]
    passes = [list(seq) for seq in (plan_poses or ()) if len(seq)]
    n_plan = sum(len(seq) for seq in passes)

    def score(s: RobotSetup, base_score=None) -> tuple[int, float, float]:
        reached, margin, manip = base_score or evaluate_base(s, poses, options)
        for seq in passes:  # each pass from its own start: the scope leaves the nose between passes
            r, m, mp = evaluate_base(s, seq, options)
            reached, margin, manip = reached + r, min(margin, m), min(manip, mp) if r else manip
        return reached, margin, manip

    total = len(poses) + n_plan
    if world_T_base_mm is not None:
        s = setup.with_base(world_T_base_mm)
        reached, margin, manip = score(s)
        return BasePlacement(s.world_T_base_mm, "given by the user", reached, total, margin,
                             reached == total and margin >= min_margin, 0, manip, n_plan)
    ranked = []
    candidates = candidate_bases(anatomy, patient_position)
    for T, where in candidates:
        s = setup.with_base(T)
        best = max((r[0] for r in ranked), default=None)
        allowed = None if best is None else len(poses) - best[0]
        reached, margin, manip = evaluate_base(s, poses, options, max_failures=allowed)
        ranked.append(((reached, min(margin, COMFORTABLE_MARGIN), manip), s, where, (reached, margin, manip)))
    ranked.sort(key=lambda r: r[0], reverse=True)
    if passes:  # the finalists scored on the plans' stops as well
        finalists = []
        for _, s, where, rep in ranked[:PLAN_FINALISTS]:
            reached, margin, manip = score(s, rep)
            finalists.append(((reached, min(margin, COMFORTABLE_MARGIN), manip), s, where, (reached, margin, manip)))
        ranked = sorted(finalists, key=lambda r: r[0], reverse=True)
    _, s, where, (reached, margin, manip) = ranked[0]
    return BasePlacement(s.world_T_base_mm, where, reached, total, margin,
                         reached == total and margin >= min_margin, len(candidates), manip, n_plan)
