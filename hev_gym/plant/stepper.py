"""Stepping vehicles along their own cycles, one plant step at a time (the env's engine).

A :class:`CycleStepper` holds one powertrain (shared by all its vehicles) and a list of cycles;
each call advances N vehicles, vehicle ``i`` from sample ``t[i]`` to ``t[i] + 1`` of cycle
``cycle_index[i]``, with its own SOC and (EMA, GEN). The environments (single and vector) call
only this, so the way a step is computed can be made faster without touching them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hev_gym.cycles import Cycle
from hev_gym.errors import ParameterError
from hev_gym.plant.core import Plant, PlantParams, StepResult
from hev_gym.plant.engine import EngineModel
from hev_gym.plant.powertrain import PowertrainSpec, batch_powertrains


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

    def step(
        self,
        cycle_index: np.ndarray,
        t: np.ndarray,
        soc: np.ndarray,
        ema: np.ndarray,
        gen: np.ndarray,
    ) -> StepResult:
        """Advance every vehicle by one step of its cycle.

        :param cycle_index: (N,) int, index into ``cycles``.
        :param t: (N,) int, the sample the step starts from (0 <= t < n_steps[cycle]).
        :param soc: (N,) SOC at the start of the step (inside the battery window).
        :param ema, gen: (N,) actions in [0, 1] (the caller validates them).
        """
        k = self._offset[cycle_index] + t
        v0 = self._speed[k]
        v1 = self._speed[k + 1]
        grade = 0.5 * (self._grade[k] + self._grade[k + 1])
        return self.plant.step(soc, v0, v1, ema, gen, grade, self.dt_s)

    def speed_mps(self, cycle_index: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Speed at sample ``t`` of each vehicle's cycle [m/s]."""
        return self._speed[self._offset[cycle_index] + t]
