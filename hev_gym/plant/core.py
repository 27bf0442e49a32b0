"""The quasi-static, backward-facing plant step (thesis §6.3; docs/model.md).

One call advances N independent vehicles by one step of ``dt_s``: the cycle gives each
vehicle's speed at the start and end of the step, the road load gives the power demanded at
the wheels, the (EMA, GEN) action splits it between engine, machines and brakes, the engine
model gives fuel, and the battery integrates SOC. Every argument is an array of shape (N,)
(scalars broadcast); the same code steps one vehicle or a million.

What the trace implies (:meth:`Plant.kinematics`) is computed here with numpy; the rest of
the step (:meth:`Plant.apply`, :meth:`Plant.apply_power`, :meth:`Plant.apply_split`,
:meth:`Plant.power_limits`) is the compiled step of :mod:`hev_gym.plant.kernel`, the one
implementation the environments, ``simulate``, the sweeps, DP and the baselines run. This
docstring describes what it computes.

Power flow (all powers in W, positive in the direction of the arrows)::

    engine + crank/engine-geared machines          (crank node)
        --clutch (slips below idle speed)-->       gearbox input node + gearbox_input machines
        --gearbox (eta_gb)-->                      gearbox output node + gearbox_output machines
        --final drive (eta_fd)-->                  front wheels
    rear_axle machines --reduction (eta_rd)-->     rear wheels

Each link passes ``x * eta`` downstream when ``x > 0`` and asks ``x / eta`` of its downstream
side when power flows back (``x < 0``); the difference is that link's loss.

Phases (the thesis' gating, with two choices of ours; docs/model.md, "Phases and the (EMA,
GEN) action"), from the trace alone:

* **standstill** – mean speed zero. Hybrids stop the engine unless a machine on the engine
  side can charge at idle and GEN > 0 (ours: ``charge_at_idle``); the conventional van idles.
* **braking** – wheel power < 0. The brake force is split front/rear by the ideal
  distribution (eq. 4.14); each wheel-side machine recovers only its own axle's share, up to
  its envelope and what the battery can take; friction brakes take the rest. The engine is
  declutched and stops (hybrids) or idles (the conventional van, and hybrids with
  ``engine_idles_when_braking=True``, as in the thesis' Table 6.1).
* **accelerating** – wheel power >= 0 and acceleration above ``cruise_accel_threshold_mps2``:
  the assisting machines supply EMA x the wheel power (split in proportion to what each can
  give at its current speed), the engine the rest.
* **cruising** – any other driving step: the engine drives, and every machine that can
  generate draws GEN x its rated power (within its envelope) to charge the battery (our
  reading; ``gen_source="generator"``: the series-parallel generator alone).

When the engine cannot deliver what is asked, the machines top up as far as they and the
battery can (in any phase); what remains is *unmet* demand: the step reports it
(``unmet_w``, ``missed``) and the energy audit carries it. Nothing is clamped silently.
SOC stays inside ``[soc_min, soc_max]`` by construction: machine power is limited to what
the battery can give or take within the window in this step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from hev_gym.errors import ParameterError, said_of
from hev_gym.params import (
    check_bool,
    check_choice,
    check_non_negative,
    check_plausible,
    from_mapping,
    read_toml,
)
from hev_gym.plant import kernel
from hev_gym.plant.battery import BatteryParams
from hev_gym.plant.engine import EngineModel, default_engine
from hev_gym.plant.fuel import FuelParams
from hev_gym.plant.gearbox import GearboxParams
from hev_gym.plant.kernel import (
    ACCELERATING,
    BRAKING,
    CRUISING,
    EM_SLOTS,
    EMA_REFERENCES,
    MODE_A,
    MODE_E,
    MODE_G,
    MODE_I,
    MODE_LETTERS,
    MODE_M,
    MODE_O,
    MODE_R,
    PHASE_NAMES,
    STANDSTILL,
)
from hev_gym.plant.machine import max_power_w
from hev_gym.plant.powertrain import POS_CODE, BatchedPowertrain
from hev_gym.plant.vehicle import VehicleParams, ideal_front_brake_share, road_load

#: (the phase and mode codes and the readings of EMA are the compiled step's, re-exported)
__all__ = [
    "ACCELERATING",
    "BRAKING",
    "CRUISING",
    "EMA_REFERENCES",
    "EM_SLOTS",
    "GEN_SOURCES",
    "MODE_A",
    "MODE_E",
    "MODE_G",
    "MODE_I",
    "MODE_LETTERS",
    "MODE_M",
    "MODE_O",
    "MODE_R",
    "PHASE_NAMES",
    "STANDSTILL",
    "ControlParams",
    "EnergyAudit",
    "Kinematics",
    "Plant",
    "PlantParams",
    "StepResult",
    "StepTable",
    "load_params",
    "params_from_mapping",
    "step_result",
]

_GB_IN = POS_CODE["gearbox_input"]
_GB_OUT = POS_CODE["gearbox_output"]
_REAR = POS_CODE["rear_axle"]


#: which machines GEN draws from while cruising (:attr:`ControlParams.gen_source`)
GEN_SOURCES = ("all", "generator")


@dataclass(frozen=True)
class ControlParams:
    """How the (EMA, GEN) action is interpreted (the thesis' gating, with our choices where
    it leaves one: docs/model.md, "Phases and the (EMA, GEN) action")."""

    cruise_accel_threshold_mps2: float = 0.1  #: accelerations up to this count as cruising
    #: hybrids stop the engine while braking, as at standstill (the thesis' simplified-model
    #: results imply it: P-2 at 16 kW, EMA 100 %, urban, 3.13 L/100 km is about the cruising
    #: fuel alone); True keeps it idling, as in the elaborate model's Table 6.1
    engine_idles_when_braking: bool = False
    charge_at_idle: bool = True  #: engine-side machines charge at standstill when GEN > 0
    #: which machines GEN draws from while cruising (docs/model.md, "Phases and the (EMA,
    #: GEN) action"): "all" every machine that can generate (chapter 7's "percent of the rated
    #: power of the EMs"); "generator" the generator alone where the powertrain has one (the
    #: series-parallel ones; §6.4's "power being drawn by the generator"), else every machine
    gen_source: str = "all"
    standstill_speed_mps: float = 1e-6  #: mean step speeds below this are standstill
    #: what EMA is a fraction of while accelerating (docs/model.md, "What EMA is a fraction
    #: of"): "wheel" the power demanded at the wheels (default); "crank" the engine-side
    #: demand (through the driveline and a slipping clutch); "envelope" the assisting
    #: machines' envelope power; "rated-both" the rated power of the generalised model's two
    #: machine slots (2 x the configuration's rating); these three at most the wheel demand;
    #: "wheel-engine-on" as "wheel" with the engine kept fuelled while the machines drive
    ema_reference: str = "wheel"

    def __post_init__(self) -> None:
        check_choice("control", GEN_SOURCES, gen_source=self.gen_source)
        check_choice("control", EMA_REFERENCES, ema_reference=self.ema_reference)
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
            except ParameterError as exc:  # (a section's own checks name the section only)
                raise ParameterError(said_of(where, exc)) from None
    try:
        return PlantParams(**kwargs)
    except ParameterError as exc:
        raise ParameterError(said_of(where, exc)) from None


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


@dataclass(frozen=True, eq=False)  # (compared and hashed by identity, as its array)
class StepTable:
    """The :class:`Kinematics` of R steps as the compiled step reads them
    (:meth:`Plant.tabulate`): tabulated once, then stepped on as often as wanted. Accepted in
    place of the kinematics it holds by :meth:`Plant.apply`, :meth:`Plant.power_limits`,
    :meth:`Plant.apply_power` and :meth:`Plant.apply_split`, with the same broadcasting;
    ``table[k]`` is step ``k`` alone (a view, no copy).
    """

    #: one row per step, the kernel's columns (``hev_gym.plant.kernel.kin_table``)
    rows: np.ndarray

    def __len__(self) -> int:
        return self.rows.shape[0]

    def __getitem__(self, k: int) -> StepTable:
        if not -len(self) <= k < len(self):
            raise IndexError(f"step {k} of a StepTable of {len(self)}")
        k %= len(self)
        return StepTable(self.rows[k:k + 1])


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


class Candidates(NamedTuple):
    """Each vehicle's step under each candidate action (:meth:`Plant.candidates`): arrays of
    shape (N, A), N vehicles, A actions."""

    soc_next: np.ndarray
    fuel_g: np.ndarray
    battery_chemical_j: np.ndarray  #: stored energy given up (+ discharge) [J]
    unmet_w: np.ndarray  #: traction power not delivered [W]
    battery_power_w: np.ndarray  #: terminal power, + discharge [W]


def candidate_steps(table: np.ndarray, par: np.ndarray, rows: np.ndarray, soc: np.ndarray,
                    a: np.ndarray, b: np.ndarray, mode: int) -> Candidates:
    """:func:`kernel.step_candidates` of vehicles on table rows ``rows`` from SOCs ``soc``
    under each candidate action (``a[i]``, ``b[i]``) of ``mode``, as :class:`Candidates`
    (``len(rows)``, ``len(a)``)."""
    n, k = rows.shape[0], a.shape[0]
    out = [np.empty(n * k) for _ in range(5)]
    kernel.step_candidates(table, par, rows, soc, a, b, mode, *out)
    soc_next, fuel_g, unmet_w, chemical_j, battery_w = (x.reshape(n, k) for x in out)
    return Candidates(soc_next, fuel_g, chemical_j, unmet_w, battery_w)


def _vec(x, shape: tuple[int]) -> np.ndarray:
    """``x`` as a float array of ``shape`` (no copy when it already is one)."""
    if isinstance(x, np.ndarray) and x.shape == shape and x.dtype == np.float64:
        return x
    return np.broadcast_to(np.asarray(x, dtype=float), shape)


def kernel_array(x, shape: tuple[int, ...]) -> np.ndarray:
    """``x`` as the kernel's functions take it: float64 of ``shape``, contiguous and writable
    (numba compiles a function once per array type; a read-only view is another type)."""
    if (type(x) is np.ndarray and x.dtype == np.float64 and x.shape == shape
            and x.flags.c_contiguous and x.flags.writeable):
        return x  # (already one: the hot paths' case)
    a = np.asarray(x, dtype=np.float64)
    if a.shape != shape:
        a = np.broadcast_to(a, shape)
    return np.require(a, np.float64, ["C", "W"])


def _safe_div(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    out = np.zeros(np.broadcast(num, den).shape)
    np.divide(num, den, out=out, where=np.abs(den) > kernel._TINY_W)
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
        if engine is not None and not kernel.supports(engine):
            raise ParameterError(
                f"engine: the compiled plant step has no fuel model for "
                f"{type(engine).__name__} (WillansEngine and MapEngine have one; another "
                "model's fuel rates can be tabulated into a MapEngine)"
            )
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
        self._gen_source = self._generate
        if p.control.gen_source == "generator":  # (a generator only generates: no assist)
            generator = self._generate & ~pt.can_assist
            self._gen_source = np.where(generator.any(axis=0), generator, self._generate)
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
        # vehicles of one configuration share the compiled step's parameters (``par``)
        per_vehicle = np.concatenate([
            np.asarray(getattr(pt, f.name), dtype=float).reshape(-1, self.size)
            for f in dataclasses.fields(pt) if f.name != "names"
        ])
        if (per_vehicle == per_vehicle[:, :1]).all():  # one configuration (the usual case)
            first, group = np.zeros(1, np.int64), np.zeros(self.size, np.int64)
        else:
            _, first, group = np.unique(per_vehicle.T, axis=0, return_index=True,
                                        return_inverse=True)
        self._group_first = first
        self._group = np.require(group.reshape(-1), np.int64, ["C", "W"])
        self._pars_by_dt: dict[float, np.ndarray] = {}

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
        return self._kinematics(speed_start_mps, speed_end_mps, grade_rad, dt_s,
                                (self.size,))

    def _kinematics(self, speed_start_mps, speed_end_mps, grade_rad, dt_s: float,
                    shape: tuple[int]) -> Kinematics:
        """:meth:`kinematics` over ``shape``: the batch's, or for a plant of one vehicle any
        length (the steps of a trace as vehicles, :meth:`trace_kinematics`)."""
        try:
            v0 = _vec(speed_start_mps, shape)
            v1 = _vec(speed_end_mps, shape)
            grade = _vec(grade_rad, shape)
        except (TypeError, ValueError):
            raise ParameterError(
                f"Plant: speeds [m/s] and grade [rad] must be numbers, or arrays of one per "
                f"vehicle ({shape[0]}), got shapes {np.shape(speed_start_mps)}, "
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
                braking & (gb_in >= idle) & (es_cap.sum(0) > kernel._TINY_W) & (at_crank_w > drag_w)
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
        """The action- and SOC-dependent part of a step, given its :meth:`kinematics`
        (compiled: :mod:`hev_gym.plant.kernel`, the step every caller runs).

        With ``full=False`` (the environments' fast mode) the machine torques, the
        generation curtailed and the audit's loss and road-load terms are ``None``; the fuel,
        battery, regeneration, friction-brake and unmet-demand terms are given.

        For a batch of one configuration (N vehicles), ``kin`` may be the kinematics of R
        vehicles of it, R dividing N (another :class:`Plant`'s): vehicle ``i`` steps on
        ``kin``'s vehicle ``i // (N // R)``, so ``N // R`` actions (and SOCs) are tried on
        each of R steps without computing, copying or tabulating their kinematics again
        (ECMS' candidates). The same holds for :meth:`power_limits`, :meth:`apply_power` and
        :meth:`apply_split`.
        """
        return self._step(kin, soc, ema, gen, dt_s, full, kernel.MODE_EMA_GEN)

    def candidates(
        self,
        kin: Kinematics | StepTable,
        soc: np.ndarray,
        ema: np.ndarray,
        gen: np.ndarray,
        dt_s: float = 1.0,
    ) -> Candidates:
        """Every vehicle's step under each of the same candidate actions (EMA, GEN) =
        ``(ema[i], gen[i])``: what a controller choosing among them compares (ECMS), the
        same numbers as :meth:`apply`'s, bit for bit, in one compiled call that builds none of
        its records. For a batch of one configuration; ``kin`` as :meth:`apply` takes it,
        ``soc`` (N,), ``ema`` and ``gen`` (A,)."""
        if self._group_first.size != 1:
            raise ParameterError("Plant.candidates: for a batch of one configuration, got "
                                 f"{self._group_first.size}")
        if np.ndim(ema) != 1 or np.shape(gen) != np.shape(ema):
            raise ParameterError("Plant.candidates: ema and gen must be 1-D and of one length, "
                                 f"got shapes {np.shape(ema)} and {np.shape(gen)}")
        table, rows = self._table(kin)
        soc = kernel_array(soc, (self.size,))
        ema, gen = (kernel_array(x, np.shape(x)) for x in (ema, gen))
        return candidate_steps(table, self._pars(dt_s)[0], rows, soc, ema, gen,
                               kernel.MODE_EMA_GEN)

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
        table, rows = self._table(kin)
        soc = kernel_array(soc, (self.size,))
        return kernel.power_limits_rows(table, self._pars(dt_s), self._group, rows, soc)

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
        return self._step(kin, soc, machine_power_w, 0.0, dt_s, full, kernel.COMMAND_POWER_W)

    def apply_split(
        self,
        kin: Kinematics,
        soc: np.ndarray,
        fraction: np.ndarray,
        dt_s: float = 1.0,
        full: bool = True,
    ) -> StepResult:
        """:meth:`apply_power` with the command ``fraction`` (0-1, (N,)) of the way from the
        low to the high end of :meth:`power_limits` (``low + fraction * (high - low)``), the
        range computed once."""
        return self._step(kin, soc, fraction, 0.0, dt_s, full, kernel.COMMAND_FRACTION)

    # ------------------------------------------------------------------ the compiled step
    def _pars(self, dt_s: float) -> np.ndarray:
        """The kernel's ``par`` of each configuration group for steps of ``dt_s``."""
        if not dt_s > 0:
            raise ParameterError(f"dt_s must be > 0, got {dt_s!r}")
        pars = self._pars_by_dt.get(dt_s)
        if pars is None:
            pars = np.stack([kernel.pack_par(self, int(j), dt_s) for j in self._group_first])
            self._pars_by_dt[dt_s] = pars
        return pars

    def tabulate(self, kin: Kinematics) -> StepTable:
        """``kin`` (this plant's :meth:`kinematics`, or for a batch of one configuration that
        of fewer vehicles, as :meth:`apply` takes it) as the compiled step's table: for
        kinematics stepped on many times (an ECMS' candidates, step after step), the table
        is built once instead of at every call."""
        return StepTable(self._table(kin)[0])

    def _table(self, kin: Kinematics | StepTable) -> tuple[np.ndarray, np.ndarray]:
        """The kernel's table of ``kin`` and each vehicle's row in it: a row per vehicle, or
        for a batch of one configuration a row per vehicle of ``kin`` when it is one step
        broadcast to the batch or the kinematics of fewer vehicles (:meth:`apply`)."""
        n = self.size
        one_config = self._group_first.size == 1
        if isinstance(kin, StepTable):
            table, rows = kin.rows, len(kin)
        else:
            widths = ({np.shape(f)[-1] if np.ndim(f) else 0 for f in kin}
                      if isinstance(kin, Kinematics) else set())
            if widths == {n} and n > 1 and one_config and all(
                np.asarray(f).strides[-1] == 0 for f in kin
            ):
                kin, widths = Kinematics(*[np.asarray(f)[..., :1] for f in kin]), {1}
            elif widths == {n}:
                return (kernel.kin_table(kin, self.powertrains.present),
                        np.arange(n, dtype=np.int64))
            rows = widths.pop() if len(widths) == 1 else 0
            table = None
        if table is not None and rows == n:
            return table, np.arange(n, dtype=np.int64)
        if not (one_config and rows and n % rows == 0):
            raise ParameterError(
                f"Plant: kin must be this plant's kinematics(...) of {n} vehicles (for a batch "
                f"of one configuration, also of a number of vehicles dividing {n}), or its "
                f"tabulate(...) of as many; got {rows or 'mismatched shapes'}")
        if table is None:
            table = kernel.kin_table(kin, self.powertrains.present[:, :rows])
        return table, np.arange(n, dtype=np.int64) // (n // rows)

    def _step(self, kin, soc, a, b, dt_s, full, mode) -> StepResult:
        shape = (self.size,)
        table, rows = self._table(kin)
        soc, a, b = (kernel_array(x, shape) for x in (soc, a, b))
        out, machines = kernel.step_rows(table, self._pars(dt_s), self._group, rows, soc, a, b,
                                         mode)
        return step_result(out, machines, full, power_command=mode != kernel.MODE_EMA_GEN)

    def trace_kinematics(self, j: int, speed_mps: np.ndarray, grade_rad: np.ndarray,
                         dt_s: float) -> Kinematics:
        """The kinematics of every step of a trace (samples ``speed_mps``, ``grade_rad``) for
        vehicle ``j``'s powertrain: arrays of one per step (the steps as vehicles)."""
        pt = self.powertrains
        one = Plant(BatchedPowertrain(**{  # vehicle j alone; its arrays broadcast over steps
            f.name: (pt.names[j],) if f.name == "names" else getattr(pt, f.name)[..., j:j + 1]
            for f in dataclasses.fields(pt)
        }), self.params, self.engine)
        v = np.asarray(speed_mps, dtype=float)
        grade = np.asarray(grade_rad, dtype=float)
        return one._kinematics(v[:-1], v[1:], 0.5 * (grade[:-1] + grade[1:]), dt_s,
                               (len(v) - 1,))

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


#: the audit's terms a step gives with ``full=False`` too
_LEAN_AUDIT = ("fuel_chemical_j", "battery_terminal_j", "battery_chemical_j", "battery_loss_j",
               "regenerated_j", "engine_braking_j", "friction_brake_j", "unmet_demand_j")


def step_result(out: np.ndarray, machines: np.ndarray, full: bool,
                power_command: bool) -> StepResult:
    """The :class:`StepResult` of the kernel's full steps (``kernel.step_rows``: ``out``
    (O_SIZE, N), ``machines`` (3, K, N)); ``full=False`` leaves out what :meth:`Plant.apply`
    documents; ``power_command``: a step of :meth:`Plant.apply_power` (its
    ``command_limited_w``)."""
    rec = kernel.O_REC
    audit = EnergyAudit(*[
        out[rec + kernel.F_AUDIT + i] if full or f in _LEAN_AUDIT else None
        for i, f in enumerate(EnergyAudit._fields)
    ])
    if power_command:
        limited = out[rec + kernel.F_COMMAND_LIMITED]
    else:
        limited = np.zeros(out.shape[1]) if full else None
    return StepResult(
        soc_next=out[kernel.O_SOC_NEXT],
        fuel_g=out[kernel.O_FUEL_G],
        phase=out[kernel.O_PHASE].astype(np.int64),
        mode=out[kernel.O_MODE].astype(np.int64),
        gear=out[kernel.O_GEAR].astype(np.int64),
        engine_on=out[kernel.O_ENGINE_ON] != 0.0,
        engine_speed_radps=out[rec + kernel.F_ENGINE_SPEED],
        engine_torque_nm=out[rec + kernel.F_ENGINE_TORQUE],
        machine_speed_radps=machines[kernel.MACHINE_SPEED],
        machine_torque_nm=machines[kernel.MACHINE_TORQUE] if full else None,
        machine_power_w=machines[kernel.MACHINE_POWER],
        battery_power_w=out[kernel.O_BATTERY_W],
        wheel_power_w=out[kernel.O_WHEEL_W],
        unmet_w=out[kernel.O_UNMET_W],
        missed=out[kernel.O_MISSED] != 0.0,
        gen_curtailed_w=out[rec + kernel.F_GEN_CURTAILED] if full else None,
        audit=audit,
        command_limited_w=limited,
    )
