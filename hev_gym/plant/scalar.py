"""One vehicle at a time (the single env): the compiled plant step behind Python numbers.

numpy's per-call overhead makes one batched step of one vehicle cost ~0.3 ms; the compiled
kernel (:mod:`hev_gym.plant.kernel`) computes the same step on the precomputed kinematics of a
:class:`~hev_gym.plant.stepper.CycleStepper` in well under a microsecond.
``tests/test_plant_scalar.py`` proves the two equal on random trajectories for every
configuration. Engine models the kernel has no fuel model for step through the batched plant
(correct, but at numpy's speed).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from hev_gym.plant import kernel
from hev_gym.plant.stepper import CycleStepper


class ScalarStep(NamedTuple):
    """One step of one vehicle (Python numbers; the subset of StepResult the env needs)."""

    soc_next: float
    fuel_g: float
    phase: int
    mode: int
    engine_on: bool
    wheel_power_w: float
    unmet_w: float
    missed: bool
    battery_power_w: float  #: terminal, + discharge
    battery_chemical_j: float  #: stored energy given up (+ discharge)
    regenerated_j: float
    friction_brake_j: float
    gear: int  #: 0-based gear index (0 at standstill)
    engine_power_w: float  #: crank power (negative when motored unfuelled)
    machine_power_w: tuple[float, ...]  #: shaft power per machine slot, + motoring


_new_step = tuple.__new__


class ScalarStepper:
    """One vehicle on the cycles of ``stepper`` (a :class:`CycleStepper`; one vehicle, or any
    batch size when its engine is one the kernel models).

    ``step(cycle_index, t, soc, ema, gen)`` takes and returns Python numbers.
    """

    def __init__(self, stepper: CycleStepper) -> None:
        self.stepper = stepper
        self.dt_s = stepper.dt_s
        self._offset = stepper._offset.tolist()
        self.compiled = kernel.supports(stepper.plant.engine)
        if self.compiled:
            a = kernel.pack(stepper)
            self._kin, self._par = a.kin, a.par
            self._row_of_sample = a.row_of_sample.tolist()
            self._machine_w = kernel.work_row(a.par)  # written by every step
            self._step_one = kernel.step_one
        elif stepper.num_vehicles != 1:
            raise ValueError(
                "ScalarStepper needs a one-vehicle stepper for an engine model the compiled "
                f"kernel does not know ({type(stepper.plant.engine).__name__})"
            )

    def step(self, cycle_index: int, t: int, soc: float, ema: float, gen: float) -> ScalarStep:
        """Advance the vehicle from sample ``t`` of cycle ``cycle_index`` by one step."""
        if not self.compiled:
            return self._batched("step", cycle_index, t, soc, ema, gen)
        res = self._step_one(
            self._kin, self._par, self._row_of_sample[self._offset[cycle_index] + t],
            soc, ema, gen,
        )
        return _new_step(ScalarStep, (*res, tuple(self._machine_w.tolist())))

    def power_limits(self, cycle_index: int, t: int, soc: float) -> tuple[float, float]:
        """``Plant.power_limits`` of the step: the (low, high) machine power command [W]."""
        if not self.compiled:
            low, high = self.stepper.power_limits(*self._vehicle(cycle_index, t, soc))
            return float(low[0]), float(high[0])
        return kernel.power_limits_one(
            self._kin, self._par, self._row_of_sample[self._offset[cycle_index] + t], soc
        )

    def step_split(self, cycle_index: int, t: int, soc: float, fraction: float) -> ScalarStep:
        """:meth:`step_power` with the command ``fraction`` (0-1) of the way from the low to
        the high end of :meth:`power_limits` (``split_command_w``)."""
        return self.step_power(cycle_index, t, soc, fraction, relative=True)

    def step_power(
        self, cycle_index: int, t: int, soc: float, machine_power_w: float,
        relative: bool = False,
    ) -> ScalarStep:
        """``Plant.apply_power`` for one vehicle: the machines' total shaft power commanded
        [W] (+ motoring), limited to :meth:`power_limits` (``relative``: the argument is the
        fraction of :meth:`step_split`)."""
        if not self.compiled:
            return self._batched("step_split" if relative else "step_power",
                                 cycle_index, t, soc, machine_power_w)
        res = kernel.step_power_one(
            self._kin, self._par, self._row_of_sample[self._offset[cycle_index] + t], soc,
            machine_power_w, relative,
        )
        return _new_step(ScalarStep, (*res, tuple(self._machine_w.tolist())))

    # --- engines the kernel does not model: the batched plant, one vehicle ------------------
    @staticmethod
    def _vehicle(cycle_index: int, t: int, soc: float) -> tuple[np.ndarray, ...]:
        return np.array([cycle_index]), np.array([t]), np.array([soc])

    def _batched(self, method: str, cycle_index: int, t: int, soc: float, *action) -> ScalarStep:
        r = getattr(self.stepper, method)(
            *self._vehicle(cycle_index, t, soc), *(np.array([a]) for a in action)
        )
        a = r.audit
        return ScalarStep(
            float(r.soc_next[0]), float(r.fuel_g[0]), int(r.phase[0]), int(r.mode[0]),
            bool(r.engine_on[0]), float(r.wheel_power_w[0]), float(r.unmet_w[0]),
            bool(r.missed[0]), float(r.battery_power_w[0]), float(a.battery_chemical_j[0]),
            float(a.regenerated_j[0]), float(a.friction_brake_j[0]), int(r.gear[0]),
            float(r.engine_speed_radps[0] * r.engine_torque_nm[0]),
            tuple(r.machine_power_w[:, 0].tolist()),
        )
