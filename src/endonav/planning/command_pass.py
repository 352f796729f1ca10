"""From surgeon's commands to one planned pass: interpret → viewpoints → plan, written once.

The ``endonav plan`` command, the examination (one pass of its protocol) and
the web viewer (one typed or spoken command) all turn words into a motion
the same way:

1. every command is interpreted against the scene graph (validated
   objectives; nothing unknown reaches geometry);
2. the pass's side is the one given, else the one the commands name;
3. each objective gets its viewpoint, chosen from where the previous one
   left the scope (optionally followed by next-best views);
4. :func:`~endonav.planning.pass_plan.plan_pass` plans the legs between them
   and checks the joined trajectory with the independent safety check.

What differs between the callers is passed in: how a viewpoint is chosen,
the extra views, how stops are named, where the scope starts.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from endonav.anatomy.ontology import Side, check_side
from endonav.command.interpret import interpret
from endonav.command.objective import Objective
from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import EndoNavError
from endonav.planning.pass_plan import PassPlan, plan_pass
from endonav.planning.planner import PlannerConfig
from endonav.stopwatch import Stopwatch
from endonav.viewpoint.select import Viewpoint, ViewpointConfig, home_pose, target_viewpoint

__all__ = ["CommandFailed", "CommandPass", "choose_stops", "objective_name", "plan_commands"]

#: ``(objective, current pose) -> Viewpoint``: how a stop's viewpoint is chosen.
ChooseViewpoint = Callable[[Objective, ScopePose], Viewpoint]
#: ``(objective, its viewpoint pose) -> [ScopePose, ...]``: next-best views after it (may be skipped).
ExtraViews = Callable[[Objective, ScopePose], list]
#: ``(command, objective, objectives of that command) -> str``: the stop's name (leg label ``to:<name>``).
StopName = Callable[[str, Objective, Sequence[Objective]], str]


class CommandFailed(EndoNavError):
    """One command could not be interpreted, or one of its objectives has no viewpoint.

    Attributes
    ----------
    command : str
        The command as given.
    stage : {"interpret", "viewpoint"}
        Where it failed.
    reason : EndoNavError
        The error of that stage (its message is what the user should read).
    objectives : tuple of Objective
        Every objective interpreted before the failure (all of them when ``stage`` is ``"viewpoint"``).
    """

    def __init__(self, command: str, stage: str, reason: EndoNavError, objectives=()):
        super().__init__(f"command {command!r}: {reason}")
        self.command, self.stage, self.reason, self.objectives = command, stage, reason, tuple(objectives)


@dataclass(frozen=True)
class CommandPass:
    """Commands turned into one planned pass.

    Attributes
    ----------
    side : {"left", "right"}
    objectives : tuple of Objective
        In visiting order.
    viewpoints : tuple of Viewpoint
        One per objective.
    plan : PassPlan
        Entry (or the start pose), every stop, exit when withdrawn; safety-checked.
    timings_s : dict of str -> float
        ``interpret``, ``viewpoint``, ``planning`` and ``total`` seconds.
    """

    side: Side
    objectives: tuple
    viewpoints: tuple
    plan: PassPlan
    timings_s: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"side": self.side, "objectives": [o.to_json() for o in self.objectives],
                "viewpoints": [v.to_json() for v in self.viewpoints], "plan": self.plan.to_json(),
                "timings_s": dict(self.timings_s)}


def objective_name(objective: Objective, k: int) -> str:
    """A stop name from the objective itself: ``middle_turbinate_left``, ``roof_slightly``, ``objective3``."""
    d = objective.to_json()
    if d.get("kind") == "structure" and d.get("structure"):
        return d["structure"] + (f"_{d['side']}" if d.get("side") else "")
    if d.get("direction"):
        return f"{d['direction']}_{d.get('magnitude', '')}".rstrip("_")
    return f"objective{k}"


def _interpret_all(commands: Sequence[str], scene, side: Side | None) -> list[tuple[str, list[Objective]]]:
    """Each command with its objectives, in order; the first that fails raises :class:`CommandFailed`."""
    out: list[tuple[str, list[Objective]]] = []
    for cmd in commands:
        try:
            out.append((cmd, list(interpret(cmd, scene, side=side))))
        except EndoNavError as exc:
            raise CommandFailed(cmd, "interpret", exc, [o for _, objs in out for o in objs]) from None
    return out


def _pass_side(side: Side | None, objectives: Sequence[Objective]) -> Side:
    """The side given, else the one the objectives name (left when they name none)."""
    if side is not None:
        return check_side(side)
    named = {o.side for o in objectives if getattr(o, "side", None)}
    if len(named) > 1:
        raise EndoNavError("the commands name both sides; one pass goes through one nostril: give --side")
    return named.pop() if named else "left"


def plan_commands(anatomy, scene, commands: Sequence[str], scope: Endoscope, side: Side | None = None, *,
                  start: ScopePose | None = None, choose_viewpoint: ChooseViewpoint | None = None,
                  extra_views: ExtraViews | None = None, stop_name: StopName | None = None,
                  config: PlannerConfig | None = None, viewpoint_config: ViewpointConfig | None = None,
                  withdraw: bool = True, on_objectives: Callable[[tuple], None] | None = None,
                  on_viewpoint: Callable[[tuple], None] | None = None, arm=None, q_start=None,
                  ahead: bool = False) -> CommandPass:
    """Interpret commands, choose each objective's viewpoint and plan the pass through them.

    Parameters
    ----------
    anatomy : Anatomy
    scene : SceneGraph
    commands : sequence of str
        In visiting order; each may hold several objectives ("... and then ...").
    scope : Endoscope
    side : {"left", "right"}, optional
        The nostril; default the side the commands name (they must not name both), else left.
    start : ScopePose, optional
        Where the scope is (the first viewpoint is chosen from there and the first leg starts
        there); default outside the face, the pass beginning with the entry stretch and the
        first viewpoint chosen from just inside the nostril.
    choose_viewpoint : callable, optional
        ``(objective, current pose) -> Viewpoint``; default
        :func:`~endonav.viewpoint.select.target_viewpoint` with ``viewpoint_config``.
    extra_views : callable, optional
        ``(objective, viewpoint pose) -> list of ScopePose``: next-best views after a stop; the
        planner may leave them out when no leg reaches them.
    stop_name : callable, optional
        ``(command, objective, objectives of that command) -> str``; default :func:`objective_name`.
    config : PlannerConfig, optional
    viewpoint_config : ViewpointConfig, optional
        For the default viewpoint choice and the start just inside the nostril.
    withdraw : bool
        Return to the nostril and exit at the end.
    on_objectives, on_viewpoint : callable, optional
        Told the interpreted objectives (once) and the viewpoints so far (after each), for
        progress shown while the pass is planned.
    arm : ArmReach, optional
        The placed robot: the legs are planned so it can follow them and the plan
        carries the joint trajectory (see :func:`~endonav.planning.pass_plan.plan_pass`);
        the default ``choose_viewpoint`` then picks only viewpoints the arm holds (a
        given ``choose_viewpoint`` does its own asking).
    q_start : ndarray, optional
        With ``arm``: where the arm is.
    ahead : bool
        Plan later legs on a second core (:func:`~endonav.planning.pass_plan.plan_pass`).

    Returns
    -------
    CommandPass

    Raises
    ------
    CommandFailed
        A command that cannot be interpreted, or an objective no feasible pose shows.
    EndoNavError
        Commands naming both sides without ``side``; a viewpoint no leg reaches (from :func:`plan_pass`).
    UnsafePlanError
        The joined trajectory fails the independent safety check.
    """
    vcfg = viewpoint_config or ViewpointConfig()
    if choose_viewpoint is None:
        reachable = arm.reachable if arm is not None else None

        def choose_viewpoint(objective, current):
            return target_viewpoint(anatomy, scene, objective, scope, current, vcfg, reachable=reachable)
    watch = Stopwatch()
    with watch.lap("interpret"):
        interpreted = _interpret_all(commands, scene, side)
    objectives = tuple(o for _, objs in interpreted for o in objs)
    if on_objectives is not None:
        on_objectives(objectives)
    side = _pass_side(side, objectives)
    with watch.lap("viewpoint"):
        viewpoints, poses, names, optional = _stops(
            anatomy, side, scope, vcfg, interpreted, start, choose_viewpoint, extra_views, stop_name, on_viewpoint)
    with watch.lap("planning"):
        plan = plan_pass(anatomy, side, poses, scope, config, names=names, withdraw=withdraw,
                         optional=optional, start=start, arm=arm, q_start=q_start, ahead=ahead)
    watch.times["total"] = watch.elapsed()
    return CommandPass(side, objectives, tuple(viewpoints), plan, watch.times)


def choose_stops(anatomy, scene, commands: Sequence[str], scope: Endoscope, side: Side, *,
                 choose_viewpoint: ChooseViewpoint, extra_views: ExtraViews | None = None,
                 start: ScopePose | None = None,
                 viewpoint_config: ViewpointConfig | None = None) -> list[ScopePose]:
    """The poses a pass of these commands would visit (viewpoints and extra views, in order), unplanned.

    What :func:`plan_commands` chooses before it plans any leg, with the same
    ``choose_viewpoint`` and ``extra_views``: for a survey of where the scope will
    go (the robot base is placed on it) without planning the paths.

    Returns
    -------
    list of ScopePose

    Raises
    ------
    CommandFailed
        As :func:`plan_commands`, at ``"interpret"`` or ``"viewpoint"``.
    """
    vcfg = viewpoint_config or ViewpointConfig()
    interpreted = _interpret_all(commands, scene, side)
    return _stops(anatomy, side, scope, vcfg, interpreted, start, choose_viewpoint, extra_views, None, None)[1]


def _stops(anatomy, side: Side, scope: Endoscope, vcfg: ViewpointConfig, interpreted, start, choose_viewpoint,
           extra_views, stop_name, on_viewpoint):
    """Viewpoints, the poses to visit (viewpoints and their extra views), their names and the optional ones."""
    objectives = [o for _, objs in interpreted for o in objs]
    current = start or home_pose(anatomy, side, scope, vcfg)
    viewpoints, poses, names, optional = [], [], [], []
    k = 0
    for cmd, objs in interpreted:
        for obj in objs:
            k += 1
            try:
                vp = choose_viewpoint(obj, current)
                extras = list(extra_views(obj, vp.pose)) if extra_views is not None else []
            except EndoNavError as exc:
                raise CommandFailed(cmd, "viewpoint", exc, objectives) from None
            viewpoints.append(vp)
            if on_viewpoint is not None:
                on_viewpoint(tuple(viewpoints))
            name = stop_name(cmd, obj, objs) if stop_name is not None else objective_name(obj, k)
            optional += range(len(poses) + 1, len(poses) + 1 + len(extras))
            poses += [vp.pose, *extras]
            names += [name] + [f"{name} (view {j})" for j in range(2, len(extras) + 2)]
            current = poses[-1]  # the next objective starts where this inspection ended
    return viewpoints, poses, names, optional
