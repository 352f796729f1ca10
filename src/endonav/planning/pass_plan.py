"""A full examination pass: entry, each objective's viewpoint in order, exit — one pose trajectory.

The scope starts outside the face in the exterior slab with its shaft on the
nostril axis, advances straight along that axis just past the opening, then
visits each target viewpoint in turn (one :func:`plan_to_pose` leg each),
returns to the nostril and withdraws along the axis. The joined trajectory is
checked again, as a whole, by the independent safety check.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from endonav.access.context import side_context
from endonav.access.entry import EntryAxis, entry_axis
from endonav.anatomy.ontology import Side
from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import EndoNavError, PassInfeasible
from endonav.planning.planner import (
    Plan,
    PlannerConfig,
    plan_along_shaft_lines,
    plan_direct,
    plan_to_pose,
    rerolled,
    shaft_line_pose,
    straight_trajectory,
)
from endonav.planning.legs_ahead import LEGS_AHEAD_MIN_STOPS, LegsAhead, legs_ahead_possible
from endonav.planning.safety import PLANNER_TOLERANCE_MM, SafetyReport, UnsafePlanError, check_trajectory
from endonav.planning.trajectory import PoseTrajectory
from endonav.stopwatch import Stopwatch


#: Detours A* gets on a leg with a deep end before the legs along shaft lines are tried.
QUICK_DETOURS = 8


def _leg(anatomy, side: Side, current: ScopePose, goal: ScopePose, scope: Endoscope, cfg: PlannerConfig,
         label: str, arm, strict_arm: bool = False, lines: bool = True) -> Plan:
    """The leg from ``current`` to ``goal``: on the free-space graph, else along the shafts' own lines.

    A viewpoint deep in a slit the graph's lattice does not resolve is still reached by sliding
    the scope in along its own clear shaft (:func:`~endonav.planning.planner.plan_along_shaft_lines`).
    Where an end of the leg lies deep enough to have a shaft line, the graph gets a few detours
    (:data:`QUICK_DETOURS`) before the lines are tried, and its full budget only when they fail
    too: in a slit, A* detours long around nodes no shaft reaches before it gives up. Last, two
    views at most :data:`~endonav.planning.planner.DIRECT_LEG_MAX_MM` apart are joined straight
    (:func:`~endonav.planning.planner.plan_direct`) where that leg passes the safety check. When
    everything fails, the graph's reason is the one given. ``lines=False``: no shaft lines (an
    extra view is worth a short detour, not a withdrawal to the nostril and back for each).
    """
    def graph(config):
        return plan_to_pose(anatomy, side, current, goal, scope, config, label=label, check=False, arm=arm,
                            strict_arm=strict_arm)

    deep = shaft_line_pose(anatomy, side, current) is not None or shaft_line_pose(anatomy, side, goal) is not None
    # (and no explanation of a refusal that the lines may make moot: it is made if everything fails;
    # an extra view with a deep end gets only the quick try: when it fails, the view is left out)
    quick = dataclasses.replace(cfg, max_detours=min(QUICK_DETOURS, cfg.max_detours),
                                explain_refusals=False) if deep else cfg
    try:
        return graph(quick)
    except UnsafePlanError:
        raise
    except EndoNavError as exc:
        first = exc
    if deep and lines:
        try:
            return plan_along_shaft_lines(anatomy, side, current, goal, scope, cfg, label, arm, strict_arm)
        except UnsafePlanError:
            raise
        except EndoNavError:
            pass
        if quick != cfg:
            try:
                return graph(cfg)
            except UnsafePlanError:
                raise
            except EndoNavError as exc:
                first = exc
    try:  # two nearby views the graph does not join (a slit, a neck): straight from one to the other
        return plan_direct(anatomy, side, current, goal, scope, cfg, label)
    except EndoNavError:
        pass
    raise first


def _together(a: dict, b: dict) -> dict:
    """Two legs' findings of the shafts (:meth:`~endonav.access.context.SideContext.restore_shaft_knowledge`) as one."""
    out = dict(a)
    for n, (idx, status) in b.items():
        if n in out:
            idx, status = np.concatenate([out[n][0], idx]), np.concatenate([out[n][1], status])
        out[n] = (idx, status)
    return out


@dataclass(frozen=True)
class PassPlan:
    """A planned examination pass.

    Attributes
    ----------
    side : str
    names : tuple of str
        Objective names in visiting order.
    trajectory : PoseTrajectory
        Entry, legs and exit joined; labels ``entry``, ``to:<name>``, ``exit``.
    legs : tuple of Plan
        One per objective plus the return to the nostril (unchecked alone:
        ``safety`` is ``None``; the joined pass is checked).
    entry : EntryAxis
    safety : SafetyReport
        Of the whole joined trajectory.
    timings_s : dict
    skipped : tuple of (str, str)
        Optional viewpoints left out, with why (no leg could reach them, or
        none could go on from them, or the arm could not follow the leg).
    joints : JointPath or None
        Planned with an arm: the joint trajectory that realises ``trajectory``
        (what execution runs; every pose reached, the limits kept at a margin).
    """

    side: Side
    names: tuple[str, ...]
    trajectory: PoseTrajectory
    legs: tuple[Plan, ...]
    entry: EntryAxis
    safety: SafetyReport
    timings_s: dict
    skipped: tuple = ()
    joints: object = None

    @property
    def path_length_mm(self) -> float:
        return self.trajectory.length_mm

    def viewpoint_indices(self) -> list[int]:
        """Index in ``trajectory`` of each objective's viewpoint (the last pose of its leg)."""
        out = []
        for lab, _, last in self.trajectory.segments():
            if lab.startswith("to:") and lab != "to:nostril":
                out.append(last)
        return out

    def to_json(self, with_legs: bool = True) -> dict:
        d = {
            "side": self.side,
            "objectives": list(self.names),
            "skipped": [{"name": n, "reason": r} for n, r in self.skipped],
            "path_length_mm": self.path_length_mm,
            "n_poses": len(self.trajectory),
            "viewpoint_indices": self.viewpoint_indices(),
            "entry": self.entry.to_json(),
            "safety": self.safety.to_json(),
            "timings_s": {k: round(float(v), 5) for k, v in self.timings_s.items()},
            "trajectory": self.trajectory.to_json(),
        }
        if self.joints is not None:
            d["joints"] = self.joints.to_json()
        if with_legs:
            d["legs"] = [{k: v for k, v in leg.to_json().items() if k != "trajectory"} for leg in self.legs]
        return d


#: Times a pass whose joined trajectory fails the independent check is planned again without the extra
#: views on whose legs it failed.
MAX_CHECK_REPAIRS = 3


def _optional_stops_at(report: SafetyReport, ends: list[int], stop_of_leg: list[int], optional: set) -> set[int]:
    """The optional stops to leave out where the joined pass failed the check (empty: none can help).

    The failing poses are those the report's failure lines name (``near pose N``); the leg holding
    pose ``N`` is the first whose last pose is at or after it. A failure on an optional stop's leg
    drops that stop; on an objective's leg, the optional stop it starts from (the leg changes).
    """
    import re

    bad = {int(m) for f in report.failures for m in re.findall(r"near pose (\d+)", f)}
    out = set()
    for pose in bad:
        k = next((j for j, e in enumerate(ends) if e >= pose), None)
        if k is None:  # the exit stretch
            continue
        if stop_of_leg[k] in optional:
            out.add(stop_of_leg[k])
        elif k > 0 and stop_of_leg[k - 1] in optional:
            out.add(stop_of_leg[k - 1])
    return out


class ArmCannotFollow(PassInfeasible):
    """The arm cannot hold the poses of a pass's start or one of its legs (whichever way it rolls).

    The robot's limit at its base placement, not the user's mistake: a
    :class:`~endonav.errors.PassInfeasible` at stage ``"reach"`` (the CLI exits 1).

    Attributes
    ----------
    stop_name : str or None
        The stop whose leg the arm cannot follow (None: the pass's entry or exit).
    """

    def __init__(self, message: str, stop_name: str | None = None):
        super().__init__(message, "reach")
        self.stop_name = stop_name


class StopUnreachable(EndoNavError):
    """No leg reaches one stop of a pass (an objective's viewpoint) from where the pass is before it.

    Attributes
    ----------
    stop_name : str
        The stop's name, as given to :func:`plan_pass` (a caller serving commands
        can leave that command out and plan the pass without it).
    """

    def __init__(self, message: str, stop_name: str):
        super().__init__(message)
        self.stop_name = stop_name


def _arm_leg(arm, joints, leg: Plan, name: str, watch: Stopwatch, replan, safe) -> tuple[Plan, object]:
    """``leg`` (or the same leg rolled the other way round, or planned again) with the joint path continued.

    The shortest roll is tried first; where the arm cannot follow it, or follows it
    with less than ``arm.options.good_margin`` left to a joint limit, the leg rolling a
    full turn either way is tried and the one with the largest margin kept. Where no
    roll of it can be followed, ``replan()`` plans the leg again with every chosen
    waypoint pose one the arm holds (cold IK, :func:`plan_to_pose` ``strict_arm``), and
    its rolls are tried the same way. A leg rolled the other way round is kept only when
    ``safe(trajectory)`` (the independent check of the leg alone): its frames between the
    waypoints turn about other axes than the shortest roll's, which the DP did not check.

    Raises
    ------
    ArmCannotFollow
        No roll of either leg is reachable.
    """
    from endonav.robot.reach import UnreachablePose, extend_path

    best, why = None, None
    for attempt in range(2):
        if attempt == 1:
            try:
                leg = replan()
            except EndoNavError as exc:
                raise ArmCannotFollow(f"the arm cannot follow any leg to {name}: with every waypoint pose one "
                                      f"it holds, {exc}", name) from None
        with watch.lap("reach"):
            for turns in (0, 1, -1):
                if turns and leg.roll_basis is None:
                    continue  # a leg along shaft lines: its straight stretches do not roll
                cand = leg if turns == 0 else rerolled(leg, turns)
                if turns and not safe(cand.trajectory):
                    continue
                try:
                    path, margin = extend_path(arm, joints, list(cand.trajectory.poses))
                except UnreachablePose as exc:
                    why = why or exc
                    continue
                if best is None or margin > best[2]:
                    best = (cand, path, margin)
                if margin >= arm.options.good_margin:
                    break
        if best is not None:
            return best[0], best[1]
    raise ArmCannotFollow(f"the arm cannot follow the leg to {name}: its pose {why.index} {why.reason}", name)


def _retraced(arm, joints, entry: PoseTrajectory, legs: list[Plan], watch: Stopwatch) -> tuple[Plan, object]:
    """A leg back along the way in: every pose of the entry stretch's end and of ``legs``, in reverse order.

    The arm held each of them on the way in, and the independent check passed them, so
    the reverse is a way out that needs no new geometry, only its joint path (sequential
    IK from ``joints``, which follows the same configurations back).

    Returns
    -------
    leg : Plan
        The last of ``legs`` with the reversed poses (``extra["retraced"]``: how many legs, how long).
    joints : JointPath
        ``joints`` continued along it.

    Raises
    ------
    UnreachablePose
        The arm cannot follow even the way back.
    """
    from endonav.robot.reach import extend_path

    way = PoseTrajectory(entry.poses[-1:], entry.side, entry.optics_deg, ("retraced",), entry.scope)
    for leg in legs:
        way = way.concat(leg.trajectory)
    poses = way.poses[::-1]
    back = PoseTrajectory(poses, way.side, way.optics_deg, ("to:nostril",) * len(poses), way.scope)
    with watch.lap("reach"):
        after, _ = extend_path(arm, joints, list(back.poses))
    length = back.length_mm
    return dataclasses.replace(legs[-1], waypoints_mm=back.positions_mm, trajectory=back, raw_length_mm=length,
                               smoothed_length_mm=length, safety=None, timings_s={},
                               n_candidates=np.ones(len(poses), dtype=int), roll_basis=None,
                               extra={"retraced": {"legs": len(legs), "length_mm": round(length, 2)}}), after


def plan_pass(anatomy, side: Side, viewpoints: list[ScopePose], scope: Endoscope | None = None,
              config: PlannerConfig | None = None, names: list[str] | None = None,
              withdraw: bool = True, optional=(), start: ScopePose | None = None,
              arm=None, q_start=None, ahead: bool = False) -> PassPlan:
    """Plan entry → each viewpoint in order → exit as one checked trajectory.

    Parameters
    ----------
    viewpoints : list of ScopePose
        Target viewpoints of the pass's objectives, in visiting order.
    names : list of str, optional
        Objective names (labels ``to:<name>``); default ``objective1``, ...
    withdraw : bool
        Return to the nostril and exit (``False``: end at the last viewpoint,
        as for a single command).
    optional : iterable of int
        Indices of viewpoints that may be left out when no leg reaches them,
        or when the next viewpoint cannot be reached from them (an
        examination's extra views); the plan lists them in ``skipped``.
    start : ScopePose, optional
        Where the scope is. None: outside the face, so the pass begins with the
        straight entry stretch; a pose inside the nose (the viewer's scope, already
        in) begins the first leg there.
    arm : ArmReach, optional
        The placed robot (:func:`endonav.robot.reach.arm_reach`): every leg is
        followed by sequential IK as it is planned, rolled the other way round
        where the shortest roll winds a joint into its limit; a leg the arm cannot
        follow is treated as a leg that cannot be planned (an optional view is left
        out). The plan then carries its joint trajectory (``joints``).
    q_start : ndarray, optional
        With ``arm``: where the arm is (tried first as the start configuration).
    ahead : bool
        Plan later legs on a second core while the arm follows the earlier ones
        (:mod:`endonav.planning.legs_ahead`; the same plan, sooner), where a child
        process can be made and the pass has at least
        :data:`~endonav.planning.legs_ahead.LEGS_AHEAD_MIN_STOPS` stops. For a caller
        with a core to spare: nothing else of its own computing meanwhile.

    Raises
    ------
    StopUnreachable
        When an objective is unreachable (the message and ``stop_name`` name it);
    ArmCannotFollow
        When the arm cannot hold the start or a leg to an objective (``stop_name``).
    UnsafePlanError
        When the joined trajectory fails the safety check.
    """
    from endonav.robot.reach import UnreachablePose, extend_path

    scope = scope or Endoscope(optics_deg=viewpoints[0].optics_deg if viewpoints else 0.0)
    cfg = config or PlannerConfig()
    if not viewpoints:
        raise EndoNavError("a pass needs at least one objective")
    names = list(names or [f"objective{i + 1}" for i in range(len(viewpoints))])
    if len(names) != len(viewpoints):
        raise EndoNavError(f"{len(names)} names for {len(viewpoints)} viewpoints")
    d_min = cfg.clearance_mm(scope)

    def judged(traj):  # the independent check as the planner judges its own plans: no tolerance
        return check_trajectory(anatomy, side, traj, scope, d_min,
                                max_orientation_step_deg=cfg.max_orientation_step_deg, tolerance_mm=PLANNER_TOLERANCE_MM)

    watch = Stopwatch()  # the legs' timings are summed into its times, the pass's own stages added
    ent = entry_axis(side_context(anatomy, side, scope, d_min))
    if start is None:
        traj = straight_trajectory(ent.outside, ent.inside, cfg.waypoint_spacing_mm, "entry", side, scope)
        begin = ent.inside
    else:
        traj = PoseTrajectory((start,), side, scope.optics_deg, ("start",), scope)
        begin = start
    stops = list(zip(names, viewpoints)) + ([("nostril", ent.inside)] if withdraw else [])
    optional = set(optional)

    # Every leg is planned from what was known of the nodes' shaft reachability when the pass began, not from
    # what the legs before it found (A*'s detours follow what is known): so a leg is the same whoever plans it
    # and whenever (a child planning ahead, or in line), and what the pass's legs found is kept when it ends.
    ctx = side_context(anatomy, side, scope, d_min, cfg.grid_step_mm)
    known = ctx.shaft_knowledge()
    learned: dict[int, dict] = {}  # stop -> what the leg into it found (the legs the pass keeps)

    def leg_into(i_from: int, i_stop: int, strict_arm: bool = False) -> tuple[Plan, dict]:
        """The leg from stop ``i_from`` (-1: where the pass begins) into stop ``i_stop``, and what it found."""
        name, vp = stops[i_stop]
        current = stops[i_from][1] if i_from >= 0 else begin
        try:  # extra views (optional stops): on the graph only
            leg = _leg(anatomy, side, current, vp, scope, cfg, f"to:{name}", arm, strict_arm=strict_arm,
                       lines=i_stop not in optional)
        finally:
            found = ctx.restore_shaft_knowledge(known)
        return leg, found

    legs_ahead = None
    if ahead and len(stops) >= LEGS_AHEAD_MIN_STOPS and legs_ahead_possible():
        legs_ahead = LegsAhead(leg_into, len(stops), optional)  # its first leg planned while the arm takes the entry
    try:
        joints = None
        if arm is not None:
            with watch.lap("reach"):
                try:
                    joints, _ = extend_path(arm, None, list(traj.poses), q_start)
                except UnreachablePose as exc:
                    raise ArmCannotFollow(f"the arm cannot hold the {'entry' if start is None else 'start'} pose "
                                          f"{exc.index}: {exc.reason}") from None
        return _plan_stops(anatomy, side, scope, cfg, names, stops, optional, start, traj, joints, arm,
                           ent, withdraw, judged, watch, leg_into, legs_ahead, learned)
    finally:
        if legs_ahead is not None:
            legs_ahead.close()
        for i in sorted(learned):
            ctx.learn_shafts(learned[i])


def _plan_stops(anatomy, side, scope, cfg, names, stops, optional, start, traj, joints, arm, ent,
                withdraw, judged, watch, leg_into, legs_ahead, learned) -> PassPlan:
    """:func:`plan_pass` from its first stop on: each stop's leg, the exit, the check of the joined pass.

    ``learned`` receives, per stop whose leg the pass keeps, what planning that leg found of the shafts.
    """
    from endonav.robot.reach import UnreachablePose, extend_path

    times = watch.times
    start_traj, start_joints = traj, joints
    dropped: dict[int, str] = {}  # optional stops whose legs made the joined pass fail the check
    skipped, done = [], []  # skipped: (stop index, name, why); done: (stop index, leg, joint path after it)
    resume = 0  # stops before this one keep the legs of the previous attempt
    for attempt in range(MAX_CHECK_REPAIRS + 1):
        traj, joints = start_traj, start_joints
        skipped = [x for x in skipped if x[0] < resume]
        done = [x for x in done if x[0] < resume]
        for i in [i for i in learned if i >= resume]:
            del learned[i]
        for i_stop, (name, vp) in enumerate(stops):
            if i_stop < resume:
                continue
            if i_stop in dropped:
                skipped.append((i_stop, name, dropped[i_stop]))
                continue
            while True:
                i_from = done[-1][0] if done else -1
                before = done[-1][2] if done else joints
                try:
                    got = None
                    if legs_ahead is not None and attempt == 0:  # the leg the child planned, or its failure
                        legs_ahead.at(i_stop - 1, [i for i, _, _ in done])
                        got = legs_ahead.take(i_from, i_stop)
                    if got is not None and got[1] is not None:
                        raise got[1]
                    leg, found = got[0] if got is not None else leg_into(i_from, i_stop)
                    after = None
                    if arm is not None:
                        replanned = []

                        def replan(a=i_from, b=i_stop):
                            again, more = leg_into(a, b, strict_arm=True)
                            replanned.append(more)
                            return again

                        leg, after = _arm_leg(arm, before, leg, name, watch, replan, lambda t: judged(t).ok)
                        for more in replanned:
                            found = _together(found, more)
                except UnsafePlanError:
                    raise
                except EndoNavError as exc:  # say which objective failed
                    if i_stop in optional:
                        skipped.append((i_stop, name, str(exc)))
                        break
                    if done and done[-1][0] in optional:
                        # An extra view from which the next objective cannot be reached is left out instead.
                        j, _, _ = done.pop()
                        learned.pop(j, None)
                        skipped.append((j, stops[j][0], f"no leg from it reaches {name}: {exc}"))
                        continue
                    if (isinstance(exc, ArmCannotFollow) and withdraw and i_stop == len(stops) - 1
                            and start is None and done):
                        # The way back to the nostril the arm cannot follow: the way in, retraced, it can.
                        try:
                            leg, after = _retraced(arm, before, start_traj, [lg for _, lg, _ in done], watch)
                        except UnreachablePose:
                            raise exc from None
                        done.append((i_stop, leg, after))
                        break
                    if isinstance(exc, ArmCannotFollow):
                        raise
                    raise StopUnreachable(f"cannot reach {name}: {exc}", name) from None
                for k, v in leg.timings_s.items():
                    times[k] = times.get(k, 0.0) + v
                done.append((i_stop, leg, after))
                learned[i_stop] = found
                break
        if legs_ahead is not None:
            legs_ahead.close()  # every stop planned: a repair plans in line (its stops are left out)
        legs = [leg for _, leg, _ in done]
        if arm is not None and done:
            joints = done[-1][2]
        kept = [stops[i][0] for i, _, _ in done if i < len(names)]
        ends = []  # index in the joined trajectory of each leg's last pose
        for leg in legs:
            traj = traj.concat(leg.trajectory)
            ends.append(len(traj) - 1)
        if withdraw:
            out = straight_trajectory(ent.inside, ent.outside, cfg.waypoint_spacing_mm, "exit", side, scope)
            traj = traj.concat(out)
            if arm is not None:
                with watch.lap("reach"):
                    try:
                        joints, _ = extend_path(arm, joints, list(out.poses))
                    except UnreachablePose as exc:
                        raise ArmCannotFollow(f"the arm cannot withdraw the scope: exit pose {exc.index} "
                                              f"{exc.reason}") from None
        if joints is not None and int(joints.source_index.max()) + 1 != len(traj):  # a bug, not the user's
            raise RuntimeError(f"joint path of {int(joints.source_index.max()) + 1} poses for {len(traj)} planned")
        # The joined pass is checked again as a whole (junctions included).
        with watch.lap("safety"):  # legs are planned unchecked: no leg has a safety time to add to
            report = judged(traj)
        if report.ok:
            break
        culprits = _optional_stops_at(report, ends, [i for i, _, _ in done], optional)
        if not culprits or attempt == MAX_CHECK_REPAIRS:
            times["total"] = watch.elapsed()
            raise UnsafePlanError(report, "pass plan")
        for i in culprits:  # left out, and the pass planned again without them (the legs before kept)
            dropped[i] = f"its leg made the pass fail the independent check: {report.failures[0]}"
        resume = min(culprits)
    times["total"] = watch.elapsed()  # the whole pass, replacing the sum of the legs' totals
    return PassPlan(side, tuple(kept), traj, tuple(legs), ent, report, times,
                    tuple((name, why) for _, name, why in sorted(skipped, key=lambda x: x[0])), joints)
