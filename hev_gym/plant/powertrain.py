"""Declarative powertrain specifications (thesis Fig. 2.23, §6.3; docs/model.md, "Machines and
where they sit") and their batched, array form.

A powertrain is data: which electric machines it has, where each sits in the driveline, and
what each may do. The plant has one code path for all of them; positions and roles decide
the kinematics and which phases a machine takes part in:

=================  ====================================================  =============  ======
position           machine speed                                         axle / side    regen
=================  ====================================================  =============  =======
``crank``          engine speed x ratio (engine side of the clutch)      front, engine  limited
``engine_geared``  engine speed x ratio (ratio 0.5: the thesis' R_g = 2)  front, engine  limited
``gearbox_input``  gearbox input (clutch-gearbox) speed x ratio          front, wheel   yes
``gearbox_output`` wheel speed x final drive x ratio (front driveshaft)  front, wheel   yes
``rear_axle``      wheel speed x ratio (ratio 5: the 5:1 reduction)       rear, wheel    yes
=================  ====================================================  =============  =======

Roles: ``motor_generator`` machines assist (EMA), regenerate and generate (GEN);
``generator`` machines (the series-parallel configurations' generators) only generate.

Machines on the engine side of the clutch turn with the engine: they can charge at
standstill with the engine idling (the clutch open); to drive or brake the wheels the clutch
must be closed, so they turn the engine with them. Driving alone they motor the unfuelled
engine (and must cover its drag); braking, the engine's drag takes its part first ("limited"
regeneration); otherwise they assist a running engine. Where the thesis' text contradicts
itself on which positions can charge at idle, this physics decides.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from hev_gym.errors import ConfigError, ParameterError, one_line, said_of
from hev_gym.params import (
    EM_KW_RANGE,
    as_real_array,
    check_bool,
    check_fraction,
    check_non_negative,
    check_plausible,
    check_positive,
    comma_list,
    field_names,
    from_mapping,
    read_toml,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

POSITIONS = ("crank", "engine_geared", "gearbox_input", "gearbox_output", "rear_axle")
ROLES = ("motor_generator", "generator")
DEFAULT_SPEED_RATIO = {
    "crank": 1.0,
    "engine_geared": 0.5,
    "gearbox_input": 1.0,
    "gearbox_output": 1.0,
    "rear_axle": 5.0,
}
ENGINE_SIDE_POSITIONS = ("crank", "engine_geared")
#: integer codes of the positions in the batched arrays
POS_CODE = {name: i for i, name in enumerate(POSITIONS)}
MAX_MACHINES = 2
#: thesis' machine ratings [kW] (Table 6.5)
THESIS_EM_KW = (8.0, 12.0, 16.0)


@dataclass(frozen=True)
class MachineSpec:
    """One electric machine of a powertrain.

    ``rated_power_kw`` of ``None`` takes the rating chosen when the powertrain is built
    (the thesis varies it: 8 / 12 / 16 kW); rated torque = rated power / base speed.
    """

    position: str
    role: str = "motor_generator"
    name: str = "EM"
    speed_ratio: float | None = None  #: machine speed / reference shaft speed (see table)
    rated_power_kw: float | None = None
    base_speed_radps: float = 100.0  #: omega_r (Table 6.5)
    max_speed_radps: float = 600.0  #: omega_p, end of the constant-power region
    efficiency: float = 0.90  #: eta_e, motoring and generating (thesis range 0.85–0.95)
    rotor_inertia_kgm2: float = 0.03

    def __post_init__(self) -> None:
        where = f"machine {self.name!r}"
        if self.position not in POSITIONS:
            raise ConfigError(
                f"{where}: unknown position {self.position!r}; valid: {', '.join(POSITIONS)}"
            )
        if self.role not in ROLES:
            raise ConfigError(f"{where}: unknown role {self.role!r}; valid: {', '.join(ROLES)}")
        if self.speed_ratio is None:
            object.__setattr__(self, "speed_ratio", DEFAULT_SPEED_RATIO[self.position])
        check_positive(
            where,
            speed_ratio=self.speed_ratio,
            base_speed_radps=self.base_speed_radps,
            max_speed_radps=self.max_speed_radps,
        )
        if self.rated_power_kw is not None:
            check_positive(where, rated_power_kw=self.rated_power_kw)
        if self.max_speed_radps < self.base_speed_radps:
            raise ParameterError(f"{where}: max_speed_radps must be >= base_speed_radps")
        check_fraction(where, open_low=True, efficiency=self.efficiency)
        check_non_negative(where, rotor_inertia_kgm2=self.rotor_inertia_kgm2)
        check_plausible("machine", self, where)

    @property
    def engine_side(self) -> bool:
        """True when the machine turns with the engine (engine side of the clutch)."""
        return self.position in ENGINE_SIDE_POSITIONS

    @property
    def can_assist(self) -> bool:
        return self.role == "motor_generator"

    @property
    def can_regenerate(self) -> bool:
        return self.role == "motor_generator"

    @property
    def axle(self) -> str:
        return "rear" if self.position == "rear_axle" else "front"


@dataclass(frozen=True)
class ThesisColumns:
    """The ``[thesis]`` table of a powertrain file: its static columns of the thesis' Table
    6.8, scores kept for the merit function (the plant does not read them): points, never
    negative; charging at idle is a yes or no, at most one point."""

    regen_capability: float = 0.0
    charge_at_idle: float = 0.0
    adaptation_points: float = 0.0

    def __post_init__(self) -> None:
        where = "[thesis]"
        check_non_negative(where, regen_capability=self.regen_capability,
                           adaptation_points=self.adaptation_points)
        check_fraction(where, charge_at_idle=self.charge_at_idle)


def _check_thesis(thesis: Mapping[str, Any], where: str) -> None:
    """Refuse a ``[thesis]`` table (:class:`ThesisColumns`) of the powertrain ``where``
    names, every message naming it (the range checks name only the table)."""
    try:
        from_mapping(ThesisColumns, thesis, f"{where} [thesis]")
    except ParameterError as exc:
        raise ParameterError(said_of(where, exc, " ")) from None


@dataclass(frozen=True)
class PowertrainSpec:
    """A powertrain: the conventional van's engine and gearbox plus these machines."""

    name: str
    description: str = ""
    machines: tuple[MachineSpec, ...] = ()
    battery_mass_kg: float | None = None  #: default 200 kg for hybrids, 0 without machines
    engine_stop_at_standstill: bool | None = None  #: default True for hybrids (§6.4.2)
    thesis: Mapping[str, Any] = field(default_factory=dict)  #: Table 6.8 static columns

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError("powertrain name must be a non-empty string")
        machines = tuple(self.machines)
        object.__setattr__(self, "machines", machines)
        if len(machines) > MAX_MACHINES:
            raise ConfigError(
                f"powertrain {self.name!r}: at most {MAX_MACHINES} machines are supported, "
                f"got {len(machines)}"
            )
        names = [m.name for m in machines]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:  # results and listings name the machines
            raise ConfigError(f"powertrain {self.name!r}: machine names must differ, got "
                              f"{', '.join(map(repr, twice))} more than once")
        if self.battery_mass_kg is None:
            object.__setattr__(self, "battery_mass_kg", 200.0 if machines else 0.0)
        check_non_negative(f"powertrain {self.name!r}", battery_mass_kg=self.battery_mass_kg)
        if self.engine_stop_at_standstill is None:
            object.__setattr__(self, "engine_stop_at_standstill", bool(machines))
        check_bool(
            f"powertrain {self.name!r}", engine_stop_at_standstill=self.engine_stop_at_standstill
        )
        if not isinstance(self.thesis, Mapping):
            raise ConfigError(f"powertrain {self.name!r}: thesis must be a mapping of "
                              f"{', '.join(field_names(ThesisColumns))}, got "
                              f"{type(self.thesis).__name__}")
        _check_thesis(self.thesis, f"powertrain {self.name!r}")

    @property
    def is_hybrid(self) -> bool:
        return bool(self.machines)

    @property
    def charges_at_idle(self) -> bool:
        """Physics: only a machine on the engine side of the open clutch can charge at idle."""
        return any(m.engine_side for m in self.machines)

    @property
    def regen_axles(self) -> tuple[str, ...]:
        return tuple(sorted({m.axle for m in self.machines if m.can_regenerate}))


def spec_from_mapping(data: Mapping[str, Any], where: str = "powertrain") -> PowertrainSpec:
    """Build a :class:`PowertrainSpec` from a parsed TOML/JSON table (unknown keys are errors).

    Machines are given as an array of tables under ``machine``.
    """
    data = dict(data)
    # the file spells the machines [[machine]]; the dataclass field is `machines`
    valid = ["machine" if k == "machines" else k for k in field_names(PowertrainSpec)]
    unknown = sorted(set(data) - set(valid))
    if unknown:
        hint = " (machines are given as [[machine]] tables)" if "machines" in unknown else ""
        raise ConfigError(
            f"{where}: unknown key(s) {', '.join(unknown)}{hint}; valid: {', '.join(valid)}"
        )
    machines_data = data.pop("machine", [])
    if not isinstance(machines_data, list):
        raise ConfigError(f"{where}: 'machine' must be an array of tables ([[machine]])")
    machines = []
    for i, m in enumerate(machines_data):
        here = f"{where} machine {i + 1}"
        if not isinstance(m, Mapping) or "position" not in m:
            raise ConfigError(f"{here}: 'position' is required; valid: {', '.join(POSITIONS)}")
        try:
            machines.append(from_mapping(MachineSpec, m, here))
        except (ConfigError, ParameterError) as exc:  # (the table's own checks name it)
            raise type(exc)(said_of(here, exc)) from None
    if "name" not in data:
        raise ConfigError(f"{where}: 'name' is required")
    _check_thesis(data.get("thesis", {}), where)
    return from_mapping(PowertrainSpec, {**data, "machines": tuple(machines)}, where)


def load_spec_file(path: str | Path) -> PowertrainSpec:
    """Read a powertrain specification from a TOML file."""
    data = read_toml(path, "powertrain file", ConfigError)
    spec = spec_from_mapping(data, where=str(path))
    builtin = {n.upper(): s for n, s in _builtins().items()}.get(spec.name.upper())
    if builtin is not None and builtin != spec:  # results would be reported as the built-in's
        raise ConfigError(f"{path}: name = {spec.name!r} is a built-in configuration's, but "
                          "this file describes another powertrain; give it a name of its own")
    return spec


def _builtin_specs() -> dict[str, PowertrainSpec]:
    specs = {}
    for entry in sorted(resources.files("hev_gym.configs").iterdir(), key=lambda p: p.name):
        if entry.name.endswith(".toml"):
            data = tomllib.loads(entry.read_text(encoding="utf-8"))
            spec = spec_from_mapping(data, where=f"built-in {entry.name}")
            specs[spec.name] = spec
    return specs


_BUILTIN: dict[str, PowertrainSpec] | None = None
#: the thesis' order (Appendix A), the conventional van first
CONFIG_ORDER = ("CONV", "P-1", "P-2", "P-3", "P-4", "SP-1", "SP-2", "SP-3", "C-1", "C-2", "C-3")


def list_configs() -> list[str]:
    """Names of the built-in powertrains, conventional van first, then the thesis' order."""
    names = list(_builtins())
    return sorted(names, key=lambda n: (CONFIG_ORDER.index(n) if n in CONFIG_ORDER else 99, n))


def _builtins() -> dict[str, PowertrainSpec]:
    global _BUILTIN
    if _BUILTIN is None:
        _BUILTIN = _builtin_specs()
    return _BUILTIN


def get_config(name_or_path: str | Path | PowertrainSpec) -> PowertrainSpec:
    """A built-in powertrain by name (case-insensitive) or a user's TOML file by path."""
    if isinstance(name_or_path, PowertrainSpec):
        return name_or_path
    text = str(name_or_path)
    if text.lower().endswith(".toml"):
        return load_spec_file(text)
    by_upper = {n.upper(): s for n, s in _builtins().items()}
    spec = by_upper.get(text.upper())
    if spec is None:
        raise ConfigError(
            f"unknown configuration {text!r}; valid: {', '.join(list_configs())} "
            "(or a path to a .toml powertrain file)"
        )
    return spec


def config_names(configs: str | Sequence[str | Path | PowertrainSpec],
                 example: str = "C-3,P-4") -> list[str]:
    """A command's ``--configs``: comma-separated, or a sequence of names, paths or specs, as
    the distinct powertrain names in their order (each looked up: :func:`get_config`); a
    ParameterError, with ``example``, if none is given."""
    given = comma_list(configs) if isinstance(configs, str) else list(configs)
    names = list(dict.fromkeys(get_config(c).name for c in given if c))
    if not names:
        raise ParameterError(f"no configuration given (e.g. --configs {example})")
    return names


@dataclass(frozen=True)
class BatchedPowertrain:
    """N powertrains as arrays, so one plant step advances them all.

    Machine arrays have shape (MAX_MACHINES, N); an absent machine has ``present`` False and
    zero torque. Build with :func:`batch_powertrains`.
    """

    names: tuple[str, ...]
    em_kw: np.ndarray  #: (N,) nominal rating the machines were built with
    extra_mass_kg: np.ndarray  #: (N,) battery pack
    engine_stop: np.ndarray  #: (N,) bool: engine off at standstill unless charging at idle
    present: np.ndarray  #: (K, N) bool; K = the most machines any powertrain of the batch has
    position: np.ndarray  #: (K, N) int, codes of POSITIONS
    can_assist: np.ndarray  #: (K, N) bool
    can_regen: np.ndarray  #: (K, N) bool
    can_generate: np.ndarray  #: (K, N) bool
    engine_side: np.ndarray  #: (K, N) bool
    speed_ratio: np.ndarray  #: (K, N)
    rated_power_w: np.ndarray  #: (K, N)
    rated_torque_nm: np.ndarray  #: (K, N)
    base_speed_radps: np.ndarray  #: (K, N)
    max_speed_radps: np.ndarray  #: (K, N)
    efficiency: np.ndarray  #: (K, N)
    rotor_inertia_kgm2: np.ndarray  #: (K, N)

    @property
    def size(self) -> int:
        return len(self.names)

    @property
    def is_hybrid(self) -> np.ndarray:
        return self.present.any(axis=0)


#: the smallest and the largest machine rating [kW] accepted, as a powertrain file's
#: rated_power_kw (:data:`hev_gym.params.EM_KW_RANGE`)
MIN_EM_KW, MAX_EM_KW = EM_KW_RANGE


def _resolved(specs: Sequence[PowertrainSpec | str]) -> list[PowertrainSpec]:
    """:func:`get_config` of each item, each distinct object looked up once (a batch is
    mostly one powertrain many times over: a cycle's steps as vehicles)."""
    found: dict[int, PowertrainSpec] = {}  # by id: the items live as long as the call
    out = []
    for s in specs:
        spec = found.get(id(s))
        if spec is None:
            spec = found[id(s)] = get_config(s)
        out.append(spec)
    return out


def check_em_kw(name: str, value: Any) -> float:
    """``value`` as a machine rating [kW]: a number in [:data:`MIN_EM_KW`,
    :data:`MAX_EM_KW`]; anything else is a ParameterError naming ``name`` (the option or
    argument it came from). Every ``em_kw`` of the package is checked here."""
    if (isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating))
            or not MIN_EM_KW <= value <= MAX_EM_KW):  # (NaN fails it too)
        raise ParameterError(f"{name} must be a number in [{MIN_EM_KW:g}, {MAX_EM_KW:g}] kW "
                             f"(a road vehicle's electric machine), got {value!r}")
    return float(value)


def batch_powertrains(
    specs: Sequence[PowertrainSpec | str], em_kw: float | Sequence[float] = 16.0
) -> BatchedPowertrain:
    """Stack powertrains (names, paths or specs) with machine ratings ``em_kw`` [kW]
    (one value for all, or one per powertrain) into a :class:`BatchedPowertrain`."""
    specs = _resolved(specs)
    n = len(specs)
    if n == 0:
        raise ParameterError("batch_powertrains needs at least one powertrain")
    try:  # (real numbers only, as the env takes them: not "16", True or 16 + 0j)
        kw = np.broadcast_to(as_real_array(em_kw), (n,)).copy()
    except ValueError:
        count = "a number" if n == 1 else f"one number or {n} (one per powertrain)"
        raise ParameterError(f"em_kw must be {count} in [{MIN_EM_KW:g}, {MAX_EM_KW:g}] kW, "
                             f"got {one_line(em_kw)}") from None
    for value in dict.fromkeys(kw.tolist()):  # each distinct rating once, in order
        check_em_kw("em_kw", value)
    columns: dict[int, list[int]] = {}  # the vehicles of each distinct spec
    for j, spec in enumerate(specs):
        columns.setdefault(id(spec), []).append(j)
    distinct = [specs[cols[0]] for cols in columns.values()]
    k = max(1, max(len(s.machines) for s in distinct))  # rows only for machines that exist
    shape = (k, n)
    present = np.zeros(shape, bool)
    position = np.zeros(shape, int)
    flags = {name: np.zeros(shape, bool) for name in ("assist", "regen", "gen", "engine_side")}
    ratio = np.ones(shape)
    power = np.zeros(shape)
    base = np.full(shape, 100.0)
    vmax = np.full(shape, 600.0)
    eff = np.ones(shape)
    inertia = np.zeros(shape)
    for spec, cols in zip(distinct, columns.values(), strict=True):
        j = np.array(cols)
        for i, m in enumerate(spec.machines):
            present[i, j] = True
            position[i, j] = POS_CODE[m.position]
            flags["assist"][i, j] = m.can_assist
            flags["regen"][i, j] = m.can_regenerate
            flags["gen"][i, j] = True
            flags["engine_side"][i, j] = m.engine_side
            ratio[i, j] = m.speed_ratio
            power[i, j] = 1e3 * (m.rated_power_kw if m.rated_power_kw is not None else kw[j])
            base[i, j] = m.base_speed_radps
            vmax[i, j] = m.max_speed_radps
            eff[i, j] = m.efficiency
            inertia[i, j] = m.rotor_inertia_kgm2
    return BatchedPowertrain(
        names=tuple(s.name for s in specs),
        em_kw=kw,
        extra_mass_kg=np.array([s.battery_mass_kg for s in specs], float),
        engine_stop=np.array([s.engine_stop_at_standstill for s in specs], bool),
        present=present,
        position=position,
        can_assist=flags["assist"],
        can_regen=flags["regen"],
        can_generate=flags["gen"],
        engine_side=flags["engine_side"],
        speed_ratio=ratio,
        rated_power_w=power,
        rated_torque_nm=power / base,
        base_speed_radps=base,
        max_speed_radps=vmax,
        efficiency=eff,
        rotor_inertia_kgm2=inertia,
    )
