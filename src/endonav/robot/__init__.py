"""Robot stage: the arm holding the endoscope.

* :mod:`~endonav.robot.model` — pinocchio model from a URDF (default Franka Panda), scope mount, mm/m boundary;
* :mod:`~endonav.robot.placement` — automatic (or checked user-given) base placement for a bilateral exam;
* :mod:`~endonav.robot.ik` — damped-least-squares IK of the full 6-D tip pose, sequential and warm-started;
* :mod:`~endonav.robot.timing` — TOPP-RA timing under tip, angular and joint limits (:class:`JointTrajectory`);
* :mod:`~endonav.robot.trajectory` — plan loading and straight-insertion test passes.
"""
