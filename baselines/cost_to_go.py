"""The DP's cost-to-go between its nodes, compiled (numba).

The cost-to-go of a step is known at its nodes: SOCs ``xs`` (ascending) with costs ``js``
(inf where no action sequence from there meets the final band). Between the nodes it is
linear, exactly as ``np.interp`` computes it (the same branches, so the same bits: a NaN
from ``inf - inf`` is retried from the other node, as numpy does); up to ``accept`` outside
them it is the end node's value; further out, or where the value is NaN, it is inf.

:func:`step_minimum` is the backward pass's inner loop: for each SOC, the least step cost
plus cost-to-go over the actions, in one pass over the plant's answers (numpy takes several
passes and a copy of the columns). Its gain is measured by ``benchmarks/bench_dp.py
--targets`` (docs/dp.md "Several final SOCs at once").
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hev_gym.plant.jit import JIT_OPTIONS

_JIT = JIT_OPTIONS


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
    lo, hi = 0, xs.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if x < xs[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo - 1
