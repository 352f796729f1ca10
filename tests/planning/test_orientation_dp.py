import itertools
import math

import numpy as np
from hypothesis import given, settings, strategies as st

from endonav.planning.orientation_dp import baseline_directions, select_orientations, slerp


def _angle(a, b):  # independent of the module: atan2 form
    return math.atan2(np.linalg.norm(np.cross(a, b)), float(np.dot(a, b)))


def _brute(cands, base, w_loc, w_goal):
    best = (math.inf, None)
    for idx in itertools.product(*[range(len(c)) for c in cands]):
        c = [cands[i][k] for i, k in enumerate(idx)]
        cost = sum(w_loc * _angle(c[i - 1], c[i]) ** 2 for i in range(1, len(c)))
        cost += sum(w_goal * _angle(c[i], base[i]) ** 2 for i in range(len(c)))
        best = min(best, (cost, idx), key=lambda x: x[0])
    return best


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 5), st.integers(1, 4),
       st.floats(0.0, 3.0), st.floats(0.0, 3.0))
def test_dp_equals_brute_force(seed, n, kmax, w_loc, w_goal):
    rng = np.random.default_rng(seed)
    cands = []
    for _ in range(n):
        v = rng.normal(size=(int(rng.integers(1, kmax + 1)), 3))
        cands.append(v / np.linalg.norm(v, axis=1, keepdims=True))
    base = rng.normal(size=(n, 3))
    base /= np.linalg.norm(base, axis=1, keepdims=True)
    got = select_orientations(cands, base, w_loc, w_goal)
    cost, _ = _brute(cands, base, w_loc, w_goal)
    assert abs(got.cost - cost) <= 1e-6 * max(1.0, cost)
    # The reported indices achieve the reported cost.
    assert abs(got.local_cost + got.goal_cost - cost) <= 1e-6 * max(1.0, cost)


def test_single_candidates_fix_the_ends():
    rng = np.random.default_rng(3)
    start, goal = np.array([[0.0, -1.0, 0.0]]), np.array([[0.0, -0.8, 0.6]]) / 1.0
    goal /= np.linalg.norm(goal)
    mid = [rng.normal(size=(6, 3)) for _ in range(4)]
    mid = [m / np.linalg.norm(m, axis=1, keepdims=True) for m in mid]
    cands = [start] + mid + [goal]
    base = baseline_directions(start[0], goal[0], np.linspace(0, 1, len(cands)))
    got = select_orientations(cands, base)
    assert got.indices[0] == 0 and got.indices[-1] == 0


def test_slerp_is_unit_and_uniform():
    a, b = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    v = slerp(a, b, np.linspace(0, 1, 5))
    assert np.allclose(np.linalg.norm(v, axis=1), 1)
    ang = [_angle(v[i], v[i + 1]) for i in range(4)]
    assert np.allclose(ang, np.pi / 8)
    assert np.allclose(v[0], a) and np.allclose(v[-1], b)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 5), st.integers(1, 4), st.floats(0.0, 2.0))
def test_dp_with_per_candidate_costs_and_exclusions_equals_brute_force(seed, n, kmax, w_extra):
    """The contact cost (a per-candidate unary term) and the arm's exclusions keep the DP exact."""
    rng = np.random.default_rng(seed)
    cands = [v / np.linalg.norm(v, axis=1, keepdims=True)
             for v in (rng.normal(size=(int(rng.integers(1, kmax + 1)), 3)) for _ in range(n))]
    base = rng.normal(size=(n, 3))
    base /= np.linalg.norm(base, axis=1, keepdims=True)
    extra = [w_extra * rng.random(len(c)) for c in cands]
    excluded = {i: {len(c) - 1} for i, c in enumerate(cands) if len(c) > 1 and rng.random() < 0.5}
    got = select_orientations(cands, base, 1.0, 0.5, extra_unary=extra, excluded=excluded)
    best = math.inf
    for idx in itertools.product(*[range(len(c)) for c in cands]):
        if any(k in excluded.get(i, ()) for i, k in enumerate(idx)):
            continue
        c = [cands[i][k] for i, k in enumerate(idx)]
        cost = sum(_angle(c[i - 1], c[i]) ** 2 for i in range(1, n)) + sum(0.5 * _angle(c[i], base[i]) ** 2
                                                                             for i in range(n))
        best = min(best, cost + sum(extra[i][k] for i, k in enumerate(idx)))
    assert abs(got.cost - best) <= 1e-6 * max(1.0, best)
    assert not any(int(k) in excluded.get(i, ()) for i, k in enumerate(got.indices))


def test_of_two_equally_aligned_shafts_the_one_that_does_not_press_is_chosen():
    z = np.array([0.0, -1.0, 0.0])
    cands = [z[None], np.stack([z, z]), z[None]]  # the middle waypoint: the same direction twice
    got = select_orientations(cands, np.stack([z, z, z]), extra_unary=[np.zeros(1), np.array([0.05, 0.0]),
                                                                        np.zeros(1)])
    assert got.indices.tolist() == [0, 1, 0] and abs(got.cost) < 1e-12
