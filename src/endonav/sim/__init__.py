"""Sim stage: kinematic execution of plans on the simulated robot.

* :mod:`~endonav.sim.execute` — fixed-rate kinematic execution and its log (:class:`ExecutionLog`);
* :mod:`~endonav.sim.monitor` — the independent safety monitor (does not use the planner);
* :mod:`~endonav.sim.render` — the virtual endoscope along the executed run (observations, frames);
* :mod:`~endonav.sim.run` — plan → IK → timing → monitored execution → camera (:func:`execute_plan`);
* :mod:`~endonav.sim.plot` — a picture of an executed pass; :mod:`~endonav.sim.commands` — ``endonav execute``.
"""
