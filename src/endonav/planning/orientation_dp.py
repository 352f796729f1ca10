"""Global orientation selection along the tip path by dynamic programming.

At waypoint ``i`` there are ``K_i`` candidate viewing directions ``c_{i,k}``
(the optical forward of each nostril-pivot proposal). Pick one index per
waypoint minimizing (paper, "Global Pose Optimization")::

    C = Σ_{i=1..N} w_loc θ(c_{i−1,k_{i−1}}, c_{i,k_i})²  +  Σ_{i=0..N} w_goal θ(c_{i,k_i}, c̄_i)²

where ``θ`` is the angle and ``c̄`` a baseline sequence slerped from the
initial to the target view direction. The chain structure makes this an
exact Viterbi recursion, O(Σ K_{i−1} K_i).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from endonav.errors import EndoNavError


class NoOrientationSequence(EndoNavError):
    """Forbidden transitions leave no candidate sequence; ``waypoint`` is where the last one died."""

    def __init__(self, waypoint: int):
        self.waypoint = waypoint
        super().__init__(f"no orientation sequence reaches waypoint {waypoint} without a forbidden transition")


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (rad) between rows of unit vectors ``a`` (M, 3) and ``b`` (K, 3), shape (M, K)."""
    return np.arccos(np.clip(np.atleast_2d(a) @ np.atleast_2d(b).T, -1.0, 1.0))


def slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit vectors ``a`` → ``b`` (3,) at fractions ``t`` (M,), shape (M, 3).

    For (nearly) opposite vectors the great circle is taken through an
    arbitrary perpendicular.
    """
    a = np.asarray(a, dtype=float) / np.linalg.norm(a)
    b = np.asarray(b, dtype=float) / np.linalg.norm(b)
    t = np.atleast_1d(np.asarray(t, dtype=float))
    om = float(np.arccos(np.clip(a @ b, -1.0, 1.0)))
    if om < 1e-9:
        return np.repeat(a[None], len(t), 0)
    if np.pi - om < 1e-6:
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        perp /= np.linalg.norm(perp)
        return np.cos(np.pi * t)[:, None] * a + np.sin(np.pi * t)[:, None] * perp
    s = np.sin(om)
    return (np.sin((1 - t) * om) / s)[:, None] * a + (np.sin(t * om) / s)[:, None] * b


def baseline_directions(c_start: np.ndarray, c_goal: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """Baseline view directions ``c̄_i``: slerp from start to goal at path fractions (N+1,) → (N+1, 3)."""
    return slerp(c_start, c_goal, fractions)


@dataclass(frozen=True)
class OrientationChoice:
    """Result of the dynamic programme.

    Attributes
    ----------
    indices : ndarray of int, shape (N + 1,)
        Chosen candidate index per waypoint.
    cost : float
        Total ``C``.
    local_cost, goal_cost : float
        The two sums of ``C`` (smoothness, baseline consistency).
    """

    indices: np.ndarray
    cost: float
    local_cost: float
    goal_cost: float

    def to_json(self) -> dict:
        return {"indices": [int(i) for i in self.indices], "cost": self.cost,
                "local_cost": self.local_cost, "goal_cost": self.goal_cost}


def sequence_cost(candidates: list[np.ndarray], baseline: np.ndarray, indices, w_loc: float = 1.0,
                  w_goal: float = 1.0) -> tuple[float, float]:
    """The two terms of ``C`` for a given index sequence: (local, goal)."""
    c = np.stack([np.asarray(candidates[i])[k] for i, k in enumerate(indices)])
    loc = float(np.sum(np.arccos(np.clip(np.einsum("ij,ij->i", c[:-1], c[1:]), -1, 1)) ** 2))
    goal = float(np.sum(np.arccos(np.clip(np.einsum("ij,ij->i", c, baseline), -1, 1)) ** 2))
    return w_loc * loc, w_goal * goal


def select_orientations(candidates: list[np.ndarray], baseline: np.ndarray, w_loc: float = 1.0,
                        w_goal: float = 1.0, forbidden: dict | None = None,
                        excluded: dict | None = None, extra_unary: list | None = None) -> OrientationChoice:
    """Exact minimizer of ``C`` over one candidate index per waypoint.

    Parameters
    ----------
    candidates : list of ndarray, each shape (K_i, 3)
        Unit viewing directions per waypoint; fix an end pose by giving a
        single candidate there.
    baseline : ndarray, shape (N + 1, 3)
        Unit baseline directions ``c̄_i``.
    w_loc, w_goal : float
        Weights of the smoothness and baseline terms.
    forbidden : dict of int -> iterable of (int, int), optional
        Transitions ``(k_{i−1}, k_i)`` into waypoint ``i`` that are not allowed
        (e.g. the shaft would sweep through tissue between the two poses).
    excluded : dict of int -> iterable of int, optional
        Candidates ``k_i`` at waypoint ``i`` that may not be chosen at all (e.g. the arm
        cannot hold that pose).
    extra_unary : list of ndarray, each shape (K_i,), optional
        A further cost per candidate added to ``C`` (e.g. the mucosa it presses).

    Raises
    ------
    EndoNavError
        When a waypoint has no candidate, or forbidden transitions leave no sequence.
    """
    n = len(candidates)
    if n == 0:
        raise EndoNavError("no waypoints to choose orientations for")
    if len(baseline) != n:
        raise EndoNavError(f"baseline has {len(baseline)} directions for {n} waypoints")
    for i, c in enumerate(candidates):
        if len(c) == 0:
            raise EndoNavError(f"waypoint {i} has no feasible scope orientation through the nostril")
    unary = [w_goal * angle_between(baseline[i], candidates[i])[0] ** 2 for i in range(n)]
    if extra_unary is not None:
        unary = [u + np.asarray(e, dtype=float) for u, e in zip(unary, extra_unary)]
    for i, ks in (excluded or {}).items():
        unary[i][list(ks)] = np.inf
    if not np.isfinite(unary[0]).any():
        raise NoOrientationSequence(0)
    cost = unary[0].copy()
    back: list[np.ndarray] = []
    for i in range(1, n):
        pair = w_loc * angle_between(candidates[i - 1], candidates[i]) ** 2  # (K_{i-1}, K_i)
        if forbidden and forbidden.get(i):
            ab = np.array(list(forbidden[i]), dtype=np.intp).reshape(-1, 2)
            pair[ab[:, 0], ab[:, 1]] = np.inf
        total = cost[:, None] + pair
        arg = np.argmin(total, axis=0)
        back.append(arg)
        cost = total[arg, np.arange(total.shape[1])] + unary[i]
        if not np.isfinite(cost).any():
            raise NoOrientationSequence(i)
    k = int(np.argmin(cost))
    best = float(cost[k])
    idx = [k]
    for arg in reversed(back):
        idx.append(int(arg[idx[-1]]))
    indices = np.array(idx[::-1], dtype=int)
    loc, goal = sequence_cost(candidates, baseline, indices, w_loc, w_goal)
    return OrientationChoice(indices, best, loc, goal)
