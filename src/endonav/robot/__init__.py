"""Robot stage: the arm holding the endoscope.

* :mod:`~endonav.robot.model` — pinocchio model from a URDF (default Franka Panda), scope mount, mm/m boundary;
* :mod:`~endonav.robot.placement` — automatic (or checked user-given) base placement for a bilateral exam;
* :mod:`~endonav.robot.ik` — damped-least-squares IK of the full 6-D tip pose, sequential and warm-started;
* :mod:`~endonav.robot.timing` — TOPP-RA timing under tip, angular and joint limits (:class:`JointTrajectory`);
* :mod:`~endonav.robot.trajectory` — plan loading and straight-insertion test passes.
"""

from endonav._exports import lazy_exports

__all__ = [
    "BasePlacement", "IKOptions", "JointTrajectory", "RobotSetup", "UnreachablePose", "load_robot",
    "place_base", "solve_trajectory", "time_parameterize",
]

__getattr__, __dir__ = lazy_exports(__name__, globals(), {
    "endonav.robot.model": ("RobotSetup", "load_robot"),
    "endonav.robot.placement": ("BasePlacement", "place_base"),
    "endonav.robot.ik": ("IKOptions", "UnreachablePose", "solve_trajectory"),
    "endonav.robot.timing": ("JointTrajectory", "time_parameterize"),
})
