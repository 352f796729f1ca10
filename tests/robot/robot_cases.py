"""Shared, cached robot objects on the demo head for the robot and sim tests."""

from __future__ import annotations

import functools
import sys
from pathlib import Path

_ROOT_CONFTEST = Path(__file__).resolve().parents[1] / "conftest.py"


def _root_conftest():
    for mod in list(sys.modules.values()):
        f = getattr(mod, "__file__", None)
        if f and Path(f).resolve() == _ROOT_CONFTEST and hasattr(mod, "phantom_head"):
            return mod
    return None  # pragma: no cover - outside pytest


def phantom_head(seed: int):
    """The session's cached phantom (tests/conftest.py), so it is generated once per run."""
    root = _root_conftest()
    return root.phantom_head(seed) if root is not None else _own_phantom(seed)


def planning_head(seed: int):
    """The session's cached tissue view of the phantom (tests/conftest.py): the anatomy the planner works on."""
    root = _root_conftest()
    if root is not None:
        return root.planning_head(seed)
    from endonav.access.tissue import tissue_view  # pragma: no cover
    from endonav.anatomy.contact import DEFAULT_SAFETY

    return tissue_view(_own_phantom(seed), DEFAULT_SAFETY)


@functools.lru_cache(maxsize=2)
def _own_phantom(seed: int):  # pragma: no cover
    from endonav.anatomy.phantom import generate_phantom

    return generate_phantom(seed)


@functools.lru_cache(maxsize=1)
def robot():
    from endonav.robot.model import load_robot

    return load_robot()


@functools.lru_cache(maxsize=1)
def placed():
    """(setup, placement) of the Panda beside the demo head."""
    from endonav.robot.placement import place_base

    return place_base(robot(), phantom_head(0))


@functools.lru_cache(maxsize=2)
def insertion(side: str):
    """Straight insertion pass (with a roll at depth) through the demo head's nostril.

    Judged on the tissue view, as the planner judges a shaft: the 4 mm scope goes deep along the floor
    passage touching mucosa within the default safety model (kept clear of every wall it would stop
    at the valve, about 14 mm in).
    """
    from endonav.robot.trajectory import insertion_trajectory

    return insertion_trajectory(planning_head(0), side)


@functools.lru_cache(maxsize=2)
def dense_insertion(side: str):
    from endonav.sim.run import densify

    return densify(list(insertion(side).poses))[0]


@functools.lru_cache(maxsize=2)
def ik_solution(side: str):
    from endonav.robot.ik import solve_trajectory

    return solve_trajectory(placed()[0], dense_insertion(side))


@functools.lru_cache(maxsize=2)
def timed(side: str):
    from endonav.robot.timing import time_parameterize

    return time_parameterize(placed()[0], ik_solution(side).q)


def distance_to_polyline(p_mm, vertices_mm):
    """Exact distance of points (T, 3) from a polyline (M, 3), segment by segment, shape (T,)."""
    import numpy as np

    p_mm, vertices_mm = np.asarray(p_mm, dtype=float), np.asarray(vertices_mm, dtype=float)
    best = np.full(len(p_mm), np.inf)
    for a, b in zip(vertices_mm[:-1], vertices_mm[1:]):
        ab = b - a
        t = np.clip((p_mm - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p_mm - (a + t[:, None] * ab), axis=1))
    return best


def pose_case(path):
    """A recorded case of tests/data (a cohort's poses with the arm that planned them):
    (robot set-up on the examination's base, the poses, the planned configuration at the first)."""
    import json

    import numpy as np

    from endonav.endoscope.catalogue import scope_from_spec
    from endonav.endoscope.scope import ScopePose
    from endonav.robot.model import load_arm

    d = json.loads(Path(path).read_text())
    setup = load_arm(d["arm"], endoscope=scope_from_spec(d["scope"])).with_base(np.array(d["world_T_base_mm"]))
    poses = [ScopePose.from_matrix(np.vstack([T, [0.0, 0.0, 0.0, 1.0]])) for T in d["world_T_tip_mm"]]
    return setup, poses, np.array(d["q_start"])
