"""Planning stage: geometry-constrained endoscope motion (paper, "Collision-Aware Tip
Trajectory Planning" and "Global Pose Optimization").

The free space, the nostril shafts and the shaft clearance it plans with
are the :mod:`endonav.access` kernel's (shared with the viewpoint stage).

Modules
-------
astar
    A* with the Euclidean heuristic; start and goal projected onto the graph.
smoothing
    Shortcut smoothing under the same clearance (never longer) and resampling.
orientation_dp
    Dynamic programme over nostril-pivot orientation candidates against a
    slerped baseline of view directions.
trajectory
    :class:`~endonav.planning.trajectory.PoseTrajectory`, the value handed to execution.
safety
    The independent safety check (shares no code with the planner).
planner
    :func:`~endonav.planning.planner.plan_to_pose`, the front door.
pass_plan
    :func:`~endonav.planning.pass_plan.plan_pass`: entry, objectives, exit.
targets
    Stand-in goals in front of a structure (benchmarks, tests, ``--goal``).
"""

from endonav._exports import lazy_exports

__all__ = [
    "PassPlan", "Plan", "PlannerConfig", "PoseTrajectory", "SafetyReport", "UnsafePlanError",
    "check_trajectory", "plan_pass", "plan_to_pose",
]

__getattr__, __dir__ = lazy_exports(__name__, globals(), {
    "endonav.planning.pass_plan": ("PassPlan", "plan_pass"),
    "endonav.planning.planner": ("Plan", "PlannerConfig", "plan_to_pose"),
    "endonav.planning.safety": ("SafetyReport", "UnsafePlanError", "check_trajectory"),
    "endonav.planning.trajectory": ("PoseTrajectory",),
})
