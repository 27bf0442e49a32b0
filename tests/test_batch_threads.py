"""The batch step on numba's threads (hev_gym.plant.kernel.run_batch): the same floats as the
serial step whichever way a step runs, and the choice of way follows the measured times."""

from __future__ import annotations

import itertools

import numba
import numpy as np
import pytest

from hev_gym.cycles import load_cycle
from hev_gym.plant import kernel
from hev_gym.plant.stepper import CycleStepper

CYCLES = [load_cycle(c) for c in ("THESIS-URBAN", "US06", "WLTC-3B")]


def _inputs(stepper, n, seed):
    rng = np.random.default_rng(seed)
    ci = rng.integers(len(CYCLES), size=n)
    t = np.array([rng.integers(stepper.n_steps[c]) for c in ci])
    return ci, t, rng.uniform(0.6, 1.0, n), rng.uniform(size=n), rng.uniform(size=n)


@pytest.mark.parametrize("command", [None, kernel.COMMAND_FRACTION, kernel.COMMAND_ENGINE_SHARE,
                                     kernel.COMMAND_EQUIVALENCE])
def test_threads_give_the_serial_floats(monkeypatch, command):
    """Every thread count, both ways of run_batch, (EMA, GEN) and each power command: the
    results of the serial loop, bit for bit."""
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread here")
    n = kernel.PARALLEL_MIN_VEHICLES + 37
    stepper = CycleStepper("P-2", 16.0, CYCLES, num_vehicles=n)
    ci, t, soc, ema, gen = _inputs(stepper, n, 3)
    args = (ci, t, soc, ema, gen) if command is None else (ci, t, soc, ema, None, command)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        serial = stepper.step_lean(*args)
        for threads in range(2, numba.config.NUMBA_NUM_THREADS + 1):
            numba.set_num_threads(threads)
            for way in (True, False):
                monkeypatch.setattr(kernel._ThreadChoice, "use_threads",
                                    lambda self, vehicles, way=way: way)
                got = stepper.step_lean(*args)
                for a, b in zip(serial, got, strict=True):
                    np.testing.assert_array_equal(a, b)
    finally:
        numba.set_num_threads(before)


class _Clock:
    """A perf_counter that the test advances."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def _run(choice, clock, cost, steps, pause_at=None):
    """``steps`` steps, each taking ``cost[way]`` seconds (one of them also a long pause of the
    caller); the way each ran."""
    out = []
    for k in range(steps):
        way = choice.use_threads(10)
        out.append(way)
        clock.now += cost[way] + (1000.0 if k == pause_at else 0.0)
    return out


def _gaps(ways, faster):
    """The steps between the probes (the steps that ran the slower way), from the first."""
    probes = [k for k, way in enumerate(ways) if way != faster]
    return [b - a for a, b in itertools.pairwise(probes)], probes


@pytest.mark.parametrize("threads_faster", [False, True])
def test_the_faster_way_is_chosen_and_the_other_probed(monkeypatch, threads_faster):
    """After both ways are timed, every step runs the faster way but the probes of the other
    way: the first PROBE_EVERY steps after the choice, then ever further apart (twice the last
    gap, at most PROBE_EVERY_MAX) while the choice stays; when the times swap, so does the
    choice, and the probes are PROBE_EVERY apart again."""
    clock = _Clock()
    monkeypatch.setattr(kernel.time, "perf_counter", clock)
    choice = kernel._ThreadChoice(np.zeros((2, 1, 1)))
    every, most = kernel._ThreadChoice.PROBE_EVERY, kernel._ThreadChoice.PROBE_EVERY_MAX
    cost = {True: 1.0, False: 2.0} if threads_faster else {True: 3.0, False: 2.0}
    ways = _run(choice, clock, cost, 6 + 5000)
    assert sorted(ways[:6]) == [False] * 3 + [True] * 3  # both timed first
    gaps, probes = _gaps(ways[6:], threads_faster)
    assert probes[0] == every
    want = [min(every * 2 ** (k + 1), most) for k in range(len(gaps))]
    assert gaps == want and most in gaps
    swapped = {True: cost[False], False: cost[True]}
    later = _run(choice, clock, swapped, 6000)
    # the next probe finds the other way faster: two more, PROBE_EVERY apart, swap the choice
    flip = next(k for k in range(len(later)) if later[k : k + 10] == [not threads_faster] * 10)
    assert flip <= most + 3 * every
    gaps, probes = _gaps(later[flip:], not threads_faster)
    assert probes[0] <= every + 1 and gaps[:3] == [2 * every, 4 * every, 8 * every]


def test_a_pause_of_the_caller_does_not_flip_the_choice(monkeypatch):
    """One long gap between two steps (the caller doing something else) is one sample of
    several: the choice stays."""
    clock = _Clock()
    monkeypatch.setattr(kernel.time, "perf_counter", clock)
    choice = kernel._ThreadChoice(np.zeros((2, 1, 1)))
    ways = _run(choice, clock, {True: 1.0, False: 2.0}, 300, pause_at=100)
    _, probes = _gaps(ways[6:], True)
    assert probes == [kernel._ThreadChoice.PROBE_EVERY, 3 * kernel._ThreadChoice.PROBE_EVERY]
