"""Planning stage: geometry-constrained endoscope motion (paper, "Collision-Aware Tip
Trajectory Planning" and "Global Pose Optimization").

Modules
-------
freespace
    The side's free space (``φ ≥ d_min`` in its airway, reachable from the
    nostril) as a 26-connected graph on a ~1 mm lattice.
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

# Lazy exports: importing ``endonav.planning.safety`` alone must not load the planner.
_EXPORTS = {
    "PassPlan": "pass_plan", "plan_pass": "pass_plan",
    "Plan": "planner", "PlannerConfig": "planner", "plan_to_pose": "planner",
    "SafetyReport": "safety", "UnsafePlanError": "safety", "check_trajectory": "safety",
    "PoseTrajectory": "trajectory",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(f"endonav.planning.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'endonav.planning' has no attribute {name!r}")
