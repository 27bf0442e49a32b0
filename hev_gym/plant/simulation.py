"""Running the plant over driving cycles, for one vehicle or a batch, with constant actions.

Every vehicle in a batch may have its own powertrain, cycle, (EMA, GEN) and initial SOC;
each drives its whole cycle in one loop of the compiled plant step (hev_gym.plant.kernel),
the kinematics of each (configuration, cycle) pair computed once.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hev_gym.cycles import Cycle, load_cycle
from hev_gym.errors import ParameterError
from hev_gym.params import as_real_array, check_flag
from hev_gym.plant import kernel
from hev_gym.plant.core import MODE_LETTERS, PHASE_NAMES, EnergyAudit, Plant, PlantParams
from hev_gym.plant.engine import EngineModel
from hev_gym.plant.powertrain import PowertrainSpec, batch_powertrains

#: default initial SOC: the middle of the 0.6–1.0 window, so regeneration and generation
#: can act from the first second (the thesis does not state Appendix A's initial SOC)
DEFAULT_SOC_INIT = 0.8
#: SOC correction: net battery energy is converted to fuel as if an engine at 36 % (about
#: 235 g/kWh, near the diesel's best) had charged it through a machine (0.90) and the
#: converter (0.95): 0.36 * 0.90 * 0.95 = 0.3078, in the spirit of SAE J1711.
SOC_CORRECTION_EFFICIENCY = 0.36 * 0.90 * 0.95


def fuel_g_per_battery_j(lhv_j_per_g: float) -> float:
    """The SOC correction's rate: fuel [g] charged per joule of net battery (chemical) energy
    used, 1 / (SOC_CORRECTION_EFFICIENCY x LHV); a joule stored is credited at it."""
    return 1.0 / (SOC_CORRECTION_EFFICIENCY * lhv_j_per_g)


def soc_corrected_fuel_g(fuel_g: Any, net_battery_j: Any, lhv_j_per_g: float) -> Any:
    """Fuel [g] plus the fuel equivalent of the net battery (chemical) energy used [J] (SAE
    J1711 spirit): energy drawn is charged as fuel at SOC_CORRECTION_EFFICIENCY, energy stored
    is credited at the same rate. Floats or arrays; ``simulate``'s results and the env's
    episode metrics both use it, so the two agree to the bit."""
    return fuel_g + net_battery_j / (SOC_CORRECTION_EFFICIENCY * lhv_j_per_g)


#: |delta SOC| up to this counts as charge-sustaining (fraction of capacity)
CHARGE_SUSTAINING_TOLERANCE = 0.01
#: the most memory the per-step histories of one ``simulate_batch(..., record=True)`` may
#: take (one vehicle over the longest cycle allowed, 10^7 samples, needs about 1.2 GiB)
MAX_HISTORY_BYTES = 4 << 30

HISTORY_FIELDS = (
    "speed_mps",
    "soc",
    "fuel_g",
    "phase",
    "mode",
    "gear",
    "engine_on",
    "engine_speed_radps",
    "engine_torque_nm",
    "battery_power_w",
    "wheel_power_w",
    "unmet_w",
    "friction_brake_w",
    "regenerated_w",
)


@dataclass(frozen=True)
class SimulationResult:
    """Totals of a batch of N runs (arrays of shape (N,)); ``history`` holds per-step
    arrays of shape (T, N) (and ``machine_power_w`` of shape (T, K, N)) when recorded."""

    configs: tuple[str, ...]
    cycles: tuple[str, ...]
    em_kw: np.ndarray
    ema: np.ndarray
    gen: np.ndarray
    duration_s: np.ndarray
    distance_m: np.ndarray
    fuel_g: np.ndarray
    soc_init: np.ndarray
    soc_final: np.ndarray
    soc_min_seen: np.ndarray
    soc_max_seen: np.ndarray
    trace_missed_steps: np.ndarray
    trace_missed_s: np.ndarray
    mode_seconds: np.ndarray  #: (N, len(MODE_LETTERS))
    phase_seconds: np.ndarray  #: (N, len(PHASE_NAMES))
    audit: EnergyAudit  #: each term summed over the run [J]
    params: PlantParams
    history: dict[str, np.ndarray] | None = None

    @property
    def size(self) -> int:
        return len(self.configs)

    @property
    def delta_soc(self) -> np.ndarray:
        """Final minus initial SOC (fraction of capacity; + = charged)."""
        return self.soc_final - self.soc_init

    @property
    def fuel_l_per_100km(self) -> np.ndarray:
        return self.params.fuel.l_per_100km(self.fuel_g, self.distance_m)

    @property
    def soc_corrected_fuel_g(self) -> np.ndarray:
        """Fuel plus the fuel equivalent of the net battery energy used
        (:func:`soc_corrected_fuel_g`)."""
        return soc_corrected_fuel_g(self.fuel_g, self.audit.battery_chemical_j,
                                    self.params.fuel.lhv_j_per_g)

    @property
    def soc_corrected_fuel_l_per_100km(self) -> np.ndarray:
        return self.params.fuel.l_per_100km(self.soc_corrected_fuel_g, self.distance_m)

    @property
    def audit_residual_j(self) -> np.ndarray:
        return self.audit.residual_j()

    @property
    def audit_relative_residual(self) -> np.ndarray:
        return np.abs(self.audit.residual_j()) / np.maximum(self.audit.scale(), 1e-300)

    def record(self, i: int = 0) -> dict[str, Any]:
        """Run ``i`` as a JSON-serialisable dict (the ``hev-gym simulate --json`` object)."""
        p = self.params
        a = {k: float(v[i]) for k, v in self.audit._asdict().items()}
        a["road_load_j"] = float(self.audit.road_load_j[i])
        a["losses_j"] = float(self.audit.losses_j[i])
        a["residual_j"] = float(self.audit_residual_j[i])
        dist = float(self.distance_m[i])
        return _finite_or_none({
            "config": self.configs[i],
            "cycle": self.cycles[i],
            "em_kw": float(self.em_kw[i]),
            "ema": float(self.ema[i]),
            "gen": float(self.gen[i]),
            "duration_s": float(self.duration_s[i]),
            "distance_km": dist / 1e3,
            "fuel_g": float(self.fuel_g[i]),
            "fuel_l": float(p.fuel.litres(self.fuel_g[i])),
            "fuel_l_per_100km": float(self.fuel_l_per_100km[i]),
            "co2_g_per_km": float(p.fuel.co2_g_per_km(self.fuel_g[i], dist)),
            "soc_init": float(self.soc_init[i]),
            "soc_final": float(self.soc_final[i]),
            "delta_soc": float(self.delta_soc[i]),
            "delta_soc_percent": float(100.0 * self.delta_soc[i]),
            "soc_lowest": float(self.soc_min_seen[i]),
            "soc_highest": float(self.soc_max_seen[i]),
            "soc_corrected_fuel_g": float(self.soc_corrected_fuel_g[i]),
            "soc_corrected_fuel_l_per_100km": float(self.soc_corrected_fuel_l_per_100km[i]),
            "soc_correction_efficiency": SOC_CORRECTION_EFFICIENCY,
            "charge_sustaining": bool(abs(self.delta_soc[i]) <= CHARGE_SUSTAINING_TOLERANCE),
            "charge_sustaining_tolerance": CHARGE_SUSTAINING_TOLERANCE,
            "trace_missed_steps": int(self.trace_missed_steps[i]),
            "trace_missed_s": float(self.trace_missed_s[i]),
            "mode_seconds": dict(zip(MODE_LETTERS, self.mode_seconds[i].tolist(), strict=True)),
            "phase_seconds": dict(zip(PHASE_NAMES, self.phase_seconds[i].tolist(), strict=True)),
            "energy_j": a,
        })


def _finite_or_none(record: dict[str, Any]) -> dict[str, Any]:
    """Per-distance figures of a run without distance are NaN; JSON has no NaN: None."""
    return {
        k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in record.items()
    }


def _as_batch(value: Any, n: int, name: str, low: float, high: float) -> np.ndarray:
    arr = as_real_array(value, name, ParameterError)
    try:
        arr = np.broadcast_to(arr, (n,)).copy()
    except ValueError:
        raise ParameterError(
            f"{name}: expected a number or {n} numbers, got shape {arr.shape}"
        ) from None
    if not np.all(np.isfinite(arr)) or np.any(arr < low) or np.any(arr > high):
        raise ParameterError(f"{name} must lie in [{low}, {high}], got {value!r}")
    return arr


def _first_of_each(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(first, which)`` for a 1-D array of keys: the index of each distinct key's first
    element, in order of appearance, and for every element the position of its key in
    ``first``."""
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return first[order], rank[inverse.reshape(-1)]


def simulate_batch(
    plant: Plant,
    cycles: Cycle | Sequence[Cycle],
    ema: float | Sequence[float] = 0.0,
    gen: float | Sequence[float] = 0.0,
    soc_init: float | Sequence[float] = DEFAULT_SOC_INIT,
    record: bool = False,
) -> SimulationResult:
    """Drive every vehicle of ``plant`` over its cycle with constant (EMA, GEN).

    :param cycles: one cycle for all, or one per vehicle (lengths may differ).
    :param ema, gen: constant actions in [0, 1], scalars or one per vehicle.
    :param soc_init: initial SOC, inside the battery's window.
    :param record: keep per-step histories (memory: T x N x ~15 floats, at most
        :data:`MAX_HISTORY_BYTES`: a larger batch is refused before anything is computed;
        after a cycle's end its vehicle's SOC is held and the other fields are zero).

    Each configuration's kinematics are computed once per cycle (numpy), and every vehicle
    then drives its whole cycle in one loop of the compiled plant step
    (:func:`hev_gym.plant.kernel.run_cycles`: on numba's thread count, pieces of the batch
    taken in turn; steps that write only the energy audit unless ``record``).
    """
    n = plant.size
    if isinstance(cycles, Cycle):
        cycles = [cycles] * n
    cycles = list(cycles)
    if len(cycles) == 1 and n > 1:
        cycles = cycles * n
    if len(cycles) != n:
        raise ParameterError(f"got {len(cycles)} cycles for {n} vehicles")
    bat = plant.params.battery
    record = check_flag("record", record)
    ema = _as_batch(ema, n, "ema", 0.0, 1.0)
    gen = _as_batch(gen, n, "gen", 0.0, 1.0)
    soc0 = _as_batch(soc_init, n, "soc_init", bat.soc_min, bat.soc_max)

    # each distinct cycle once (a batch usually drives a few cycles), in order of appearance
    ids = np.array([id(c) for c in cycles], dtype=np.uint64)
    first, which = _first_of_each(ids)
    unique = [cycles[j] for j in first]
    unique_steps = np.array([len(c.speed_mps) - 1 for c in unique])
    steps = unique_steps[which]
    t_max = int(steps.max())
    if record:  # (H_ROWS rows, a machine power per slot and the speed, per step and vehicle)
        need = (kernel.H_ROWS + plant.powertrains.present.shape[0] + 1) * t_max * n * 8
        if need > MAX_HISTORY_BYTES:
            raise ParameterError(
                f"record=True for {n} vehicles over {t_max} steps would keep "
                f"{need / 2**30:.1f} GiB of per-step histories, more than the "
                f"{MAX_HISTORY_BYTES / 2**30:g} GiB allowed; record fewer vehicles or shorter "
                "cycles, or pass record=False (the totals need no history)")
    dts = {float(c.time_s[1] - c.time_s[0]) if len(c.time_s) > 1 else 1.0 for c in unique}
    if len(dts) != 1:
        raise ParameterError(f"all cycles in a batch need the same time step, got {sorted(dts)}")
    dt = dts.pop()
    # mean speed of every step of each distinct cycle, zero after its end: (T, cycles)
    unique_mean = np.zeros((t_max, len(unique)))
    for u, c in enumerate(unique):
        unique_mean[: unique_steps[u], u] = 0.5 * (c.speed_mps[:-1] + c.speed_mps[1:])

    # the kinematics of each (configuration, cycle) pair once, as rows of one table: the
    # pair's first vehicle's, which every vehicle of the pair starts its cycle at
    pair_first, pair = _first_of_each(plant._group * len(unique) + which)
    tables = []
    pair_row0 = np.zeros(len(pair_first), dtype=np.int64)
    rows = 0
    for k, j in enumerate(pair_first):
        pair_row0[k] = rows
        if steps[j] > 0:
            c = cycles[j]
            kn = plant.trace_kinematics(j, c.speed_mps, c.grade_rad, dt)
            tables.append(kernel.kin_table(kn, plant.powertrains.present[:, j:j + 1]))
            rows += int(steps[j])
    row0 = pair_row0[pair]
    kin = (np.concatenate(tables) if tables
           else np.zeros((1, kernel.K_M + len(kernel.M_FIELDS) * kernel.EM_SLOTS)))
    totals, hist_k, hist_m = kernel.run_cycles(
        kin, plant._pars(dt), plant._group, row0, steps.astype(np.int64), soc0, ema, gen,
        kernel.MODE_EMA_GEN, record,
    )
    distance = (unique_mean.sum(axis=0) * dt)[which]
    missed_steps = totals[:, kernel.T_MISSED].astype(np.int64)
    hist = None
    if record:
        hist = {"speed_mps": unique_mean[:, which]}
        for f, h in (("soc", kernel.H_SOC), ("fuel_g", kernel.H_FUEL_G),
                     ("phase", kernel.H_PHASE), ("mode", kernel.H_MODE),
                     ("gear", kernel.H_GEAR), ("engine_on", kernel.H_ENGINE_ON),
                     ("engine_speed_radps", kernel.H_ENGINE_SPEED),
                     ("engine_torque_nm", kernel.H_ENGINE_TORQUE),
                     ("battery_power_w", kernel.H_BATTERY_W),
                     ("wheel_power_w", kernel.H_WHEEL_W), ("unmet_w", kernel.H_UNMET_W),
                     ("friction_brake_w", kernel.H_FRICTION_W),
                     ("regenerated_w", kernel.H_REGENERATED_W)):
            hist[f] = hist_k[h]
        hist["machine_power_w"] = hist_m
    soc = totals[:, kernel.T_SOC_FINAL]
    soc_lo = totals[:, kernel.T_SOC_LO]
    soc_hi = totals[:, kernel.T_SOC_HI]
    fuel = totals[:, kernel.T_FUEL_G]
    mode_s = totals[:, kernel.T_MODE:kernel.T_MODE + len(MODE_LETTERS)]
    phase_s = totals[:, kernel.T_PHASE:kernel.T_PHASE + len(PHASE_NAMES)]
    audit = EnergyAudit(*totals[:, kernel.T_AUDIT:kernel.T_AUDIT + len(EnergyAudit._fields)].T)

    return SimulationResult(
        configs=plant.powertrains.names,
        cycles=tuple(c.name for c in cycles),
        em_kw=plant.powertrains.em_kw,
        ema=ema,
        gen=gen,
        duration_s=steps * dt,
        distance_m=distance,
        fuel_g=fuel,
        soc_init=soc0,
        soc_final=soc,
        soc_min_seen=soc_lo,
        soc_max_seen=soc_hi,
        trace_missed_steps=missed_steps,
        trace_missed_s=missed_steps * dt,
        mode_seconds=mode_s,
        phase_seconds=phase_s,
        audit=audit,
        params=plant.params,
        history=hist,
    )


def simulate(
    config: str | PowertrainSpec = "C-3",
    cycle: str | Cycle = "NEDC",
    em_kw: float = 16.0,
    ema: float = 0.0,
    gen: float = 0.0,
    soc_init: float = DEFAULT_SOC_INIT,
    params: PlantParams | None = None,
    engine: EngineModel | None = None,
    record: bool = False,
) -> dict[str, Any]:
    """One vehicle over one cycle with constant (EMA, GEN); returns :meth:`SimulationResult.record`
    (plus ``history`` when ``record``)."""
    cyc = cycle if isinstance(cycle, Cycle) else load_cycle(cycle)
    plant = Plant(batch_powertrains([config], em_kw), params, engine)
    res = simulate_batch(plant, [cyc], ema, gen, soc_init, record=record)
    out = res.record(0)
    if record and res.history is not None:
        out["history"] = {k: v[:, 0] if v.ndim == 2 else v[:, :, 0] for k, v in res.history.items()}
    return out
