"""One vehicle at a time (the single env): the compiled plant step behind Python numbers.

The compiled kernel (:mod:`hev_gym.plant.kernel`) computes a step on the precomputed
kinematics of a :class:`~hev_gym.plant.stepper.CycleStepper` in well under a microsecond;
this wrapper calls its one-vehicle entry points, which run the same step functions as the
batch and full steps (``tests/test_plant_scalar.py`` compares the entry points).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

from hev_gym.plant import kernel
from hev_gym.plant.stepper import CycleStepper


class PlantStep(NamedTuple):
    """One step of one vehicle as the compiled one-vehicle step returns it
    (``kernel.step_one`` and its power-command twins: :attr:`ScalarStepper.step_fn` and the
    others); Python numbers."""

    soc_next: float
    fuel_g: float
    phase: int  #: PHASE_NAMES code
    mode: int  #: thesis mode code (MODE_LETTERS)
    engine_on: bool
    wheel_power_w: float
    unmet_w: float  #: traction power not delivered [W]
    missed: bool  #: the step missed the trace
    battery_power_w: float  #: terminal, + discharge
    battery_chemical_j: float  #: stored energy given up (+ discharge)
    regenerated_j: float
    friction_brake_j: float
    gear: int  #: 0-based gear index (0 at standstill)
    engine_power_w: float  #: crank power (negative when motored unfuelled)


#: :class:`PlantStep` and the shaft power of each machine slot [W], + motoring (the subset of
#: StepResult the env needs; :meth:`ScalarStepper.step` and the others)
ScalarStep = NamedTuple("ScalarStep", [*PlantStep.__annotations__.items(),
                                       ("machine_power_w", tuple[float, ...])])


_new_step = tuple.__new__


class ScalarStepper:
    """One vehicle on the cycles of ``stepper`` (a :class:`CycleStepper` of any batch size).

    ``step(cycle_index, t, soc, ema, gen)`` takes and returns Python numbers. A caller on a hot
    path can skip the wrapper: ``step_fn(kin, par, row(cycle_index, t), soc, ema, gen)`` (and
    ``split_fn`` with the power-split fraction for EMA) return the fields of
    :class:`ScalarStep` but the last, which :attr:`machine_w` holds after the call;
    ``share_fn`` / ``ecms_fn`` the same with the engine-share action / the equivalence factor
    (:mod:`hev_gym.plant.commands`).
    """

    def __init__(self, stepper: CycleStepper) -> None:
        self.stepper = stepper
        self.dt_s = stepper.dt_s
        self.offset = stepper._offset.tolist()
        self.row_of_sample = stepper._row_of_sample.tolist()
        a = stepper.kernel  # (its scratch rows are shared: steps are not concurrent)
        self.kin, self.par = a.kin, a.par
        #: the machine shaft powers of the last step [W] (a view the kernel writes)
        self.machine_w = kernel.work_row(a.par)
        # (step_fn, split_fn, share_fn and ecms_fn compile on first use: below)

    # The compiled entry points, each compiled (or loaded from numba's cache) when first read:
    # a caller that steps one way does not wait for the others to compile.
    def _entry_point(self, dispatcher):
        c = self.par[kernel.P_C]
        soc = 0.5 * (c[kernel.C_SOC_MIN] + c[kernel.C_SOC_MAX])
        return kernel.entry_point(dispatcher, self.kin, self.par, 0, soc, 0.0, 0.0)

    @functools.cached_property
    def step_fn(self):
        return self._entry_point(kernel.step_one)

    @functools.cached_property
    def split_fn(self):
        return self._entry_point(kernel.step_split_one)

    @functools.cached_property
    def share_fn(self):
        return self._entry_point(kernel.step_share_one)

    @functools.cached_property
    def ecms_fn(self):
        return self._entry_point(kernel.step_ecms_one)

    def _with_machines(self, res: tuple) -> ScalarStep:
        """The compiled step's result ``res`` (the fields of :class:`PlantStep`) with the
        machine powers it left in :attr:`machine_w`."""
        return _new_step(ScalarStep, (*res, tuple(self.machine_w.tolist())))

    def row(self, cycle_index: int, t: int) -> int:
        """The table row of the step from sample ``t`` of cycle ``cycle_index``."""
        return self.row_of_sample[self.offset[cycle_index] + t]

    def step(self, cycle_index: int, t: int, soc: float, ema: float, gen: float) -> ScalarStep:
        """Advance the vehicle from sample ``t`` of cycle ``cycle_index`` by one step."""
        res = self.step_fn(self.kin, self.par, self.row(cycle_index, t), soc, ema, gen)
        return self._with_machines(res)

    def power_limits(self, cycle_index: int, t: int, soc: float) -> tuple[float, float]:
        """``Plant.power_limits`` of the step: the (low, high) machine power command [W]."""
        return kernel.power_limits_one(self.kin, self.par, self.row(cycle_index, t), soc)

    def step_split(self, cycle_index: int, t: int, soc: float, fraction: float) -> ScalarStep:
        """:meth:`step_power` with the command ``fraction`` (0-1) of the way from the low to
        the high end of :meth:`power_limits` (``low + fraction * (high - low)``)."""
        res = self.split_fn(self.kin, self.par, self.row(cycle_index, t), soc, fraction, 0.0)
        return self._with_machines(res)

    def step_power(
        self, cycle_index: int, t: int, soc: float, machine_power_w: float
    ) -> ScalarStep:
        """``Plant.apply_power`` for one vehicle: the machines' total shaft power commanded
        [W] (+ motoring), limited to :meth:`power_limits`."""
        res = kernel.step_power_one(self.kin, self.par, self.row(cycle_index, t), soc,
                                    machine_power_w, False)
        return self._with_machines(res)

    def ecms_command_w(self, cycle_index: int, t: int, soc: float, s: float) -> float:
        """The machine power command [W] the equivalence factor ``s`` chooses at this step
        (the equivalence-factor action's ECMS)."""
        return kernel.ecms_command_one(self.kin, self.par, self.row(cycle_index, t), soc, s)
