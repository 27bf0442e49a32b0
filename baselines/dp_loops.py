"""DP's inner loops, compiled (numba): the cost-to-go between nodes, the backward pass's
least cost over the actions, and the forward pass.

The cost-to-go of a step is known at its nodes: SOCs ``xs`` (ascending) with costs ``js``
(inf where no action sequence from there meets the final band). Between the nodes it is
linear, exactly as ``np.interp`` computes it (the same branches, so the same bits: a NaN
from ``inf - inf`` is retried from the other node, as numpy does); up to ``accept`` outside
them it is the end node's value; further out, or where the value is NaN, it is inf.

:func:`step_minimum` is the backward pass's inner loop: for each SOC, the least step cost
plus cost-to-go over the actions, in one pass over the plant's answers (numpy takes several
passes and a copy of the columns); :func:`backward_step` runs it for every target of a step
and lays out their nodes, in one call. :func:`forward_pass` simulates the policy on the single
env's one-vehicle step (``kernel.step_candidates``, ``step_one`` / ``step_split_one``).
Their gain is measured by ``benchmarks/bench_dp.py --targets`` (docs/dp.md "Several final
SOCs at once").
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hev_gym.plant.jit import JIT_OPTIONS
from hev_gym.plant.kernel import (
    C_NK,
    MODE_EMA_GEN,
    P_C,
    P_WORK,
    R_BATTERY_CHEMICAL_J,
    R_FUEL_G,
    R_MISSED,
    R_SOC_NEXT,
    R_UNMET_W,
    W_M,
    step_candidates,
    step_one,
    step_split_one,
)

_JIT = JIT_OPTIONS


@njit(inline="always", **_JIT)
def _step_cost(fuel_g, chemical_j, unmet_w, k_battery, k_unmet):
    """A step's cost [g]: its fuel, + the battery's chemical energy given up times
    ``k_battery`` (g/J), + the power not delivered times ``k_unmet`` (g/W); a term of zero
    weight is left out (so an infinite value there adds nothing). ``_Solver.cost`` is the
    same rule for numpy arrays (the backward pass's)."""
    c = fuel_g
    if k_battery != 0.0:
        c = c + chemical_j * k_battery
    if k_unmet != 0.0:
        c = c + unmet_w * k_unmet
    return c


def step_minimum(soc_next: np.ndarray, cost: np.ndarray, cols: np.ndarray, xs: np.ndarray,
                 js: np.ndarray, accept: float) -> np.ndarray:
    """For each column ``c`` of ``cols``: the least ``cost[a, c] + J(soc_next[a, c])`` over
    the actions ``a`` (rows), J the cost-to-go of the nodes ``(xs, js)``; NaN where a sum is
    NaN, as ``np.min`` answers. ``soc_next``, ``cost``: (actions, SOCs) float64 arrays."""
    out = np.full(cols.shape[0], np.inf)
    if xs.size:
        _step_minimum(soc_next, cost, cols, xs, js, accept, np.empty(xs.size - 1), out)
    return out


def values(x: np.ndarray, xs: np.ndarray, js: np.ndarray, accept: float) -> np.ndarray:
    """The cost-to-go at each SOC of the 1-D array ``x``."""
    x = np.require(x, np.float64)
    return step_minimum(x[np.newaxis], np.zeros((1, x.size)), np.arange(x.size), xs, js,
                        accept)


@njit(**_JIT)
def _step_minimum(soc_next, cost, cols, xs, js, accept, slopes, out):
    n = xs.shape[0]
    for j in range(n - 1):  # (as np.interp computes them)
        slopes[j] = (js[j + 1] - js[j]) / (xs[j + 1] - xs[j])
    first, last = xs[0], xs[n - 1]
    for a in range(soc_next.shape[0]):
        j = 0  # the segment of the last SOC: along a row, SOCs mostly ascend
        for i in range(cols.shape[0]):
            c = cols[i]
            x = soc_next[a, c]
            if x > first and x < last:
                if xs[j + 1] <= x:
                    j += 1
                if xs[j + 1] <= x or xs[j] > x:
                    j = _segment(xs, x, j)
                if xs[j] == x:
                    v = js[j]
                else:
                    v = slopes[j] * (x - xs[j]) + js[j]
                    if v != v:
                        v = slopes[j] * (x - xs[j + 1]) + js[j + 1]
                        if v != v and js[j] == js[j + 1]:
                            v = js[j]
            elif first - accept <= x <= first:
                v = js[0]
            elif last <= x <= last + accept:
                v = js[n - 1]
            elif n == 1 and x != x:
                v = js[0]  # (np.interp with one node answers its value, even for NaN)
            else:
                continue  # outside the nodes, or NaN: inf
            if v != v:
                continue
            q = cost[a, c] + v
            o = out[i]
            out[i] = q if (q < o or q != q) else o  # (a select, not a branch; NaN stays)


@njit(**_JIT)
def _segment(xs, x, j):
    """The last node at or below x (xs[0] < x < xs[-1]): a few steps from ``j``, else by
    bisection."""
    for _ in range(8):
        if xs[j] > x:
            j -= 1
        elif xs[j + 1] <= x:
            j += 1
        else:
            return j
    return np.searchsorted(xs, x, side="right") - 1


#: how a step's nodes begin and end (:func:`backward_step`'s ``edges``): at no extra node
#: (the first or last grid point is the edge), at an evaluated SOC (the first or last of the
#: step's points), or on a boundary line (its SOC and exact cost-to-go given)
NO_NODE, EVAL_NODE, LINE_NODE = 0, 1, 2


@njit(**_JIT)
def backward_step(t, soc_next, cost, socs, edges, edge_values, own_x, own_start, grid,
                  node_x, node_j, node_start, accept, cols, values, slopes):
    """Step ``t`` of the backward pass of several targets of one problem: for each target
    ``s``, the least cost over the actions (:func:`step_minimum`) at its own points (those
    of ``own_x`` from ``own_start[s, t]`` to ``own_start[s, t + 1]``, each one of the plant's
    SOCs ``socs``, the columns of ``soc_next`` and ``cost``) against its nodes of step t + 1,
    and from them its nodes of step t.

    A target's nodes of step t (``node_x`` / ``node_j`` from ``node_start[s, t]``) are its
    lower edge, the grid points ``grid[first:first + count]``, then its upper edge, where
    ``edges[s, t] = (lower, upper, first, count)``: an edge is NO_NODE (none), EVAL_NODE (the
    first or last point and its cost) or LINE_NODE (``edge_values[s, t]``: lower SOC, lower
    cost, upper SOC, upper cost). ``cols``, ``values``, ``slopes``: scratch of at least the
    most points and nodes."""
    for s in range(edges.shape[0]):
        a0 = own_start[s, t]
        n = own_start[s, t + 1] - a0
        out = values[:n]
        if n:
            c = 0  # (both ascend, and each own point is one of socs)
            for i in range(n):
                x = own_x[a0 + i]
                while socs[c] < x:
                    c += 1
                cols[i] = c
            out[:] = np.inf
            b0, b1 = node_start[s, t + 1], node_start[s, t + 2]
            if b1 > b0:
                _step_minimum(soc_next, cost, cols[:n], node_x[b0:b1], node_j[b0:b1], accept,
                              slopes, out)
        lower, upper, first, count = edges[s, t, 0], edges[s, t, 1], edges[s, t, 2], \
            edges[s, t, 3]
        p = node_start[s, t]
        k = 0  # (the first grid node's point: after an evaluated lower edge)
        if lower != NO_NODE:
            node_x[p] = edge_values[s, t, 0]
            if lower == LINE_NODE:
                node_j[p] = edge_values[s, t, 1]
            else:
                node_j[p] = out[0]
                k = 1
            p += 1
        for i in range(count):
            node_x[p + i] = grid[first + i]
            node_j[p + i] = out[k + i]
        p += count
        if upper != NO_NODE:
            node_x[p] = edge_values[s, t, 2]
            node_j[p] = edge_values[s, t, 3] if upper == LINE_NODE else out[n - 1]


@njit(**_JIT)
def grid_costs(node_j, node_start, edges, J):
    """Into the cost-to-go table ``J`` (steps, grid points): each step's cost at its grid
    nodes (:func:`backward_step`'s layout, one target's)."""
    for t in range(edges.shape[0]):
        p = node_start[t] + (0 if edges[t, 0] == NO_NODE else 1)
        first = edges[t, 2]
        for i in range(edges[t, 3]):
            J[t, first + i] = node_j[p + i]


@njit(**_JIT)
def forward_pass(kin, par, rows, kind, level_a, level_b, level_start, level_count, mode, soc0,
                 node_x, node_j, node_start, k_battery, k_unmet, accept, dt_s, scratch, cols,
                 chosen, soc, fuel_g, chemical_j, step_cost, unmet_j, missed, machine_w):
    """From ``soc0``, at each step ``t`` (table row ``rows[t]``): every candidate action of
    the step's kind ``kind[t]`` (``level_a`` / ``level_b`` from ``level_start[kind]``,
    ``level_count[kind]`` of them; (EMA, GEN) for ``mode`` MODE_EMA_GEN, else the
    power-split fraction and 0), and the first of least step cost (:func:`_step_cost`)
    plus cost-to-go (the nodes of step t + 1: ``node_x`` / ``node_j`` from
    ``node_start[t + 1]`` to ``node_start[t + 2]``) taken, as ``np.argmin`` picks it. Writes
    the outputs, (T,) and ``soc`` (T + 1,); ``scratch`` (9, at least the most candidates and
    nodes), ``cols`` its column numbers. Returns -1, or the step where no candidate had a
    finite cost (``soc[t]`` its SOC)."""
    nxt, fuel, unmet, chem = scratch[0], scratch[1], scratch[2], scratch[3]
    terminal, cost, q, slopes = scratch[4], scratch[5], scratch[6], scratch[7]
    here = scratch[8, :1]  # (the SOC, as step_candidates takes it)
    nk = int(par[P_C, C_NK])
    s = soc0
    soc[0] = s
    for t in range(rows.shape[0]):
        k = kind[t]
        a0, n = level_start[k], level_count[k]
        r = rows[t]
        here[0] = s
        step_candidates(kin, par, rows[t:t + 1], here, level_a[a0:a0 + n],
                        level_b[a0:a0 + n], mode, nxt, fuel, unmet, chem, terminal)
        for i in range(n):
            cost[i] = _step_cost(fuel[i], chem[i], unmet[i], k_battery, k_unmet)
        q[:n] = np.inf
        lo, hi = node_start[t + 1], node_start[t + 2]
        if hi > lo:
            _step_minimum(nxt[:n].reshape((1, n)), cost[:n].reshape((1, n)), cols[:n],
                          node_x[lo:hi], node_j[lo:hi], accept, slopes, q)
        j = 0
        if q[0] == q[0]:  # (np.argmin: the first least, or the first NaN)
            for i in range(1, n):
                if q[i] != q[i] or q[i] < q[j]:
                    j = i
                    if q[i] != q[i]:
                        break
        if not np.isfinite(q[j]):
            return t
        if mode == MODE_EMA_GEN:  # the chosen step again: its machine powers
            res = step_one(kin, par, r, s, level_a[a0 + j], level_b[a0 + j])
        else:
            res = step_split_one(kin, par, r, s, level_a[a0 + j], 0.0)
        total = 0.0
        for m in range(nk):
            total += par[P_WORK + W_M, m]
        chosen[t] = j
        s = res[R_SOC_NEXT]
        soc[t + 1] = s
        fuel_g[t] = res[R_FUEL_G]
        chemical_j[t] = res[R_BATTERY_CHEMICAL_J]
        step_cost[t] = cost[j]
        unmet_j[t] = res[R_UNMET_W] * dt_s
        missed[t] = res[R_MISSED]
        machine_w[t] = total
    return -1
