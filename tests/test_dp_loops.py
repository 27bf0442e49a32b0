"""DP's compiled cost-to-go (hev_gym.baselines.dp_loops) against numpy's answer: np.interp
between the nodes, inf beyond ``accept`` outside them or where NaN, the least over the
actions by ``np.min``: bit for bit, infeasible (inf) nodes, NaN and edge cases included."""

from __future__ import annotations

import numpy as np
import pytest

from hev_gym.baselines import dp_loops

ACCEPT = 1e-11


def _numpy_values(x, xs, js):
    if xs.size == 0:
        return np.full(x.shape, np.inf)
    v = np.interp(x, xs, js)
    v[(x < xs[0] - ACCEPT) | (x > xs[-1] + ACCEPT) | np.isnan(v)] = np.inf
    return v


def _numpy_minimum(soc_next, cost, cols, xs, js):
    nxt, c = soc_next[:, cols], cost[:, cols]
    return (c + _numpy_values(nxt.ravel(), xs, js).reshape(nxt.shape)).min(axis=0)


def _nodes(rng, n, inf_share=0.2):
    xs = np.sort(rng.uniform(0.3, 0.9, n))
    js = rng.uniform(0.0, 50.0, n)
    js[rng.random(n) < inf_share] = np.inf
    return xs, js


def _soc_next(rng, xs, actions, points):
    """Next SOCs as DP's plant gives them (rows ascending, a little noise), with points on
    the nodes, at the accept margins, just beyond them, outside, and NaN."""
    lo, hi = (xs[0], xs[-1]) if xs.size else (0.3, 0.9)
    base = np.linspace(lo - 0.02, hi + 0.02, points)
    x = base[None, :] + rng.normal(0.0, 0.003, (actions, 1)) + rng.normal(0.0, 1e-4,
                                                                         (actions, points))
    flat = x.ravel()
    picks = rng.choice(flat.size, size=min(flat.size, 12 + xs.size), replace=False)
    specials = [lo, hi, lo - ACCEPT, hi + ACCEPT, lo - 2 * ACCEPT, hi + 2 * ACCEPT, np.nan,
                lo - 0.5, hi + 0.5, np.nextafter(lo, 0.0), np.nextafter(hi, 1.0), 0.6]
    values = [*specials, *xs][: picks.size]
    flat[picks[: len(values)]] = values
    return x


@pytest.mark.parametrize("n_nodes", [0, 1, 2, 3, 5, 40, 401])
@pytest.mark.parametrize("seed", range(4))
def test_step_minimum_is_numpy_bit_for_bit(n_nodes, seed):
    rng = np.random.default_rng(1000 * n_nodes + seed)
    xs, js = _nodes(rng, n_nodes)
    actions, points = int(rng.integers(1, 42)), int(rng.integers(1, 300))
    soc_next = _soc_next(rng, xs, actions, points)
    cost = rng.uniform(0.0, 2.0, (actions, points))
    cost[rng.random(cost.shape) < 0.05] = np.inf
    cols = np.sort(rng.choice(points, size=int(rng.integers(1, points + 1)), replace=False))
    want = _numpy_minimum(soc_next, cost, cols, xs, js)
    got = dp_loops.step_minimum(soc_next, cost, cols, xs, js, ACCEPT)
    assert got.tobytes() == want.tobytes()
    if n_nodes >= 2:  # (the data reach both kinds of answer)
        every = _numpy_values(soc_next.ravel(), xs, js)
        assert np.isinf(every).any() and np.isfinite(every).any()
    x = soc_next[0]
    assert dp_loops.values(x, xs, js, ACCEPT).tobytes() == _numpy_values(x, xs, js).tobytes()


def test_a_nan_cost_propagates_as_np_min_does():
    xs, js = np.array([0.4, 0.6, 0.8]), np.array([1.0, 2.0, 3.0])
    soc_next = np.array([[0.5, 0.7], [0.45, 0.65]])
    cost = np.array([[np.nan, 0.0], [0.0, 0.0]])
    cols = np.arange(2)
    got = dp_loops.step_minimum(soc_next, cost, cols, xs, js, ACCEPT)
    assert np.isnan(got[0]) and got[1] == _numpy_minimum(soc_next, cost, cols, xs, js)[1]


def test_inf_next_to_a_finite_node_is_retried_from_the_other_side():
    """inf - inf is NaN on one side of a segment: numpy takes the other node's side."""
    xs, js = np.array([0.4, 0.5, 0.6]), np.array([np.inf, 5.0, np.inf])
    x = np.array([0.45, 0.5, 0.55, 0.4, 0.6])
    assert dp_loops.values(x, xs, js, ACCEPT).tobytes() == _numpy_values(x, xs, js).tobytes()


def test_far_jumps_along_a_row_are_answered_exactly():
    """SOCs out of order (the forward pass's candidates) take the bisection."""
    rng = np.random.default_rng(7)
    xs, js = _nodes(rng, 401, inf_share=0.0)
    x = rng.permutation(np.linspace(0.2, 1.0, 999))
    assert dp_loops.values(x, xs, js, ACCEPT).tobytes() == _numpy_values(x, xs, js).tobytes()
