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


def _layout(edge, first, count, evaluated, line):
    """One target's nodes of a step as the backward pass lays them out: (SOCs, costs) from
    its evaluated points' costs ``evaluated`` (the first and last may be edges)."""
    xs, js = [], []
    k = 0
    if edge[0] == dp_loops.EVAL_NODE:
        xs.append(line[0])
        js.append(evaluated[0])
        k = 1
    elif edge[0] == dp_loops.LINE_NODE:
        xs.append(line[0])
        js.append(line[1])
    xs += list(GRID[first:first + count])
    js += list(evaluated[k:k + count])
    if edge[1] == dp_loops.EVAL_NODE:
        xs.append(line[2])
        js.append(evaluated[-1])
    elif edge[1] == dp_loops.LINE_NODE:
        xs.append(line[2])
        js.append(line[3])
    return np.array(xs), np.array(js)


GRID = np.linspace(0.6, 1.0, 41)


@pytest.mark.parametrize("seed", range(6))
def test_backward_step_is_step_minimum_and_the_node_layout(seed):
    """backward_step for several targets of a step: each target's nodes are step_minimum at
    its own points (columns of the union) against its next nodes, laid out with its edges
    (none, evaluated or on a line; a target with no points keeps only its line nodes)."""
    rng = np.random.default_rng(seed)
    S, actions = 4, int(rng.integers(1, 12))
    T, t = 2, 0
    edges = np.zeros((S, T, 4), dtype=np.int64)
    edge_values = np.zeros((S, T, 4))
    own, expected_next = [], []
    node_n = np.zeros((S, T + 1), dtype=np.int64)
    for s in range(S):
        kinds = rng.integers(0, 3, 2) if s < S - 1 else np.array([dp_loops.LINE_NODE,
                                                                   dp_loops.NO_NODE])
        first = int(rng.integers(4, 12))
        count = int(rng.integers(1, 20)) if s < S - 1 else 0
        lower_x = GRID[first] - 0.004 if kinds[0] == dp_loops.EVAL_NODE else GRID[first] - 0.003
        upper_x = GRID[first + count - 1] + 0.004
        edges[s, t] = (kinds[0], kinds[1], first, count)
        edge_values[s, t] = (lower_x, rng.uniform(0, 9), upper_x, rng.uniform(0, 9))
        pts = list(GRID[first:first + count])
        if kinds[0] == dp_loops.EVAL_NODE:
            pts.insert(0, lower_x)
        if kinds[1] == dp_loops.EVAL_NODE:
            pts.append(upper_x)
        own.append(np.array(pts) if s < S - 1 else np.empty(0))
        node_n[s, t] = (kinds[0] != 0) + count + (kinds[1] != 0)
        expected_next.append(_nodes(rng, int(rng.integers(2, 30)), inf_share=0.1))
        node_n[s, t + 1] = expected_next[-1][0].size
    # the plant's SOCs: the union of the targets' points and some others
    union = np.unique(np.concatenate([GRID[3:35], rng.uniform(0.62, 0.98, 6), *own]))
    soc_next = np.sort(union[None, :] + rng.normal(0.0, 0.004, (actions, 1)), axis=1)
    cost = rng.uniform(0.0, 2.0, (actions, union.size))
    own_start = np.zeros((S, T + 1), dtype=np.int64)
    flat = np.concatenate(([0], np.cumsum([[p.size, 0] for p in own])))
    own_start[:, :] = flat[np.arange(S)[:, None] * 2 + np.arange(T + 1)]
    node_flat = np.concatenate(([0], np.cumsum(node_n.ravel())))
    node_start = node_flat[np.arange(S)[:, None] * (T + 1) + np.arange(T + 2)]
    node_x, node_j = np.full(node_flat[-1], np.nan), np.full(node_flat[-1], np.nan)
    for s, (xs, js) in enumerate(expected_next):
        node_x[node_start[s, 1]:node_start[s, 2]] = xs
        node_j[node_start[s, 1]:node_start[s, 2]] = js
    most = max(p.size for p in own)
    dp_loops.backward_step(t, soc_next, cost, union, edges, edge_values,
                           np.concatenate(own), own_start, GRID, node_x, node_j, node_start,
                           ACCEPT, np.empty(most, dtype=np.int64), np.empty(most),
                           np.empty(node_n.max()))
    for s in range(S):
        cols = np.searchsorted(union, own[s])
        evaluated = dp_loops.step_minimum(soc_next, cost, cols, *expected_next[s], ACCEPT)
        xs, js = _layout(edges[s, t, :2], edges[s, t, 2], edges[s, t, 3], evaluated,
                         edge_values[s, t])
        a, b = node_start[s, t], node_start[s, t + 1]
        assert node_x[a:b].tobytes() == xs.tobytes()
        assert node_j[a:b].tobytes() == js.tobytes()
        J = np.full((T, GRID.size), np.nan)
        dp_loops.grid_costs(node_j[node_start[s, 0]:], node_start[s] - node_start[s, 0],
                            edges[s], J)
        first, count = edges[s, t, 2], edges[s, t, 3]
        k = int(edges[s, t, 0] != dp_loops.NO_NODE)
        assert J[t, first:first + count].tobytes() == js[k:k + count].tobytes()
        assert np.isnan(np.delete(J[t], np.arange(first, first + count))).all()
