"""Sim stage: kinematic execution of plans on the simulated robot.

* :mod:`~endonav.sim.execute` — fixed-rate kinematic execution and its log (:class:`ExecutionLog`);
* :mod:`~endonav.sim.monitor` — the independent safety monitor (does not use the planner);
* :mod:`~endonav.sim.spline_check` — the timed joint spline checked before it runs (:func:`check_spline`);
* :mod:`~endonav.sim.render` — the virtual endoscope along the executed run (observations, frames);
* :mod:`~endonav.sim.run` — plan → IK → timing → execution check → monitored execution → camera (:func:`execute_plan`);
* :mod:`~endonav.sim.plot` — a picture of an executed pass; :mod:`~endonav.sim.commands` — ``endonav execute``.
"""

from endonav._exports import lazy_exports

__all__ = [
    "ExecutionLog", "PassResult", "SafetyLimits", "SafetyMonitor", "SplineCheck", "check_spline", "execute_plan",
    "run_pass",
]

__getattr__, __dir__ = lazy_exports(__name__, globals(), {
    "endonav.sim.run": ("PassResult", "execute_plan", "run_pass"),
    "endonav.sim.execute": ("ExecutionLog",),
    "endonav.sim.monitor": ("SafetyLimits", "SafetyMonitor"),
    "endonav.sim.spline_check": ("SplineCheck", "check_spline"),
})
