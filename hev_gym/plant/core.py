"""The quasi-static, backward-facing plant step (thesis §6.3; docs/model.md).

One call advances N independent vehicles by one step of ``dt_s``: the cycle gives each
vehicle's speed at the start and end of the step, the road load gives the power demanded at
the wheels, the (EMA, GEN) action splits it between engine, machines and brakes, the engine
model gives fuel, and the battery integrates SOC. Every argument is an array of shape (N,)
(scalars broadcast); the same code steps one vehicle or a million.

Power flow (all powers in W, positive in the direction of the arrows)::

    engine + crank/engine-geared machines          (crank node)
        --clutch (slips below idle speed)-->       gearbox input node + gearbox_input machines
        --gearbox (eta_gb)-->                      gearbox output node + gearbox_output machines
        --final drive (eta_fd)-->                  front wheels
    rear_axle machines --reduction (eta_rd)-->     rear wheels

Each link passes ``x * eta`` downstream when ``x > 0`` and asks ``x / eta`` of its downstream
side when power flows back (``x < 0``); the difference is that link's loss.

Phases (the thesis' gating; docs/model.md, "Phases and the (EMA, GEN) action"), from the
trace alone:

* **standstill** – mean speed zero. Hybrids stop the engine unless a machine on the engine
  side can charge at idle and GEN > 0; the conventional van idles.
* **braking** – wheel power < 0. The brake force is split front/rear by the ideal
  distribution (eq. 4.14); each wheel-side machine recovers only its own axle's share, up to
  its envelope and what the battery can take; friction brakes take the rest. The engine is
  declutched and stops (hybrids) or idles (the conventional van, and hybrids with
  ``engine_idles_when_braking=True``, as in the thesis' Table 6.1).
* **accelerating** – wheel power >= 0 and acceleration above ``cruise_accel_threshold_mps2``:
  the assisting machines supply EMA x the wheel power (split in proportion to what each can
  give at its current speed), the engine the rest.
* **cruising** – any other driving step: the engine drives, and every machine that can
  generate draws GEN x its rated power (within its envelope) to charge the battery.

When the engine cannot deliver what is asked, the machines top up as far as they and the
battery can (in any phase); what remains is *unmet* demand: the step reports it
(``unmet_w``, ``missed``) and the energy audit carries it. Nothing is clamped silently.
SOC stays inside ``[soc_min, soc_max]`` by construction: machine power is limited to what
the battery can give or take within the window in this step.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from hev_gym.errors import ParameterError
from hev_gym.params import (
    check_bool,
    check_non_negative,
    check_plausible,
    from_mapping,
    read_toml,
)
from hev_gym.plant import battery as batt
from hev_gym.plant.battery import BatteryParams
from hev_gym.plant.engine import EngineModel, default_engine
from hev_gym.plant.fuel import FuelParams
from hev_gym.plant.gearbox import GearboxParams
from hev_gym.plant.machine import electrical_power_w, max_power_w
from hev_gym.plant.powertrain import POS_CODE, BatchedPowertrain
from hev_gym.plant.vehicle import VehicleParams, ideal_front_brake_share, road_load

if sys.version_info >= (3, 11):
    pass
else:  # pragma: no cover
    pass

# phase codes
STANDSTILL, BRAKING, ACCELERATING, CRUISING = 0, 1, 2, 3
PHASE_NAMES = ("standstill", "braking", "accelerating", "cruising")
#: thesis mode letters (Fig. 6.16): O engine off, I engine idle, M motor only, E engine only,
#: A dual powered, R regenerative braking, G charging (while driving, or at idle)
MODE_LETTERS = "OIMEARG"
MODE_O, MODE_I, MODE_M, MODE_E, MODE_A, MODE_R, MODE_G = range(7)

_CRANK = POS_CODE["crank"]
_ENGINE_GEARED = POS_CODE["engine_geared"]
_GB_IN = POS_CODE["gearbox_input"]
_GB_OUT = POS_CODE["gearbox_output"]
_REAR = POS_CODE["rear_axle"]
_TINY_W = 1e-9  # powers below this are "nothing" (avoids 0/0 in shares)
#: what EMA is a fraction of while accelerating (ControlParams.ema_reference, docs/model.md
#: "What EMA is a fraction of")
EMA_REFERENCES = ("wheel", "crank", "envelope", "wheel-engine-on", "rated-both")
#: the generalised model's electric-machine slots, EM1 and EM2 (eq. 6.16 / 6.30: T_m1, T_m2),
#: each of the configuration's rating (Table 6.5): what "rated-both" counts
EM_SLOTS = 2


@dataclass(frozen=True)
class ControlParams:
    """How the (EMA, GEN) action is interpreted (the thesis' gating, docs/model.md)."""

    cruise_accel_threshold_mps2: float = 0.1  #: accelerations up to this count as cruising
    #: hybrids stop the engine while braking, as at standstill (the thesis' simplified-model
    #: results imply it: P-2 at 16 kW, EMA 100 %, urban, 3.13 L/100 km is about the cruising
    #: fuel alone); True keeps it idling, as in the elaborate model's Table 6.1
    engine_idles_when_braking: bool = False
    charge_at_idle: bool = True  #: engine-side machines charge at standstill when GEN > 0
    standstill_speed_mps: float = 1e-6  #: mean step speeds below this are standstill
    #: what EMA is a fraction of while accelerating (docs/model.md, "What EMA is a fraction
    #: of"): "wheel" the power demanded at the wheels (default); "crank" the engine-side
    #: demand (through the driveline and a slipping clutch); "envelope" the assisting
    #: machines' envelope power; "rated-both" the rated power of the generalised model's two
    #: machine slots (2 x the configuration's rating); these three at most the wheel demand;
    #: "wheel-engine-on" as "wheel" with the engine kept fuelled while the machines drive
    ema_reference: str = "wheel"

    def __post_init__(self) -> None:
        if self.ema_reference not in EMA_REFERENCES:
            raise ParameterError(
                f"control.ema_reference must be one of {', '.join(EMA_REFERENCES)}, "
                f"got {self.ema_reference!r}"
            )
        check_non_negative(
            "control",
            cruise_accel_threshold_mps2=self.cruise_accel_threshold_mps2,
            standstill_speed_mps=self.standstill_speed_mps,
        )
        check_bool(
            "control",
            engine_idles_when_braking=self.engine_idles_when_braking,
            charge_at_idle=self.charge_at_idle,
        )
        check_plausible("control", self)


@dataclass(frozen=True)
class PlantParams:
    """Every parameter of the plant but the powertrain layout (which is per vehicle)."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    gearbox: GearboxParams = field(default_factory=GearboxParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    fuel: FuelParams = field(default_factory=FuelParams)
    control: ControlParams = field(default_factory=ControlParams)
    engine_inertia_kgm2: float = 0.20  #: crankshaft + flywheel (our estimate)

    def __post_init__(self) -> None:
        check_non_negative("plant", engine_inertia_kgm2=self.engine_inertia_kgm2)
        check_plausible("plant", self)


_PARAM_SECTIONS = {
    "vehicle": VehicleParams,
    "gearbox": GearboxParams,
    "battery": BatteryParams,
    "fuel": FuelParams,
    "control": ControlParams,
}


def params_from_mapping(data: Mapping[str, Any], where: str = "parameters") -> PlantParams:
    """:class:`PlantParams` from a table like ``{"vehicle": {"cg_height_m": 0.7}, ...}``;
    sections and keys not given keep their defaults, unknown ones are errors."""
    if not isinstance(data, Mapping):
        raise ParameterError(f"{where}: expected a table of sections")
    data = dict(data)
    kwargs: dict[str, Any] = {}
    if "engine_inertia_kgm2" in data:
        kwargs["engine_inertia_kgm2"] = data.pop("engine_inertia_kgm2")
    unknown = sorted(set(data) - set(_PARAM_SECTIONS))
    if unknown:
        raise ParameterError(
            f"{where}: unknown section(s) {', '.join(unknown)}; valid: "
            f"{', '.join([*_PARAM_SECTIONS, 'engine_inertia_kgm2'])}"
        )
    for section, cls in _PARAM_SECTIONS.items():
        if section in data:
            values = dict(data[section]) if isinstance(data[section], Mapping) else data[section]
            if isinstance(values, dict):
                values = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
            try:
                kwargs[section] = from_mapping(cls, values, f"{where} [{section}]")
            except TypeError as exc:
                raise ParameterError(f"{where} [{section}]: {exc}") from None
    return PlantParams(**kwargs)


def load_params(path: str | Path) -> PlantParams:
    """Read plant parameter overrides from a TOML file (sections: :func:`params_from_mapping`)."""
    data = read_toml(path, "parameter file", ParameterError)
    return params_from_mapping(data, where=str(path))


class EnergyAudit(NamedTuple):
    """Where the energy of a step went [J]; arrays of shape (N,).

    Sources: ``fuel_chemical_j`` + ``battery_chemical_j`` (stored energy given up, negative
    when charging). Sinks: the road-load work (``road_*``, the sum is the work demanded at the
    wheels, negative while braking), minus ``unmet_demand_j``, plus ``friction_brake_j`` and
    every loss. :meth:`residual_j` is sources minus sinks; it is zero up to rounding.
    """

    fuel_chemical_j: np.ndarray
    engine_output_j: np.ndarray  #: crankshaft work of the engine (>= 0)
    engine_loss_j: np.ndarray
    machine_mech_j: np.ndarray  #: shaft work of all machines (+ motoring)
    machine_elec_j: np.ndarray  #: DC-link energy of all machines (+ drawn)
    machine_loss_j: np.ndarray
    converter_loss_j: np.ndarray
    battery_terminal_j: np.ndarray  #: (+ discharge)
    battery_chemical_j: np.ndarray  #: (+ discharge) = -dSOC * Q0 for the ideal battery
    battery_loss_j: np.ndarray
    regenerated_j: np.ndarray  #: braking work taken at the wheels by the machines (>= 0)
    engine_braking_j: np.ndarray  #: braking work taken at the wheels by the motored engine
    friction_brake_j: np.ndarray  #: (>= 0)
    clutch_slip_loss_j: np.ndarray
    driveline_loss_j: np.ndarray  #: gearbox, final drive and rear reduction
    road_inertia_j: np.ndarray  #: change of kinetic energy incl. rotating parts
    road_aero_j: np.ndarray
    road_rolling_j: np.ndarray
    road_grade_j: np.ndarray
    unmet_demand_j: np.ndarray  #: traction work the powertrain could not deliver (>= 0)

    @property
    def road_load_j(self) -> np.ndarray:
        return self.road_inertia_j + self.road_aero_j + self.road_rolling_j + self.road_grade_j

    @property
    def losses_j(self) -> np.ndarray:
        return (
            self.engine_loss_j
            + self.machine_loss_j
            + self.converter_loss_j
            + self.battery_loss_j
            + self.clutch_slip_loss_j
            + self.driveline_loss_j
        )

    def residual_j(self) -> np.ndarray:
        sources = self.fuel_chemical_j + self.battery_chemical_j
        sinks = self.road_load_j - self.unmet_demand_j + self.friction_brake_j + self.losses_j
        return sources - sinks

    def scale(self) -> np.ndarray:
        """A magnitude to judge the residual against: the sum of all term magnitudes."""
        return sum(np.abs(np.asarray(v)) for v in self)  # type: ignore[return-value]


class Kinematics(NamedTuple):
    """What a step's trace implies before any action: phases, gear, shaft speeds, limits.

    Arrays of shape (N,) (machine quantities (K, N)). :meth:`Plant.kinematics` computes it,
    :meth:`Plant.apply` finishes the step; ``Plant.step`` is the two in a row.
    """

    speed_mps: np.ndarray  #: mean speed of the step (0 at standstill)
    accel_mps2: np.ndarray
    moving: np.ndarray
    standstill: np.ndarray
    braking: np.ndarray
    traction: np.ndarray
    accelerating: np.ndarray
    cruising: np.ndarray
    gear: np.ndarray
    gb_in_radps: np.ndarray  #: gearbox input shaft speed
    es_speed_radps: np.ndarray  #: engine-side shaft speed when coupled (>= idle)
    slip: np.ndarray  #: clutch output / input speed (0 at standstill, < 1 when slipping)
    wheel_w: np.ndarray  #: power demanded at the wheels (+ traction, - braking)
    road_inertia_w: np.ndarray
    road_aero_w: np.ndarray
    road_rolling_w: np.ndarray
    road_grade_w: np.ndarray
    drag_w: np.ndarray  #: power to motor the unfuelled engine at es_speed
    engine_max_w: np.ndarray  #: full-load power at es_speed
    m_speed_radps: np.ndarray  #: (K, N)
    m_pmax_w: np.ndarray  #: (K, N) envelope power at the machine's speed
    eta_path: np.ndarray  #: (K, N) efficiency from the machine shaft to the wheels
    assist_cap_ws_w: np.ndarray  #: (K, N) wheel-side assist capability while accelerating
    assist_cap_es_w: np.ndarray  #: (K, N) engine-side assist capability while accelerating
    regen_mech_w: np.ndarray  #: (K, N) regenerative shaft power if the battery takes it
    es_engaged: np.ndarray  #: engine-side machines brake through the closed clutch


class StepResult(NamedTuple):
    """Everything one plant step decided, per vehicle (arrays of shape (N,) unless noted)."""

    soc_next: np.ndarray
    fuel_g: np.ndarray
    phase: np.ndarray  #: int codes, PHASE_NAMES
    mode: np.ndarray  #: int codes into MODE_LETTERS
    gear: np.ndarray  #: 0-based gear index
    engine_on: np.ndarray  #: bool, fuelled (running or idling)
    engine_speed_radps: np.ndarray
    engine_torque_nm: np.ndarray
    machine_speed_radps: np.ndarray  #: (K, N)
    machine_torque_nm: np.ndarray  #: (K, N), + motoring
    machine_power_w: np.ndarray  #: (K, N) shaft power, + motoring
    battery_power_w: np.ndarray  #: terminal power, + discharge
    wheel_power_w: np.ndarray  #: demanded at the wheels (road load x speed)
    unmet_w: np.ndarray  #: traction power not delivered (>= 0)
    missed: np.ndarray  #: bool: the powertrain could not follow the trace this step
    gen_curtailed_w: np.ndarray  #: generation asked but not given (engine limit or full battery)
    audit: EnergyAudit
    #: the machine power command of :meth:`Plant.apply_power` minus the one applied [W],
    #: nonzero where it lay outside :meth:`Plant.power_limits` (> 0: a motoring command
    #: cut, < 0: a generating one); zeros for :meth:`Plant.apply` (no such command), None
    #: with ``full=False`` from it
    command_limited_w: np.ndarray | None = None


def _through(power_w: np.ndarray, efficiency: float) -> np.ndarray:
    """Downstream-side power of a lossy link carrying ``power_w`` from its upstream side."""
    return np.where(power_w > 0.0, power_w * efficiency, power_w / efficiency)


def _back(power_w: np.ndarray, efficiency: float) -> np.ndarray:
    """Upstream-side power that gives ``power_w`` on the downstream side (inverse of _through)."""
    return np.where(power_w > 0.0, power_w / efficiency, power_w * efficiency)


def _vec(x, shape: tuple[int]) -> np.ndarray:
    """``x`` as a float array of ``shape`` (no copy when it already is one)."""
    if isinstance(x, np.ndarray) and x.shape == shape and x.dtype == np.float64:
        return x
    return np.broadcast_to(np.asarray(x, dtype=float), shape)


def _inverse2(y, c1, s1, c2, s2) -> np.ndarray:
    """Inverse at ``y >= 0`` of the increasing two-piece linear map with slope ``s1`` on
    [0, c1] and ``s2`` on [c1, c1 + c2], capped at c1 + c2 (arrays (N,))."""
    y1 = s1 * c1
    first = _safe_div(y, s1)
    second = c1 + _safe_div(y - y1, s2)
    return np.minimum(np.where(y <= y1, first, second), c1 + c2)


def split_command_w(low_w, high_w, fraction):
    """The machine power command ``fraction`` (0-1) of the way from ``low_w`` to ``high_w``
    (:meth:`Plant.power_limits`), one formula for every caller so that they agree to the
    last bit: the env's ``action_type="power_split"`` and DP."""
    return low_w + fraction * (high_w - low_w)


def _safe_div(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    out = np.zeros(np.broadcast(num, den).shape)
    np.divide(num, den, out=out, where=np.abs(den) > _TINY_W)
    return out


#: what the plant reads of an engine model (hev_gym.plant.engine.EngineModel)
_ENGINE_API = ("idle_speed_radps", "max_speed_radps", "idle_fuel_gps", "rated_power_w",
               "max_torque_nm", "drag_torque_nm", "fuel_rate_gps")


class Plant:
    """The plant for a fixed batch of powertrains (N vehicles).

    :param powertrains: the batch, from :func:`hev_gym.plant.powertrain.batch_powertrains`.
    :param params: everything else; defaults are the thesis' van (docs/model.md).
    :param engine: the engine model shared by the batch (default: our calibrated 1.8 L diesel).

    The object holds parameters and derived constants only; :meth:`step` is a pure function
    of its arguments.
    """

    def __init__(
        self,
        powertrains: BatchedPowertrain,
        params: PlantParams | None = None,
        engine: EngineModel | None = None,
    ) -> None:
        if not isinstance(powertrains, BatchedPowertrain):
            raise ParameterError(f"Plant: powertrains must be a batch_powertrains(...) result, "
                                 f"got {type(powertrains).__name__}")
        if params is not None and not isinstance(params, PlantParams):
            raise ParameterError(f"params must be a PlantParams (load_params(path) reads a "
                                 f"TOML file), got {type(params).__name__}")
        if engine is not None and not all(hasattr(engine, a) for a in _ENGINE_API):
            raise ParameterError(f"engine must be an engine model (WillansEngine, "
                                 f"MapEngine.from_csv(...)), got {type(engine).__name__}")
        self.powertrains = powertrains
        self.params = params if params is not None else PlantParams()
        self.engine = engine if engine is not None else default_engine()
        p = self.params
        pt = powertrains
        self.size = pt.size
        self.mass_kg = p.vehicle.base_mass_kg + pt.extra_mass_kg
        pos = pt.position
        self._es = pt.present & pt.engine_side  # (K, N) engine-side machines
        self._gbin = pt.present & (pos == _GB_IN)
        self._gbout = pt.present & (pos == _GB_OUT)
        self._rear = pt.present & (pos == _REAR)
        self._regen_wheel_side = pt.present & pt.can_regen & ~self._es
        self._es_regen = pt.present & pt.can_regen & self._es
        self._assist = pt.present & pt.can_assist
        self._generate = pt.present & pt.can_generate
        self._idle_charger = self._es & pt.can_generate
        gb = p.gearbox
        eta_gb, eta_fd, eta_rd = (
            gb.gearbox_efficiency,
            gb.final_drive_efficiency,
            gb.rear_reduction_efficiency,
        )
        # efficiency from each machine's shaft to the wheels (forward flow); engine-side
        # machines also lose the clutch slip ratio, applied per step
        self._eta_path = np.select(
            [self._es | self._gbin, self._gbout, self._rear],
            [eta_gb * eta_fd, eta_fd, eta_rd],
            default=1.0,
        )
        # float masks: a machine's reference shaft is a sum of masked speeds (no np.select
        # in the step, which is evaluated ~1e8 times in sweeps)
        self._f_es = self._es.astype(float)
        self._f_gbin = self._gbin.astype(float)
        self._f_geared = (self._es | self._gbin).astype(float)  # turn at gearbox-input speed
        self._f_gbout = self._gbout.astype(float)
        self._f_rear = self._rear.astype(float)
        self._m_eq_by_gear = self._equivalent_mass_table()

    # ------------------------------------------------------------------ kinematics
    def _speeds(self, speed_mps: np.ndarray):
        p = self.params
        pt = self.powertrains
        wheel = speed_mps / p.vehicle.wheel_radius_m
        gear = p.gearbox.select_gear(wheel)
        overall = p.gearbox.overall_ratios[gear]
        gb_in = wheel * overall  # gearbox input shaft (wheel side of the clutch)
        return wheel, gear, overall, gb_in, pt

    def equivalent_mass_kg(self, gear: np.ndarray) -> np.ndarray:
        """M_eq of eq. 6.17/6.28 in ``gear`` (0-based, shape (N,)): mass plus wheels, engine and
        rotors reflected to the wheels.

        The engine and engine-side rotors are counted whenever the vehicle moves (the clutch is
        taken as engaged for the inertia term; our simplification).
        """
        return self._m_eq_by_gear[gear, np.arange(self.size)]

    def _equivalent_mass_table(self) -> np.ndarray:
        """M_eq for every gear and vehicle, shape (G, N)."""
        p = self.params
        pt = self.powertrains
        overall = p.gearbox.overall_ratios[:, None, None]  # (G, 1, 1) against (K, N)
        r = p.vehicle.wheel_radius_m
        # machine speed / wheel speed for each machine
        ratio_to_wheel = pt.speed_ratio * (
            self._f_geared * overall + self._f_gbout * p.gearbox.final_drive + self._f_rear
        )
        rotating = p.vehicle.wheel_inertia_kgm2 + p.engine_inertia_kgm2 * overall[:, 0, :] ** 2
        rotating = rotating + np.sum(pt.rotor_inertia_kgm2 * ratio_to_wheel**2, axis=1)
        return self.mass_kg[None, :] + rotating / (r * r)

    # ------------------------------------------------------------------ the step
    def step(
        self,
        soc: np.ndarray,
        speed_start_mps: np.ndarray,
        speed_end_mps: np.ndarray,
        ema: np.ndarray,
        gen: np.ndarray,
        grade_rad: np.ndarray | float = 0.0,
        dt_s: float = 1.0,
    ) -> StepResult:
        """Advance every vehicle by one step.

        :param soc: state of charge at the start of the step, 0–1, inside the SOC window.
        :param speed_start_mps: speed at the start of the step [m/s], >= 0.
        :param speed_end_mps: speed at the end of the step [m/s], >= 0.
        :param ema: electric-motor assistance, 0–1 (fraction of the wheel power while
            accelerating).
        :param gen: generation rate, 0–1 (fraction of each machine's rated power while
            cruising, and at standstill for machines that can charge at idle).
        :param grade_rad: road gradient angle [rad] (uphill positive).
        :param dt_s: step length [s].
        """
        for name, value in (("soc", soc), ("ema", ema), ("gen", gen)):
            arr = np.asarray(value, dtype=float)
            if not (np.all(arr >= 0.0) and np.all(arr <= 1.0)):  # NaN fails it too
                raise ParameterError(f"Plant.step: {name} must lie in [0, 1] (finite), got "
                                     f"{value!r}")
        kin = self.kinematics(speed_start_mps, speed_end_mps, grade_rad, dt_s)
        return self.apply(kin, soc, ema, gen, dt_s)

    def kinematics(
        self,
        speed_start_mps: np.ndarray,
        speed_end_mps: np.ndarray,
        grade_rad: np.ndarray | float = 0.0,
        dt_s: float = 1.0,
    ) -> Kinematics:
        """The action- and SOC-independent part of a step (see :class:`Kinematics`).

        Arrays of any length broadcast against the batch; a driving cycle's kinematics can
        be computed once for all its steps (``CycleStepper`` does).
        """
        n = self.size
        shape = (n,)
        try:
            v0 = _vec(speed_start_mps, shape)
            v1 = _vec(speed_end_mps, shape)
            grade = _vec(grade_rad, shape)
        except (TypeError, ValueError):
            raise ParameterError(
                f"Plant: speeds [m/s] and grade [rad] must be numbers, or arrays of one per "
                f"vehicle ({n}), got shapes {np.shape(speed_start_mps)}, "
                f"{np.shape(speed_end_mps)}, {np.shape(grade_rad)}") from None
        for name, v in (("speed_start_mps", v0), ("speed_end_mps", v1)):
            if not np.all((v >= 0.0) & (v < np.inf)):  # NaN fails it too
                raise ParameterError(f"Plant: {name} must be finite and >= 0, got {v!r}")
        if not np.all(np.abs(grade) < 0.5 * np.pi):
            raise ParameterError(f"Plant: grade_rad must be finite and within (-pi/2, pi/2), "
                                 f"got {grade!r}")
        if not dt_s > 0:
            raise ParameterError(f"dt_s must be > 0, got {dt_s!r}")
        p = self.params
        pt = self.powertrains
        eng = self.engine
        gb = p.gearbox
        ctl = p.control
        eta_gb, eta_fd = gb.gearbox_efficiency, gb.final_drive_efficiency

        # --- kinematics and road load -------------------------------------------------
        speed = 0.5 * (v0 + v1)
        accel = (v1 - v0) / dt_s
        moving = speed > ctl.standstill_speed_mps
        # below the standstill threshold the van stands: no road load, no traction
        speed = np.where(moving, speed, 0.0)
        accel = np.where(moving, accel, 0.0)
        wheel, gear, overall, gb_in, _ = self._speeds(speed)
        idle = eng.idle_speed_radps
        m_eq = self.equivalent_mass_kg(gear)
        load = road_load(p.vehicle, self.mass_kg, m_eq, speed, accel, grade)
        wheel_w = load.total_n * speed
        # the driver downshifts when the engine alone could not follow the trace in the
        # scheduled gear (the rotating-inertia term keeps the scheduled gear's value)
        gear = self._downshift(gear, wheel, wheel_w)
        overall = gb.overall_ratios[gear]
        gb_in = wheel * overall
        # engine-side shaft: at gearbox-input speed, or idling with a slipping clutch below it
        es_speed = np.where(moving, np.maximum(gb_in, idle), idle)
        slip = np.where(moving, gb_in / es_speed, 0.0)  # clutch output / input speed, <= 1
        ref_speed = (
            self._f_es * es_speed
            + self._f_gbin * gb_in
            + self._f_gbout * (wheel * gb.final_drive)
            + self._f_rear * wheel
        )
        m_speed = ref_speed * pt.speed_ratio  # (K, N)
        m_pmax = np.where(
            pt.present,
            max_power_w(m_speed, pt.rated_torque_nm, pt.base_speed_radps, pt.max_speed_radps),
            0.0,
        )
        eta_path = self._eta_path * np.where(self._es, slip, 1.0)  # (K, N)

        standstill = ~moving
        braking = moving & (wheel_w < 0.0)
        traction = moving & ~braking
        accelerating = traction & (accel > ctl.cruise_accel_threshold_mps2)
        cruising = traction & ~accelerating

        # what each assisting machine could give at the wheels while accelerating:
        # wheel-side machines first (they let the engine stop), then engine-side ones
        wheel_cap = m_pmax * eta_path
        assist_cap_ws = np.where(self._assist & ~self._es & accelerating, wheel_cap, 0.0)
        assist_cap_es = np.where(self._assist & self._es & accelerating, wheel_cap, 0.0)

        # --- braking: each axle's share to its own machines -----------------------------
        drag_w = eng.drag_torque_nm(es_speed) * es_speed  # motoring the unfuelled engine
        regen_mech = np.zeros_like(m_pmax)
        es_engaged = np.zeros(shape, dtype=bool)
        if np.any(braking):
            brake_w = np.where(braking, -wheel_w, 0.0)  # >= 0
            front_share = ideal_front_brake_share(p.vehicle, -accel)
            regen_machine = self._regen_wheel_side & braking
            # wheel power each machine could absorb (its path loses on the way to the shaft)
            regen_cap_w = np.where(regen_machine, _safe_div(m_pmax, eta_path), 0.0)
            axle_brake_w = np.where(
                self._rear, (1.0 - front_share) * brake_w, front_share * brake_w
            )
            rear_cap = (regen_cap_w * self._rear).sum(0)
            front_cap = (regen_cap_w * ~self._rear).sum(0)
            axle_cap = np.where(self._rear, rear_cap, front_cap)
            regen_w = regen_cap_w * np.minimum(1.0, _safe_div(axle_brake_w, axle_cap))
            regen_mech = regen_w * eta_path
            # engine-side machines brake through the closed clutch, turning the unfuelled
            # engine, whose drag takes its part first; worth it only if something is left
            front_left_w = front_share * brake_w - (regen_w * ~self._rear).sum(0)
            at_crank_w = front_left_w * eta_gb * eta_fd
            es_cap = np.where(self._es_regen & braking, m_pmax, 0.0)
            es_engaged = (
                braking & (gb_in >= idle) & (es_cap.sum(0) > _TINY_W) & (at_crank_w > drag_w)
            )
            es_take = np.where(es_engaged, np.minimum(at_crank_w - drag_w, es_cap.sum(0)), 0.0)
            regen_mech = regen_mech + es_cap * _safe_div(es_take, es_cap.sum(0))

        engine_max_w = np.where(
            es_speed <= eng.max_speed_radps, eng.max_torque_nm(es_speed) * es_speed, 0.0
        )
        return Kinematics(
            speed_mps=speed,
            accel_mps2=accel,
            moving=moving,
            standstill=standstill,
            braking=braking,
            traction=traction,
            accelerating=accelerating,
            cruising=cruising,
            gear=gear,
            gb_in_radps=gb_in,
            es_speed_radps=es_speed,
            slip=slip,
            wheel_w=wheel_w,
            road_inertia_w=load.inertia_n * speed,
            road_aero_w=load.aero_n * speed,
            road_rolling_w=load.rolling_n * speed,
            road_grade_w=load.grade_n * speed,
            drag_w=drag_w,
            engine_max_w=engine_max_w,
            m_speed_radps=m_speed,
            m_pmax_w=m_pmax,
            eta_path=eta_path,
            assist_cap_ws_w=assist_cap_ws,
            assist_cap_es_w=assist_cap_es,
            regen_mech_w=regen_mech,
            es_engaged=es_engaged,
        )

    def apply(
        self,
        kin: Kinematics,
        soc: np.ndarray,
        ema: np.ndarray,
        gen: np.ndarray,
        dt_s: float = 1.0,
        full: bool = True,
    ) -> StepResult:
        """The action- and SOC-dependent part of a step, given its :meth:`kinematics`.

        With ``full=False`` (the environments' fast mode) the machine torques and the audit's
        loss and road-load terms are not computed: those fields are ``None``; the fuel,
        battery, regeneration, friction-brake and unmet-demand terms are.
        """
        n = self.size
        shape = (n,)
        soc = _vec(soc, shape)
        ema = _vec(ema, shape)
        gen = _vec(gen, shape)
        p = self.params
        pt = self.powertrains
        eng = self.engine
        bat = p.battery
        ctl = p.control
        standstill = kin.standstill
        braking = kin.braking
        accelerating = kin.accelerating
        cruising = kin.cruising
        wheel_w = kin.wheel_w
        m_pmax = kin.m_pmax_w
        idle = eng.idle_speed_radps

        # --- battery limits, as DC-link power ------------------------------------------
        dis_term_max, chg_term_max = batt.terminal_power_limits_w(bat, soc, dt_s)
        link_dis_max = dis_term_max * bat.converter_efficiency
        link_chg_max = chg_term_max / bat.converter_efficiency

        m_power = np.zeros((pt.present.shape[0], n))  # machine shaft power, + motoring

        # Each phase's block runs only if some vehicle is in that phase (the arrays would be
        # all zero otherwise; skipping saves most of the cost of small batches).
        zeros_kn = np.zeros_like(m_power)

        # --- accelerating: EMA share from the assisting machines ------------------------
        assist_ok = accelerating & (soc > bat.soc_min) & (ema > 0.0)
        if np.any(assist_ok):
            ref = ctl.ema_reference
            if ref == "crank":
                gb = p.gearbox
                eta = gb.gearbox_efficiency * gb.final_drive_efficiency
                request_w = np.minimum(_safe_div(ema * wheel_w, eta * kin.slip), wheel_w)
            elif ref == "envelope":
                cap_all = ((kin.assist_cap_ws_w + kin.assist_cap_es_w) * assist_ok).sum(0)
                request_w = np.minimum(ema * cap_all, wheel_w)
            elif ref == "rated-both":
                rating_w = np.where(self._assist, pt.rated_power_w, 0.0).max(axis=0)
                request_w = np.minimum(ema * EM_SLOTS * rating_w, wheel_w)
            else:
                request_w = ema * wheel_w
            request_w = np.where(assist_ok, request_w, 0.0)
            assist_mech = np.zeros_like(m_power)
            for cap in (kin.assist_cap_ws_w, kin.assist_cap_es_w):
                cap_w = cap * assist_ok
                share = np.minimum(1.0, _safe_div(request_w, cap_w.sum(axis=0)))
                assist_mech += np.where(cap_w > 0.0, m_pmax * share, 0.0)
                request_w = np.maximum(request_w - (cap_w * share).sum(axis=0), 0.0)
            m_power += self._fit_discharge(assist_mech, link_dis_max)

        # --- cruising: GEN from every generating machine --------------------------------
        gen_ok = cruising & (gen > 0.0)
        if np.any(gen_ok):
            gen_request = np.where(self._generate & gen_ok, gen * pt.rated_power_w, 0.0)
            gen_mech = self._fit_charge(np.minimum(gen_request, m_pmax), link_chg_max)
        else:
            gen_request = gen_mech = zeros_kn

        # --- standstill: charging at idle ----------------------------------------------
        idle_ok = standstill & (gen > 0.0) & ctl.charge_at_idle
        if np.any(idle_ok):
            idle_request = np.where(self._idle_charger & idle_ok, gen * pt.rated_power_w, 0.0)
            idle_gen = np.minimum(idle_request, m_pmax)
            idle_engine_max_w = float(eng.max_torque_nm(idle)) * idle  # the idling engine's limit
            idle_gen = idle_gen * np.minimum(1.0, _safe_div(idle_engine_max_w, idle_gen.sum(0)))
            idle_gen = self._fit_charge(idle_gen, link_chg_max)
        else:
            idle_request = idle_gen = zeros_kn
        m_power -= gen_mech + idle_gen

        # --- braking: regeneration unless the battery is full ----------------------------
        regen_ok = braking & (soc < bat.soc_max)
        es_engaged = kin.es_engaged & regen_ok
        if np.any(regen_ok):
            m_power -= self._fit_charge(kin.regen_mech_w * regen_ok, link_chg_max)

        if full:
            gen_request_w = (gen_request + idle_request).sum(0)
            gen_mask = self._generate & (gen_ok | idle_ok)
        else:
            gen_request_w = gen_mask = None
        return self._finish(
            kin, soc, m_power, dt_s, full, link_dis_max, es_engaged, idle_gen.sum(0),
            gen_mech, gen_request_w, gen_mask, np.zeros(n) if full else None,
        )

    # ------------------------------------------------------------------ power split
    def power_limits(
        self, kin: Kinematics, soc: np.ndarray, dt_s: float = 1.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """The feasible range ``(low_w, high_w)`` of the machine power command of
        :meth:`apply_power` at this step and SOC, each (N,) [W] (the machines' total shaft
        power, + motoring, - generating; ``low_w <= high_w``).

        * **traction** (accelerating or cruising): from the most generation the generating
          machines' envelope, the battery's charge window and the engine's full load allow
          on top of the demand, up to the most motoring that the assisting machines'
          envelope, the battery's discharge window and the demand itself (machines alone
          meeting it, engine off) allow. Where the engine alone cannot meet the demand the
          range starts at the motoring that tops it up (and is the single most-motoring
          point if even that falls short: the rest is unmet demand).
        * **braking**: from the regeneration the braked axles' machines can take (their
          axle's share, envelope, battery; nothing at ``soc_max``) up to 0 (friction brakes
          take what the machines do not).
        * **standstill**: from the idle charge of the engine-side generating machines
          (envelope, the idling engine's full load, battery; with ``charge_at_idle``) up to
          0; (0, 0) where there are none.
        """
        return self._split(kin, _vec(soc, (self.size,)), dt_s)[:2]

    def apply_power(
        self,
        kin: Kinematics,
        soc: np.ndarray,
        machine_power_w: np.ndarray,
        dt_s: float = 1.0,
        full: bool = True,
    ) -> StepResult:
        """A step with the machines' total shaft power commanded directly (the full power
        split; :meth:`apply` is the thesis' (EMA, GEN) gating instead).

        :param machine_power_w: (N,) [W], + motoring, - generating (braking: regeneration,
            standstill: charging at idle). Limited to :meth:`power_limits`; what was cut is
            ``StepResult.command_limited_w`` (the generation part also ``gen_curtailed_w``).

        The command is shared among the machines by a fixed rule: motoring by the assisting
        machines, the wheel-side ones first (so the engine can stop), in proportion to their
        envelope power; generating while driving by every generating machine in proportion
        to its envelope; regenerating in proportion to each braked axle's machines' take
        (the axle's share of the ideal brake distribution); charging at idle by the
        engine-side generating machines in proportion to their envelope. The engine
        supplies the rest of the demand and is off where the machines meet it alone
        (engine-side machines driving alone also motor its drag, as in :meth:`apply`).
        The energy audit closes as for :meth:`apply`; SOC stays inside its window.
        """
        return self._apply_power(kin, soc, machine_power_w, dt_s, full, relative=False)

    def apply_split(
        self,
        kin: Kinematics,
        soc: np.ndarray,
        fraction: np.ndarray,
        dt_s: float = 1.0,
        full: bool = True,
    ) -> StepResult:
        """:meth:`apply_power` with the command ``fraction`` (0-1, (N,)) of the way from the
        low to the high end of :meth:`power_limits` (:func:`split_command_w`), the range
        computed once."""
        return self._apply_power(kin, soc, fraction, dt_s, full, relative=True)

    def _apply_power(self, kin, soc, value, dt_s, full, relative) -> StepResult:
        shape = (self.size,)
        soc = _vec(soc, shape)
        low, high, sp = self._split(kin, soc, dt_s)
        value = _vec(value, shape)
        command = split_command_w(low, high, value) if relative else value
        applied = np.minimum(np.maximum(command, low), high)
        motor = np.maximum(applied, 0.0)
        absorb = np.maximum(-applied, 0.0)
        m_power = (
            sp["cap1"] * np.minimum(1.0, _safe_div(motor, sp["c1"]))
            + sp["cap2"] * np.clip(_safe_div(motor - sp["c1"], sp["c2"]), 0.0, 1.0)
            - sp["absorb"] * np.minimum(1.0, _safe_div(absorb, sp["absorb"].sum(0)))
        )
        regen_ok = kin.braking & (soc < self.params.battery.soc_max)
        es_engaged = kin.es_engaged & regen_ok
        idle_gen_w = np.where(kin.standstill, -m_power.sum(0), 0.0)
        if full:
            driving_gen = kin.traction | kin.standstill
            gen_request_w = np.where(driving_gen, np.maximum(-command, 0.0), 0.0)
            gen_mask = self._generate & driving_gen
        else:
            gen_request_w = gen_mask = None
        return self._finish(
            kin, soc, m_power, dt_s, full, sp["link_dis"], es_engaged, idle_gen_w,
            None, gen_request_w, gen_mask, command - applied,
        )

    def _split(self, kin: Kinematics, soc: np.ndarray, dt_s: float):
        """(low_w, high_w, parts) of :meth:`power_limits`; ``parts`` are the allocation's
        pieces :meth:`apply_power` reuses: ``cap1``/``cap2`` (K, N) the wheel-side /
        engine-side assisting machines' envelope while in traction, ``c1``/``c2`` their
        sums, ``absorb`` (K, N) the generating machines' most (magnitudes) in this phase,
        ``link_dis`` the battery's DC-link discharge limit."""
        p = self.params
        bat = p.battery
        gb = p.gearbox
        eff = self.powertrains.efficiency
        traction, braking, standstill = kin.traction, kin.braking, kin.standstill
        pmax, eta_path = kin.m_pmax_w, kin.eta_path
        dis_term, chg_term = batt.terminal_power_limits_w(bat, soc, dt_s)
        link_dis = dis_term * bat.converter_efficiency
        link_chg = chg_term / bat.converter_efficiency

        # motoring (traction): wheel-side machines first, then engine-side ones; per W of
        # command, each piece draws e1 / e2 W from the DC link and gives w1 / w2 W at the
        # wheels (all flows run forward while the engine supplies >= 0)
        cap1 = np.where(self._assist & ~self._es & traction, pmax, 0.0)
        cap2 = np.where(self._assist & self._es & traction, pmax, 0.0)
        c1, c2 = cap1.sum(0), cap2.sum(0)
        e1, e2 = _safe_div((cap1 / eff).sum(0), c1), _safe_div((cap2 / eff).sum(0), c2)
        w1, w2 = _safe_div((cap1 * eta_path).sum(0), c1), _safe_div((cap2 * eta_path).sum(0), c2)
        wheel_w = np.where(traction, kin.wheel_w, 0.0)
        p_battery = _inverse2(link_dis, c1, e1, c2, e2)
        p_demand = _inverse2(wheel_w, c1, w1, c2, w2)
        high_traction = np.minimum(np.minimum(c1 + c2, p_battery), p_demand)
        # the engine's full load: machines must give at least the wheel power it cannot
        eta_front = gb.gearbox_efficiency * gb.final_drive_efficiency * kin.slip
        need_w = wheel_w - eta_front * kin.engine_max_w
        p_need = np.minimum(_inverse2(np.maximum(need_w, 0.0), c1, w1, c2, w2), high_traction)

        # generating while driving: the engine's power is linear in the generation (all
        # flows run forward), so its full load bounds it through one slope
        gen_cap = np.where(self._generate & traction, pmax, 0.0)
        cg = gen_cap.sum(0)
        e0 = self._engine_power(wheel_w, np.zeros_like(pmax), kin.slip, traction)
        e_all = self._engine_power(wheel_w, -gen_cap, kin.slip, traction)
        slope = _safe_div(e_all - e0, cg)  # engine W per W generated, >= 1
        g_engine = np.maximum(_safe_div(kin.engine_max_w - e0, slope), 0.0)
        g_battery = _safe_div(link_chg, _safe_div((gen_cap * eff).sum(0), cg))
        gen_traction = np.minimum(np.minimum(cg, g_engine), g_battery)
        low_traction = np.where(need_w > 0.0, p_need, -gen_traction)

        # braking: the kinematics' regeneration (each axle's share), fitted to the battery
        regen = kin.regen_mech_w * (braking & (soc < bat.soc_max))
        regen_fit = self._fit_charge(regen, link_chg)
        # standstill: the engine-side generating machines, turned by the idling engine
        idle_cap = np.where(self._idle_charger & standstill, pmax, 0.0)
        if not p.control.charge_at_idle:
            idle_cap = np.zeros_like(idle_cap)
        idle_w = self.engine.idle_speed_radps
        idle_engine_max_w = float(self.engine.max_torque_nm(idle_w)) * idle_w
        ci = idle_cap.sum(0)
        idle_most = np.minimum(np.minimum(ci, idle_engine_max_w), _safe_div(
            link_chg, _safe_div((idle_cap * eff).sum(0), ci)))

        low = np.where(traction, low_traction,
                       np.where(braking, -regen_fit.sum(0), -idle_most))
        high = np.where(traction, high_traction, 0.0)
        absorb = np.where(traction, gen_cap, np.where(braking, regen, idle_cap))
        parts = {"cap1": cap1, "cap2": cap2, "c1": c1, "c2": c2, "absorb": absorb,
                 "link_dis": link_dis}
        return low, high, parts

    def _finish(
        self, kin, soc, m_power, dt_s, full, link_dis_max, es_engaged, idle_gen_w,
        shortfall_gen_w, gen_request_w, gen_mask, command_limited_w,
    ) -> StepResult:
        """The rest of a step once the machines' shaft powers ``m_power`` (K, N) are
        decided (by the gating in :meth:`apply`, by the command in :meth:`apply_power`): the
        engine supplies what they leave, then fuel, power flow, battery, modes and audit.

        ``shortfall_gen_w`` (K, N): the generation :meth:`apply` may give up where the
        engine falls short (and then top up with the assisting machines); None for
        :meth:`apply_power`, whose command range already keeps the engine within its
        envelope (beyond it the deficit is unmet demand). ``gen_request_w`` (N,) and
        ``gen_mask`` (K, N): generation asked and the machines that give it (``full`` only).
        """
        p = self.params
        pt = self.powertrains
        eng = self.engine
        bat = p.battery
        gb = p.gearbox
        ctl = p.control
        eta_gb, eta_fd, eta_rd = (
            gb.gearbox_efficiency,
            gb.final_drive_efficiency,
            gb.rear_reduction_efficiency,
        )
        moving, standstill, braking = kin.moving, kin.standstill, kin.braking
        traction = kin.traction
        phase = braking * BRAKING + kin.accelerating * ACCELERATING + kin.cruising * CRUISING
        gear, es_speed, slip, wheel_w = kin.gear, kin.es_speed_radps, kin.slip, kin.wheel_w
        m_speed, m_pmax, eta_path = kin.m_speed_radps, kin.m_pmax_w, kin.eta_path
        drag_w, engine_max_w = kin.drag_w, kin.engine_max_w
        idle = eng.idle_speed_radps
        m_eff = pt.efficiency
        # --- engine: whatever the machines leave, within its envelope ---------------------
        engine_w = self._engine_power(wheel_w, m_power, slip, traction)
        short = traction & (engine_w > engine_max_w)
        if shortfall_gen_w is not None and np.any(short):
            m_power = self._resolve_shortfall(
                short, wheel_w, m_power, shortfall_gen_w, engine_max_w, slip,
                m_pmax, eta_path, link_dis_max, soc > bat.soc_min,
            )
            engine_w = self._engine_power(wheel_w, m_power, slip, traction)
        # rounding can leave -1e-12 W; beyond its envelope the engine gives its maximum and
        # the deficit shows as unmet demand below
        engine_w = np.clip(engine_w, 0.0, engine_max_w)
        gen_curtailed = None
        if full:
            gen_given = (-np.minimum(m_power, 0.0) * gen_mask).sum(0)
            gen_curtailed = np.maximum(gen_request_w - gen_given, 0.0)

        # engine-side machines driving alone: they motor the unfuelled engine if they and the
        # battery can also cover its drag; otherwise the engine runs fuelled at no load
        es_drive = traction & (engine_w <= _TINY_W) & (
            (self._es & (m_power > _TINY_W)).any(axis=0)
        )
        if np.any(es_drive):
            spare = np.where(self._es & self._assist & es_drive, m_pmax - m_power, 0.0)
            spare = np.maximum(spare, 0.0)
            used_link = (electrical_power_w(m_power, m_eff) * pt.present).sum(0)
            spare_link = np.maximum(link_dis_max - used_link, 0.0)
            need_link = (spare * _safe_div(drag_w, spare.sum(0)) / m_eff).sum(0)
            # (not through a slipping clutch: below idle speed the engine runs fuelled)
            motored = (
                es_drive
                & (slip >= 1.0)
                & (spare.sum(0) >= drag_w)
                & (spare_link >= need_link)
            )
            m_power = m_power + np.where(motored, spare * _safe_div(drag_w, spare.sum(0)), 0.0)
        else:
            motored = es_drive
        motored = motored | es_engaged  # engine turned unfuelled by its machines
        engine_w = np.where(motored, -drag_w, engine_w)

        # --- engine state and fuel --------------------------------------------------------
        es_active = (self._es & (np.abs(m_power) > _TINY_W)).any(axis=0)
        runs_for_traction = traction & ((engine_w > _TINY_W) | es_active) & ~motored
        if ctl.ema_reference == "wheel-engine-on" and shortfall_gen_w is not None:
            runs_for_traction = traction & ~motored  # the gated step's engine runs
        idles = (standstill & (~pt.engine_stop | (idle_gen_w > _TINY_W))) | (
            braking & ~es_engaged & (~pt.engine_stop | ctl.engine_idles_when_braking)
        )
        engine_on = runs_for_traction | idles
        # standstill idle charging: the engine turns the engine-side machines, clutch open
        engine_w = np.where(standstill, idle_gen_w, engine_w)
        engine_w = np.where(braking & ~es_engaged, 0.0, engine_w)
        spinning = engine_on | motored
        engine_speed = np.where(spinning, np.where(traction | es_engaged, es_speed, idle), 0.0)
        engine_torque = _safe_div(engine_w, engine_speed)
        fuel_rate = np.where(engine_on, eng.fuel_rate_gps(engine_speed, engine_torque), 0.0)
        fuel_g = fuel_rate * dt_s

        # --- forward power flow: what reaches the wheels, and each link's loss -------------
        es_m = (m_power * self._es).sum(0)
        coupled = traction | es_engaged  # clutch closed
        crank_w = np.where(coupled, engine_w + es_m, 0.0)
        slip_loss_w = np.maximum(crank_w, 0.0) * (1.0 - slip)
        gbin_node = crank_w - slip_loss_w + (m_power * self._gbin).sum(0)
        gbout_node = _through(gbin_node, eta_gb) + (m_power * self._gbout).sum(0)
        front_w = _through(gbout_node, eta_fd)
        rear_m = (m_power * self._rear).sum(0)
        rear_w = _through(rear_m, eta_rd)
        supplied_w = front_w + rear_w
        driveline_loss_w = (gbin_node - _through(gbin_node, eta_gb)) + (
            gbout_node - front_w
        ) + (rear_m - rear_w)
        unmet_w = np.where(traction, np.maximum(wheel_w - supplied_w, 0.0), 0.0)
        friction_w = np.where(braking, np.maximum(supplied_w - wheel_w, 0.0), 0.0)
        missed = unmet_w > 1e-6 * np.maximum(np.abs(wheel_w), 1.0)
        # the motored engine's drag, seen from the wheels (the links are linear in one
        # direction, so its share of the backward flow is exact)
        engine_brake_w = np.where(es_engaged, drag_w / (eta_gb * eta_fd), 0.0)

        # --- electrical side and battery -----------------------------------------------
        m_elec = electrical_power_w(m_power, m_eff) * pt.present
        link_w = m_elec.sum(0)
        term_w = np.where(
            link_w > 0.0, link_w / bat.converter_efficiency, link_w * bat.converter_efficiency
        )
        bstep = batt.step_battery(bat, soc, term_w, dt_s)

        # --- modes (thesis letters) --------------------------------------------------------
        motoring = (m_power > _TINY_W).any(axis=0)
        generating = (m_power < -_TINY_W).any(axis=0)
        engine_traction = traction & engine_on  # fuelled: dual-powered, not motor only
        # nested selects, cheaper than np.select on 9 conditions
        off_or_idle = np.where(engine_on, MODE_I, MODE_O)
        driving = np.where(
            motoring, np.where(engine_traction, MODE_A, MODE_M), MODE_E
        )
        mode = np.where(
            generating,
            np.where(braking, MODE_R, MODE_G),
            np.where(traction, driving, off_or_idle),
        )

        dt = dt_s
        terms = {
            "fuel_chemical_j": fuel_g * p.fuel.lhv_j_per_g,
            "battery_terminal_j": bstep.terminal_j,
            "battery_chemical_j": bstep.chemical_j,
            "battery_loss_j": bstep.loss_j,
            "regenerated_j": np.where(braking, -supplied_w - engine_brake_w, 0.0) * dt,
            "engine_braking_j": engine_brake_w * dt,
            "friction_brake_j": friction_w * dt,
            "unmet_demand_j": unmet_w * dt,
        }
        torque = None
        if full:
            torque = _safe_div(m_power, m_speed)
            terms.update(
                engine_output_j=engine_w * dt,
                engine_loss_j=terms["fuel_chemical_j"] - engine_w * dt,
                machine_mech_j=m_power.sum(0) * dt,
                machine_elec_j=link_w * dt,
                machine_loss_j=(m_elec - m_power * pt.present).sum(0) * dt,
                converter_loss_j=(term_w - link_w) * dt,
                clutch_slip_loss_j=slip_loss_w * dt,
                driveline_loss_j=driveline_loss_w * dt,
                road_inertia_j=kin.road_inertia_w * dt,
                road_aero_j=kin.road_aero_w * dt,
                road_rolling_j=kin.road_rolling_w * dt,
                road_grade_j=kin.road_grade_w * dt,
            )
        return StepResult(
            soc_next=bstep.soc_next,
            fuel_g=fuel_g,
            phase=phase,
            mode=mode,
            gear=np.where(moving, gear, 0),
            engine_on=engine_on,
            engine_speed_radps=engine_speed,
            engine_torque_nm=engine_torque,
            machine_speed_radps=m_speed * pt.present,
            machine_torque_nm=torque,
            machine_power_w=m_power,
            battery_power_w=term_w,
            wheel_power_w=wheel_w,
            unmet_w=unmet_w,
            missed=missed,
            gen_curtailed_w=gen_curtailed,
            audit=EnergyAudit(**{f: terms.get(f) for f in EnergyAudit._fields}),
            command_limited_w=command_limited_w,
        )

    # ------------------------------------------------------------------ helpers
    def _fit_discharge(self, mech_w: np.ndarray, link_max_w: np.ndarray, cols=None) -> np.ndarray:
        """Scale motoring powers (K, N) >= 0 so their DC-link draw fits ``link_max_w``
        (``cols``: the vehicles the arrays hold, all when None)."""
        eff = self.powertrains.efficiency if cols is None else self.powertrains.efficiency[:, cols]
        elec = (mech_w / eff).sum(0)
        return mech_w * np.minimum(1.0, _safe_div(link_max_w, elec) + (elec <= _TINY_W))

    def _fit_charge(self, mech_w: np.ndarray, link_max_w: np.ndarray) -> np.ndarray:
        """Scale generating powers (K, N), given as magnitudes >= 0, to what the battery takes."""
        elec = (mech_w * self.powertrains.efficiency).sum(0)
        return mech_w * np.minimum(1.0, _safe_div(link_max_w, elec) + (elec <= _TINY_W))

    def _engine_power(self, wheel_w, m_power, slip, traction, cols=None) -> np.ndarray:
        """Engine crank power that, with machine powers ``m_power``, meets ``wheel_w``
        (backward through the links; traction steps only, zero elsewhere). ``cols``: the
        vehicles the arrays hold (all when None)."""
        gb = self.params.gearbox
        if cols is None:
            rear, gbout, gbin, es = self._f_rear, self._f_gbout, self._f_gbin, self._f_es
        else:
            rear, gbout = self._f_rear[:, cols], self._f_gbout[:, cols]
            gbin, es = self._f_gbin[:, cols], self._f_es[:, cols]
        rear_w = _through((m_power * rear).sum(0), gb.rear_reduction_efficiency)
        gbout_w = _back(wheel_w - rear_w, gb.final_drive_efficiency)
        gbin_w = _back(gbout_w - (m_power * gbout).sum(0), gb.gearbox_efficiency)
        crank_w = _safe_div(gbin_w - (m_power * gbin).sum(0), slip)
        return np.where(traction, crank_w - (m_power * es).sum(0), 0.0)

    def _resolve_shortfall(
        self, short, wheel_w, m_power, gen_mech, engine_max_w, slip,
        m_pmax, eta_path, link_dis_max, can_discharge,
    ) -> np.ndarray:
        """Where the engine cannot deliver (``short``): first give up generation (as much as
        needed), then top up with the assisting machines within their envelope and the
        battery. Returns the new machine powers; any deficit left is unmet demand.

        Only the short vehicles are computed (they are few in a large batch)."""
        cols = np.flatnonzero(short)
        m_sub = m_power[:, cols]
        gen_sub = gen_mech[:, cols]
        wheel_sub, slip_sub, emax_sub = wheel_w[cols], slip[cols], engine_max_w[cols]
        traction = np.ones(cols.size, dtype=bool)
        no_gen = m_sub + gen_sub
        e_full = self._engine_power(wheel_sub, m_sub, slip_sub, traction, cols)
        e_nogen = self._engine_power(wheel_sub, no_gen, slip_sub, traction, cols)
        # upstream flows stay positive, so the engine power is linear in the generation kept
        keep = np.clip(_safe_div(emax_sub - e_nogen, e_full - e_nogen), 0.0, 1.0)
        out = no_gen - gen_sub * keep
        # still short with no generation: the assisting machines top up
        still = e_nogen > emax_sub
        gb = self.params.gearbox
        deficit_wheel_w = (e_nogen - emax_sub) * slip_sub * (
            gb.gearbox_efficiency * gb.final_drive_efficiency
        )
        assist = self._assist[:, cols] & (still & can_discharge[cols])
        spare = np.maximum(np.where(assist, m_pmax[:, cols] - np.maximum(out, 0.0), 0.0), 0.0)
        share = np.minimum(1.0, _safe_div(deficit_wheel_w, (spare * eta_path[:, cols]).sum(0)))
        pt = self.powertrains
        used_elec = (
            electrical_power_w(out, pt.efficiency[:, cols]) * pt.present[:, cols]
        ).sum(0)
        extra = self._fit_discharge(
            spare * share, np.maximum(link_dis_max[cols] - used_elec, 0.0), cols
        )
        result = m_power.copy()
        result[:, cols] = out + extra
        return result

    def _downshift(self, gear: np.ndarray, wheel_radps: np.ndarray, wheel_w: np.ndarray):
        """Highest gear at or below the scheduled one in which the engine alone can deliver
        the wheel power; if none can, the gear with the most engine power."""
        gb = self.params.gearbox
        eng = self.engine
        need_w = wheel_w / (gb.gearbox_efficiency * gb.final_drive_efficiency)
        gbin_now = wheel_radps * gb.overall_ratios[gear]
        es_now = np.maximum(gbin_now, eng.idle_speed_radps)
        if np.all(need_w <= eng.max_torque_nm(es_now) * gbin_now):
            return gear  # the usual case: the scheduled gear will do
        n_gears = len(gb.ratios)
        g = np.arange(n_gears)[:, None]
        gbin = wheel_radps[None, :] * gb.overall_ratios[:, None]  # (G, N)
        es = np.maximum(gbin, eng.idle_speed_radps)
        avail = np.where(es <= eng.max_speed_radps, eng.max_torque_nm(es) * gbin, 0.0)
        allowed = g <= gear[None, :]
        ok = allowed & (avail >= need_w[None, :])
        best_ok = np.where(ok, g, -1).max(axis=0)
        most = np.where(allowed, avail, -1.0).argmax(axis=0)
        chosen = np.where(best_ok >= 0, best_ok, most)
        return np.where(need_w > 0.0, chosen, gear)
