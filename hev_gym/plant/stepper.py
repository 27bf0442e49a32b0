"""Stepping vehicles along their own cycles, one plant step at a time (the env's engine).

A :class:`CycleStepper` holds one powertrain (shared by all its vehicles) and a list of cycles;
each call advances N vehicles, vehicle ``i`` from sample ``t[i]`` to ``t[i] + 1`` of cycle
``cycle_index[i]``, with its own SOC and (EMA, GEN). The environments (single and vector) call
only this, so the way a step is computed can be made faster without touching them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from hev_gym.cycles import Cycle
from hev_gym.errors import ParameterError
from hev_gym.plant import kernel
from hev_gym.plant.core import (
    Kinematics,
    Plant,
    PlantParams,
    StepResult,
    kernel_array,
    step_result,
)
from hev_gym.plant.engine import EngineModel
from hev_gym.plant.powertrain import PowertrainSpec, batch_powertrains


class LeanStep(NamedTuple):
    """What the vector env reads of a step, per vehicle (:meth:`CycleStepper.step_lean`)."""

    soc_next: np.ndarray
    fuel_g: np.ndarray
    phase: np.ndarray  #: int codes, PHASE_NAMES
    mode: np.ndarray  #: int codes into MODE_LETTERS
    gear: np.ndarray  #: 0-based gear index
    missed: np.ndarray  #: bool
    battery_chemical_j: np.ndarray  #: stored energy given up (+ discharge)
    unmet_demand_j: np.ndarray


class CycleStepper:
    """N vehicles of one powertrain on a set of cycles.

    :param config: powertrain name, TOML path or spec.
    :param em_kw: machine rating [kW].
    :param cycles: the cycles vehicles may drive (all with the same time step).
    :param num_vehicles: N, the batch size of :meth:`step`.
    :param params: plant parameters (default :class:`PlantParams`).
    :param engine: engine model (default: the calibrated diesel).
    """

    def __init__(
        self,
        config: str | PowertrainSpec,
        em_kw: float,
        cycles: Sequence[Cycle],
        num_vehicles: int = 1,
        params: PlantParams | None = None,
        engine: EngineModel | None = None,
    ) -> None:
        if num_vehicles < 1:
            raise ParameterError(f"num_vehicles must be >= 1, got {num_vehicles}")
        cycles = list(cycles)
        if not cycles:
            raise ParameterError("CycleStepper needs at least one cycle")
        dts = {float(c.time_s[1] - c.time_s[0]) for c in cycles}
        if len(dts) != 1:
            raise ParameterError(f"all cycles need the same time step, got {sorted(dts)}")
        self.dt_s = dts.pop()
        self.cycles = cycles
        self.num_vehicles = num_vehicles
        self.plant = Plant(batch_powertrains([config] * num_vehicles, em_kw), params, engine)
        self.params = self.plant.params
        #: steps in each cycle (samples - 1)
        self.n_steps = np.array([len(c.speed_mps) - 1 for c in cycles], dtype=np.int64)
        # all cycles end to end, so one fancy index finds every vehicle's samples
        self._offset = np.concatenate(([0], np.cumsum([len(c.speed_mps) for c in cycles])[:-1]))
        self._speed = np.concatenate([c.speed_mps for c in cycles])
        self._grade = np.concatenate([c.grade_rad for c in cycles])
        # The trace fixes everything but the action's effect: compute every step's
        # kinematics once, for all cycles at once, and gather them per step.
        k0 = np.concatenate(
            [o + np.arange(n) for o, n in zip(self._offset, self.n_steps, strict=True)]
        )
        table_plant = Plant(batch_powertrains([config] * len(k0), em_kw), params, engine)
        kin = table_plant.kinematics(
            self._speed[k0],
            self._speed[k0 + 1],
            0.5 * (self._grade[k0] + self._grade[k0 + 1]),
            self.dt_s,
        )
        # row of each (cycle, t) in the table: the k0-th sample starts the row-th step
        self._row_of_sample = np.full(len(self._speed), -1, dtype=np.int64)
        self._row_of_sample[k0] = np.arange(len(k0))
        # fields of one kind stacked in one array, so a step gathers a few blocks, not 26
        self._blocks: dict[tuple, list[int]] = {}
        for i, f in enumerate(kin):
            self._blocks.setdefault((f.dtype.str, f.ndim), []).append(i)
        self._tables = {key: np.stack([kin[i] for i in idx]) for key, idx in self._blocks.items()}
        #: the compiled step's arrays
        self.kernel = kernel.pack(self)
        # (the full steps' own copy of the parameters: their scratch rows)
        self._pars = self.kernel.par[None].copy()
        self._group = np.zeros(num_vehicles, dtype=np.int64)

    def step(
        self,
        cycle_index: np.ndarray,
        t: np.ndarray,
        soc: np.ndarray,
        ema: np.ndarray,
        gen: np.ndarray,
        full: bool = True,
    ) -> StepResult:
        """Advance every vehicle by one step of its cycle.

        :param cycle_index: (N,) int, index into ``cycles``.
        :param t: (N,) int, the sample the step starts from (0 <= t < n_steps[cycle]).
        :param soc: (N,) SOC at the start of the step (inside the battery window).
        :param ema, gen: (N,) actions in [0, 1] (the caller validates them).
        :param full: False leaves out the outputs the environments do not use
            (see :meth:`Plant.apply`).
        """
        return self._full(cycle_index, t, soc, ema, gen, full, kernel.MODE_EMA_GEN)

    def _full(self, cycle_index, t, soc, a, b, full, mode) -> StepResult:
        """Full steps of the compiled plant on the stepper's table (``mode``: the kernel's
        MODE_EMA_GEN or a COMMAND_*)."""
        rows, soc, a, b = self._batch(cycle_index, t, soc, a, b)
        out, machines = kernel.step_rows(self.kernel.kin, self._pars, self._groups(rows.size),
                                         rows, soc, a, b, mode)
        return step_result(out, machines, full, power_command=mode != kernel.MODE_EMA_GEN)

    def step_lean(
        self,
        cycle_index: np.ndarray,
        t: np.ndarray,
        soc: np.ndarray,
        action: np.ndarray,
        gen: np.ndarray | None = None,
        command: int = kernel.COMMAND_FRACTION,
    ) -> LeanStep:
        """:meth:`step` (``gen`` given) or a power-command step (``gen`` None: ``action`` is
        the command of mode ``command``, a ``kernel.COMMAND_*``: by default the power-split
        fraction of :meth:`step_split`) with only the results the vector env reads, in fresh
        arrays (:mod:`hev_gym.plant.kernel`). Arguments as for :meth:`step` (int64 /
        float64)."""
        n = soc.shape[0]
        out = LeanStep(
            np.empty(n), np.empty(n), np.empty(n, np.int64), np.empty(n, np.int64),
            np.empty(n, np.int64), np.empty(n, bool), np.empty(n), np.empty(n),
        )
        kernel.run_batch(self.kernel, self._offset, cycle_index, t, soc, action,
                         action if gen is None else gen,
                         kernel.MODE_EMA_GEN if gen is not None else command, out)
        return out

    def power_limits(
        self, cycle_index: np.ndarray, t: np.ndarray, soc: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``Plant.power_limits`` of each vehicle's step: the (low, high) machine power
        command [W] (arguments as for :meth:`step`)."""
        rows, soc = self._batch(cycle_index, t, soc)
        return kernel.power_limits_rows(self.kernel.kin, self._pars, self._groups(rows.size),
                                        rows, soc)

    def _batch(self, cycle_index, t, *values) -> tuple[np.ndarray, ...]:
        """The table rows of the steps and ``values`` as the kernel takes them (one per
        step, contiguous int64 / float64)."""
        rows = np.atleast_1d(self._row_of_sample[self._offset[cycle_index] + t])
        rows = np.require(rows, np.int64, ["C", "W"])
        return (rows, *(kernel_array(v, rows.shape) for v in values))

    def _groups(self, n: int) -> np.ndarray:
        """Every vehicle's configuration group (one: the stepper's)."""
        if self._group.size != n:
            self._group = np.zeros(n, dtype=np.int64)
        return self._group

    def step_power(
        self,
        cycle_index: np.ndarray,
        t: np.ndarray,
        soc: np.ndarray,
        machine_power_w: np.ndarray,
        full: bool = True,
    ) -> StepResult:
        """Advance every vehicle by one step with the machines' total shaft power commanded
        (``Plant.apply_power``; + motoring [W]), limited to :meth:`power_limits`."""
        return self._full(cycle_index, t, soc, machine_power_w, 0.0, full,
                          kernel.COMMAND_POWER_W)

    def step_split(
        self,
        cycle_index: np.ndarray,
        t: np.ndarray,
        soc: np.ndarray,
        fraction: np.ndarray,
        full: bool = True,
    ) -> StepResult:
        """:meth:`step_power` with the command ``fraction`` (0-1) of the way from the low to
        the high end of :meth:`power_limits` (``Plant.apply_split``; the env's
        ``action_type="power_split"``)."""
        return self._full(cycle_index, t, soc, fraction, 0.0, full, kernel.COMMAND_FRACTION)

    def kinematics_rows(self, rows: np.ndarray | slice) -> Kinematics:
        """The precomputed kinematics of table rows ``rows`` (an index array or a slice)."""
        fields: list[np.ndarray] = [None] * len(Kinematics._fields)  # type: ignore[list-item]
        for key, idx in self._blocks.items():
            table = self._tables[key]
            block = table[..., rows] if isinstance(rows, slice) else table.take(rows, axis=-1)
            for j, i in enumerate(idx):
                fields[i] = block[j]
        return Kinematics(*fields)

    def kinematics_of(self, cycle_index: int) -> Kinematics:
        """The precomputed kinematics of every step of one cycle (arrays of n_steps)."""
        start = self._row_of_sample[self._offset[cycle_index]]
        return self.kinematics_rows(np.arange(start, start + self.n_steps[cycle_index]))

    def speed_mps(self, cycle_index: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Speed at sample ``t`` of each vehicle's cycle [m/s]."""
        return self._speed[self._offset[cycle_index] + t]
