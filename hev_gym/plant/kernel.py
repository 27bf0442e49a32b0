"""The plant step, compiled (numba): the one implementation every caller runs.

The quasi-static step of docs/model.md (phases, the (EMA, GEN) gating, the power-split
command, engine, fuel, power flow through the driveline, battery, modes, energy audit) for
one vehicle on one row of a table of precomputed kinematics: everything the trace implies
(phase flags, wheel power, shaft speeds, envelopes, regeneration shares; numpy,
:meth:`hev_gym.plant.core.Plant.kinematics`) is a row, and what is left per step -- the
action's effect on machines, engine, fuel and battery -- is a few dozen floating-point
operations with branches, well under a microsecond per vehicle. The same step functions
(:func:`_step_one` for (EMA, GEN), :func:`_step_power_one` for a machine power command, both
ending in :func:`_finish`) serve

* the environments' lean steps: the one-vehicle entry points (:func:`step_one`,
  :func:`step_power_one`, :func:`step_split_one`, :func:`step_share_one`,
  :func:`step_ecms_one`, :func:`ecms_command_one`, :func:`power_limits_one`) and the batch
  loop (:func:`run_batch`, ``CycleStepper.step_lean``);
* full steps (``level`` FULL: :func:`_finish` also writes the step's record, ``F_*``: engine
  speed and torque, generation curtailed, command limited, every term of the energy audit,
  and the machine torques): :func:`step_rows` (``Plant.apply`` / ``apply_power`` /
  ``apply_split``, ``CycleStepper.step*``), :func:`run_cycles` with histories and
  :func:`power_limits_rows`; and steps that write only the energy audit (AUDIT):
  :func:`run_cycles`' totals (``simulate_batch``: whole cycles with constant actions). These
  give every vehicle its own ``par`` (``pars[group[i]]``), so a batch may mix
  configurations.

Everything is passed as two plain float64 arrays, whatever the configuration or cycles (numba
compiles each function once -- cached on disk -- and a call costs more with each array
argument): ``kin`` and ``par``, whose row blocks (``P_*``) hold the rest (:func:`_views`):

* ``kin`` (rows, K_M + 6 EM_SLOTS): one row per step of the table (columns ``K_*``; the
  machine fields per slot from column ``K_M``, ``M_*`` blocks of EM_SLOTS; :func:`kin_table`);
* ``slot`` (S_ROWS, EM_SLOTS): the configuration's machine slots (efficiency, rating, role
  flags);
* ``c``: scalar constants (``C_*``: battery, gearbox, control switches, engine);
* ``rec`` (row ``P_REC``): the record of the last full step (``F_*``);
* ``rint`` (3, L): SOC, open-circuit voltage and resistance of the rint battery;
* ``emap`` (1 + speeds, 1 + torques): a map engine's fuel map, axes in row and column 0;
* ``work`` (W_ROWS, EM_SLOTS): scratch; row ``W_M`` holds the step's machine shaft powers
  afterwards.

Every powertrain has the EM_SLOTS slots of the generalised model, those it has no machine in
absent (as an absent machine of a mixed batch is: zero, efficiency 1), so that the loops over
the slots have a length the compiler knows and unrolls (``benchmarks/bench_plant.py``
measures the step). Outputs give the batch's own machines (``C_NK``).

The Willans engine and map engines are compiled (:func:`_fuel_gps`); the plant refuses other
engine models. Python's ``min``/``max`` of two floats are written as the comparisons they
make (``_min``, ``_max``) and the rint table is interpolated as ``np.interp`` does. Compiled
without numba's reference counting (``_nrt=False``: nothing here allocates), which would
otherwise cost more than the arithmetic. ``NUMBA_DISABLE_JIT=1`` runs it all as Python.
"""

from __future__ import annotations

import os
import statistics
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numba
import numpy as np
from numba import njit, prange

from hev_gym.plant import commands
from hev_gym.plant.engine import MapEngine, WillansEngine

# --- codes the plant's results carry (docs/model.md, "Phases and the (EMA, GEN) action")
STANDSTILL, BRAKING, ACCELERATING, CRUISING = 0, 1, 2, 3
PHASE_NAMES = ("standstill", "braking", "accelerating", "cruising")
#: thesis mode letters (Fig. 6.16): O engine off, I engine idle, M motor only, E engine only,
#: A dual powered, R regenerative braking, G charging (while driving, or at idle)
MODE_LETTERS = "OIMEARG"
MODE_O, MODE_I, MODE_M, MODE_E, MODE_A, MODE_R, MODE_G = range(7)
_TINY_W = 1e-9  # powers below this are "nothing" (avoids 0/0 in shares)
#: what EMA is a fraction of while accelerating (ControlParams.ema_reference, docs/model.md
#: "What EMA is a fraction of")
EMA_REFERENCES = ("wheel", "crank", "envelope", "wheel-engine-on", "rated-both")
#: the generalised model's electric-machine slots, EM1 and EM2 (eq. 6.16 / 6.30: T_m1, T_m2),
#: each of the configuration's rating (Table 6.5): what "rated-both" counts, and the slots
#: of every powertrain in the kernel's arrays (powertrain.MAX_MACHINES machines at most)
EM_SLOTS = 2

# --- kinematics table columns (flags as 0.0 / 1.0)
(K_BRAKING, K_TRACTION, K_ACCELERATING, K_CRUISING, K_STANDSTILL, K_WHEEL_W, K_ES_SPEED,
 K_SLIP, K_DRAG_W, K_ENGINE_MAX_W, K_ES_ENGAGED, K_ROAD_INERTIA_W, K_ROAD_AERO_W,
 K_ROAD_ROLLING_W, K_ROAD_GRADE_W, K_GEAR) = range(16)
K_M = 16  #: first machine column; blocks of EM_SLOTS per M_* field
M_PMAX, M_ETA_PATH, M_CAP_WS, M_CAP_ES, M_REGEN, M_SPEED = range(6)
KIN_FIELDS = (  # Kinematics fields behind the columns, in order (K_GEAR: gear while moving)
    "braking", "traction", "accelerating", "cruising", "standstill", "wheel_w",
    "es_speed_radps", "slip", "drag_w", "engine_max_w", "es_engaged", "road_inertia_w",
    "road_aero_w", "road_rolling_w", "road_grade_w",
)
#: (M_SPEED: the machine's shaft speed, zero for an absent slot)
M_FIELDS = ("m_pmax_w", "eta_path", "assist_cap_ws_w", "assist_cap_es_w", "regen_mech_w",
            "m_speed_radps")

# --- machine slot rows
# (S_GENERATE: can generate; S_GEN_SOURCE: GEN draws from it while cruising,
# ControlParams.gen_source)
(S_PRESENT, S_EFF, S_RATED, S_ES, S_GBIN, S_GBOUT, S_REAR, S_ASSIST, S_GENERATE,
 S_IDLE_CHARGER, S_GEN_SOURCE) = range(11)
S_ROWS = 11

# --- scalar constants
(C_DT, C_SOC_MIN, C_SOC_MAX, C_CAPACITY_J, C_CAPACITY_AS, C_ETA_C, C_IDEAL, C_ENGINE_STOP,
 C_CHARGE_AT_IDLE, C_IDLES_BRAKING, C_ETA_GB, C_ETA_FD, C_ETA_RD, C_IDLE_RADPS,
 C_IDLE_ENGINE_MAX_W, C_ENGINE_KIND,
 # Willans engine (C_ENGINE_KIND 0)
 C_W_LO, C_W_HI, C_W_INV_REF_W, C_W_INV_REF_T, C_W_PEAK, C_W_A1, C_W_A2, C_W_C0, C_W_B0,
 C_W_B1, C_W_B2, C_W_G00, C_W_G10, C_W_G20, C_W_G01, C_W_G11, C_W_G02, C_W_K,
 # map engine (C_ENGINE_KIND 1): clamps of speed and torque
 C_MAP_W_LO, C_MAP_W_HI, C_MAP_T_LO, C_MAP_T_HI,
 # the layout of ``par``: machines of the batch (the slots the outputs give), rint table
 # length, fuel map size
 C_NK, C_RINT_LEN, C_MAP_ROWS, C_MAP_COLS,
 # the fuel's lower heating value [J/g] (the equivalence-factor command's ECMS)
 C_LHV,
 # ControlParams.ema_reference, as its index in EMA_REFERENCES
 C_EMA_REF) = range(44)
C_SIZE = 44
EMA_WHEEL, EMA_CRANK, EMA_ENVELOPE, EMA_ENGINE_ON, EMA_RATED_BOTH = range(5)
ENGINE_WILLANS, ENGINE_MAP = 0, 1

# --- scratch rows (W_TORQUE: the machine torques of a full step)
(W_M, W_ASSIST, W_GEN, W_TMP, W_SPARE, W_NOGEN, W_OUT, W_EXTRA, W_CAP1, W_CAP2,
 W_ABSORB, W_ZERO, W_TORQUE) = range(13)
W_ROWS = 13

# --- the full step's record (row P_REC of ``par``, written as a step's ``level`` asks):
# engine speed and torque, the generation asked but not given, the part of a power command
# cut to the step's limits, then the terms of EnergyAudit in its order
F_ENGINE_SPEED, F_ENGINE_TORQUE, F_GEN_CURTAILED, F_COMMAND_LIMITED = range(4)
F_AUDIT = 4
(A_FUEL_CHEMICAL, A_ENGINE_OUTPUT, A_ENGINE_LOSS, A_MACHINE_MECH, A_MACHINE_ELEC,
 A_MACHINE_LOSS, A_CONVERTER_LOSS, A_BATTERY_TERMINAL, A_BATTERY_CHEMICAL, A_BATTERY_LOSS,
 A_REGENERATED, A_ENGINE_BRAKING, A_FRICTION_BRAKE, A_CLUTCH_SLIP_LOSS, A_DRIVELINE_LOSS,
 A_ROAD_INERTIA, A_ROAD_AERO, A_ROAD_ROLLING, A_ROAD_GRADE, A_UNMET_DEMAND) = range(
    F_AUDIT, F_AUDIT + 20)
F_SIZE = F_AUDIT + 20
#: how much of the record a step writes (its ``level``): LEAN none (the environments' steps),
#: AUDIT the energy audit's terms (whole-cycle totals), FULL all of it and the machine torques
LEAN, AUDIT, FULL = 0, 1, 2

# --- rows of ``par``, the one parameter array an entry point takes (a numba call costs
# more with each array argument: one array instead of six)
P_SLOT = 0
P_WORK = P_SLOT + S_ROWS
P_C = P_WORK + W_ROWS
P_REC = P_C + 1
P_RINT = P_REC + 1
P_EMAP = P_RINT + 3

_JIT = commands.JIT_OPTIONS  # (cached on disk where numba can; commands._can_cache)

# --- what the value of a power-command step means (``mode`` of :func:`step_command_one` and
# of the batch step; MODE_EMA_GEN: the thesis' (EMA, GEN) gating, Plant.apply)
MODE_EMA_GEN = 0
COMMAND_FRACTION = 1  #: the fraction of the feasible range (Plant.apply_split)
COMMAND_ENGINE_SHARE = 2  #: the engine-share action (commands.engine_share_command_w)
COMMAND_EQUIVALENCE = 3  #: the ECMS equivalence factor s (:func:`_step_ecms_one`)
COMMAND_POWER_W = 4  #: the command itself [W] (Plant.apply_power)
# The modes as the compiled functions pass them to one another: numba types a numpy integer
# as int64 but a Python int as its literal value, and compiles a callee once per literal (the
# power-command step would compile once per mode, each time for several seconds).
_FRACTION, _ENGINE_SHARE, _EQUIVALENCE, _POWER_W = (
    np.int64(m) for m in (COMMAND_FRACTION, COMMAND_ENGINE_SHARE, COMMAND_EQUIVALENCE,
                          COMMAND_POWER_W))
_LEAN, _AUDIT, _FULL = (np.int64(v) for v in (LEAN, AUDIT, FULL))  # (the same, for the levels)

_engine_share_command_w = commands.engine_share_command_w
_neutral_command_w = commands.neutral_command_w


@njit(inline="always", **_JIT)
def _min(a, b):
    return b if b < a else a  # Python's min(a, b)


@njit(inline="always", **_JIT)
def _max(a, b):
    return b if b > a else a  # Python's max(a, b)


@njit(inline="always", **_JIT)
def _div(num, den):
    return num / den if (den > _TINY_W or den < -_TINY_W) else 0.0


@njit(inline="always", **_JIT)
def _through(p, eta):
    return p * eta if p > 0.0 else p / eta


@njit(**_JIT)
def _interp(x, xs, ys):
    """np.interp for a scalar on a small table, computed as numpy computes it."""
    n = xs.shape[0]
    if x >= xs[n - 1]:
        return ys[n - 1]
    if x <= xs[0]:
        return ys[0]
    j = _searchsorted_right(xs, x) - 1
    slope = (ys[j + 1] - ys[j]) / (xs[j + 1] - xs[j])
    return slope * (x - xs[j]) + ys[j]


@njit(**_JIT)
def _searchsorted_right(xs, x):
    lo, hi = 0, xs.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if x < xs[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@njit(**_JIT)
def _fuel_gps(c, emap, w, t):
    """The engine's fuel rate [g/s] at shaft speed ``w`` and torque ``t``."""
    if c[C_ENGINE_KIND] == ENGINE_WILLANS:  # the model of WillansEngine's docstring
        lo = c[C_W_LO]
        hi = c[C_W_HI]
        peak = c[C_W_PEAK]
        if lo > w:
            w = lo
        if hi < w:
            w = hi
        if 0.0 > t:
            t = 0.0
        if peak < t:
            t = peak
        x = w * c[C_W_INV_REF_W]
        tau = t * c[C_W_INV_REF_T]
        g = (((c[C_W_G02] * tau + c[C_W_G11] * x) + c[C_W_G01]) * tau
             + ((c[C_W_G20] * x + c[C_W_G10]) * x + c[C_W_G00])) * x * tau * c[C_W_K]
        g += (c[C_W_B2] * x + c[C_W_B1]) * x + c[C_W_B0]
        noload = (c[C_W_A2] * x + c[C_W_A1]) * x + c[C_W_C0]
        return g if g > noload else noload
    # the measured map (MapEngine's docstring): bilinear with clamping
    ns = emap.shape[0] - 1
    nt = emap.shape[1] - 1
    s = emap[1:, 0]
    q = emap[0, 1:]
    w = min(max(w, c[C_MAP_W_LO]), c[C_MAP_W_HI])
    t = min(max(t, c[C_MAP_T_LO]), c[C_MAP_T_HI])
    i = min(max(_searchsorted_right(s, w) - 1, 0), ns - 2)
    j = min(max(_searchsorted_right(q, t) - 1, 0), nt - 2)
    u = (w - s[i]) / (s[i + 1] - s[i])
    v = (t - q[j]) / (q[j + 1] - q[j])
    f00, f01 = emap[1 + i, 1 + j], emap[1 + i, 2 + j]
    f10, f11 = emap[2 + i, 1 + j], emap[2 + i, 2 + j]
    lo_ = f00 + v * (f01 - f00)
    hi_ = f10 + v * (f11 - f10)
    out = lo_ + u * (hi_ - lo_)
    return out if out > 0.0 else 0.0


@njit(**_JIT)
def _battery_limits(c, rint, soc):
    """(DC-link discharge limit, DC-link charge limit, OCV, R) at ``soc``."""
    dt = c[C_DT]
    ocv = res = 0.0
    if c[C_IDEAL] != 0.0:
        x = soc - c[C_SOC_MIN]
        dis_term = (0.0 if x < 0.0 else x) * c[C_CAPACITY_J] / dt
        x = c[C_SOC_MAX] - soc
        chg_term = (0.0 if x < 0.0 else x) * c[C_CAPACITY_J] / dt
    else:
        ocv = _interp(soc, rint[0], rint[1])
        res = _interp(soc, rint[0], rint[2])
        q_as = c[C_CAPACITY_AS]
        i_dis = _min(_max(soc - c[C_SOC_MIN], 0.0) * q_as / dt, ocv / (2.0 * res))
        i_chg = _max(c[C_SOC_MAX] - soc, 0.0) * q_as / dt
        dis_term = _max(ocv * i_dis - i_dis * i_dis * res, 0.0)
        chg_term = ocv * i_chg + i_chg * i_chg * res
    eta_c = c[C_ETA_C]
    return dis_term * eta_c, chg_term / eta_c, ocv, res


@njit(inline="always", **_JIT)
def _battery_step(c, soc, term_w, ocv, res):
    """(SOC after the step, chemical energy given up [J], internal loss [J]) for the
    terminal power ``term_w`` (+ discharge) within the limits of :func:`_battery_limits`
    (``ocv``, ``res``: the rint battery's at ``soc``; docs/model.md, "Battery")."""
    dt = c[C_DT]
    if c[C_IDEAL] != 0.0:
        chem_j = term_w * dt
        return soc - chem_j / c[C_CAPACITY_J], chem_j, 0.0
    # P = OCV I - R I^2 for the current I (+ discharge), the smaller root
    disc = _max(ocv * ocv - 4.0 * res * term_w, 0.0)
    current = 2.0 * term_w / (ocv + np.sqrt(disc))
    return (soc - current * dt / c[C_CAPACITY_AS], ocv * current * dt,
            res * current * current * dt)


@njit(inline="always", **_JIT)
def _gen_curtailed(slot, m, rec, gen_request, gen_phase, source):
    """``rec[F_GEN_CURTAILED]``: the generation asked (``gen_request`` [W], where
    ``gen_phase``) less what the machines GEN draws from give (``m`` < 0; ``source`` their
    slot row: S_GEN_SOURCE while driving, S_IDLE_CHARGER at standstill)."""
    given = 0.0
    if gen_phase:
        for k in range(m.shape[0]):
            if slot[S_PRESENT, k] != 0.0 and slot[source, k] != 0.0 and m[k] < 0.0:
                given -= m[k]
    rec[F_GEN_CURTAILED] = _max(gen_request - given, 0.0)


@njit(inline="always", **_JIT)
def _fit_scale(link_max, elec):
    """The factor, at most 1, that brings the DC-link power ``elec`` the machines ask for
    within ``link_max`` (1 when they ask for none)."""
    scale = (link_max / elec if (elec > _TINY_W or elec < -_TINY_W) else 0.0) + (
        1.0 if elec <= _TINY_W else 0.0
    )
    return scale if scale < 1.0 else 1.0


@njit(**_JIT)
def _fit_charge(slot, mech, link_max):
    """In place: scale generating magnitudes ``mech`` to what the battery takes."""
    nk = EM_SLOTS
    elec = 0.0
    for k in range(nk):
        elec += mech[k] * slot[S_EFF, k]
    scale = _fit_scale(link_max, elec)
    for k in range(nk):
        mech[k] *= scale


@njit(**_JIT)
def _engine_power(c, slot, wheel_w, m, slip):
    """Crank power of the engine that, with machine powers ``m``, meets ``wheel_w`` in a
    traction step (backward through the links: each passes ``x * eta`` downstream for
    ``x > 0`` and asks ``x / eta`` when power flows back)."""
    nk = EM_SLOTS
    rear = 0.0
    for k in range(nk):
        if slot[S_PRESENT, k] != 0.0 and slot[S_REAR, k] != 0.0:
            rear += m[k]
    eta = c[C_ETA_RD]
    gbout = wheel_w - (rear * eta if rear > 0.0 else rear / eta)
    eta = c[C_ETA_FD]
    gbout = gbout / eta if gbout > 0.0 else gbout * eta
    for k in range(nk):
        if slot[S_PRESENT, k] != 0.0 and slot[S_GBOUT, k] != 0.0:
            gbout -= m[k]
    eta = c[C_ETA_GB]
    gbin = gbout / eta if gbout > 0.0 else gbout * eta
    for k in range(nk):
        if slot[S_PRESENT, k] != 0.0 and slot[S_GBIN, k] != 0.0:
            gbin -= m[k]
    crank = gbin / slip if (slip > _TINY_W or slip < -_TINY_W) else 0.0
    for k in range(nk):
        if slot[S_PRESENT, k] != 0.0 and slot[S_ES, k] != 0.0:
            crank -= m[k]
    return crank


@njit(**_JIT)
def _resolve_shortfall(c, slot, work, wheel_w, engine_max_w, slip, pmax, eta_path,
                       link_dis_max, can_discharge):
    """In place on ``work[W_M]``, where the engine cannot deliver: first give up generation
    (as much as needed; ``work[W_GEN]``: the generation commanded, zeros if none), then top
    up with the assisting machines within their envelope and the battery; any deficit left
    is unmet demand."""
    m = work[W_M]
    gen_mech = work[W_GEN]
    no_gen = work[W_NOGEN]
    out = work[W_OUT]
    nk = EM_SLOTS
    for k in range(nk):
        no_gen[k] = m[k] + gen_mech[k]
    e_full = _engine_power(c, slot, wheel_w, m, slip)
    e_nogen = _engine_power(c, slot, wheel_w, no_gen, slip)
    keep = _min(_max(_div(engine_max_w - e_nogen, e_full - e_nogen), 0.0), 1.0)
    for k in range(nk):
        out[k] = no_gen[k] - gen_mech[k] * keep
    still = e_nogen > engine_max_w
    if not (still and can_discharge):
        for k in range(nk):
            m[k] = out[k] + 0.0
        return
    deficit = (e_nogen - engine_max_w) * slip * (c[C_ETA_GB] * c[C_ETA_FD])
    spare = work[W_SPARE]
    tot = 0.0
    for k in range(nk):
        spare[k] = _max(pmax[k] - _max(out[k], 0.0), 0.0) if slot[S_ASSIST, k] != 0.0 else 0.0
        tot += spare[k] * eta_path[k]
    share = _min(1.0, _div(deficit, tot))
    used = 0.0
    for k in range(nk):
        if slot[S_PRESENT, k] != 0.0:
            eff = slot[S_EFF, k]
            used += out[k] / eff if out[k] > 0.0 else out[k] * eff
    extra = work[W_EXTRA]
    elec = 0.0
    for k in range(nk):
        extra[k] = spare[k] * share
        elec += extra[k] / slot[S_EFF, k]
    scale = _min(1.0, _div(_max(link_dis_max - used, 0.0), elec)
                 + (1.0 if elec <= _TINY_W else 0.0))
    for k in range(nk):
        m[k] = out[k] + extra[k] * scale


@njit(**_JIT)
def _motor_unfuelled_engine(c, slot, work, pmax, link_dis_max, drag_w, slip):
    """When the engine-side machines motor while the engine is not needed, they must also
    turn the unfuelled engine: add its drag (in proportion to their spare power) if the
    clutch is closed and they and the link can carry it; True if they do."""
    m = work[W_M]
    nk = EM_SLOTS
    any_es = False
    for k in range(nk):
        if slot[S_PRESENT, k] != 0.0 and slot[S_ES, k] != 0.0 and m[k] > _TINY_W:
            any_es = True
    if not any_es:
        return False
    spare = work[W_SPARE]
    for k in range(nk):
        spare[k] = 0.0
        if slot[S_PRESENT, k] != 0.0 and slot[S_ES, k] != 0.0 and slot[S_ASSIST, k] != 0.0:
            spare[k] = _max(pmax[k] - m[k], 0.0)
    used_link = 0.0
    for k in range(nk):
        if slot[S_PRESENT, k] != 0.0:
            eff = slot[S_EFF, k]
            used_link += m[k] / eff if m[k] > 0.0 else m[k] * eff
    spare_link = _max(link_dis_max - used_link, 0.0)
    tot = 0.0
    for k in range(nk):
        tot += spare[k]
    frac = _div(drag_w, tot)
    need_link = 0.0
    for k in range(nk):
        need_link += spare[k] * frac / slot[S_EFF, k]
    if slip >= 1.0 and tot >= drag_w and spare_link >= need_link:
        for k in range(nk):
            if slot[S_PRESENT, k] != 0.0:
                m[k] += spare[k] * frac
        return True
    return False


#: a plant step's result tuple (:func:`_finish`, so every one-vehicle step's), by position:
#: the fields of :class:`~hev_gym.plant.scalar.ScalarStep` but the machine powers
(R_SOC_NEXT, R_FUEL_G, R_PHASE, R_MODE, R_ENGINE_ON, R_WHEEL_W, R_UNMET_W, R_MISSED,
 R_BATTERY_W, R_BATTERY_CHEMICAL_J, R_REGENERATED_J, R_FRICTION_J, R_GEAR,
 R_ENGINE_W) = range(14)


@njit(inline="always", **_JIT)
def _finish(kin, r, slot, c, emap, work, soc, es_engaged, link_dis_max, ocv, res,
            resolve, has_gen, level, rec, gen_request, gen_phase, command_limited):
    """The step once the machine powers ``work[W_M]`` are set: engine (with the shortfall
    resolution of the (EMA, GEN) gating if ``resolve``), fuel, power flow, battery, mode.

    At ``level`` AUDIT it also writes the energy audit's terms of the step's record ``rec``
    (``A_*``); at FULL all of the record (``F_*``: also engine speed and torque, generation
    curtailed, command limited) and the machine torques (``work[W_TORQUE]``): ``gen_request``
    is the generation asked [W] of the generating machines where ``gen_phase``, and
    ``command_limited`` the part of a power command cut to the step's limits [W]."""
    m = work[W_M]
    nk = EM_SLOTS
    row = kin[r]
    braking = row[K_BRAKING] != 0.0
    traction = row[K_TRACTION] != 0.0
    standstill = row[K_STANDSTILL] != 0.0
    wheel_w = row[K_WHEEL_W]
    slip = row[K_SLIP]
    drag_w = row[K_DRAG_W]
    engine_max_w = row[K_ENGINE_MAX_W]
    dt = c[C_DT]
    if braking:
        phase = BRAKING
    elif row[K_ACCELERATING] != 0.0:
        phase = ACCELERATING
    elif row[K_CRUISING] != 0.0:
        phase = CRUISING
    else:
        phase = STANDSTILL
    has_es = False
    for k in range(nk):
        if slot[S_PRESENT, k] != 0.0 and slot[S_ES, k] != 0.0:
            has_es = True

    motored = es_engaged
    if traction:
        engine_w = _engine_power(c, slot, wheel_w, m, slip)
        if resolve and engine_w > engine_max_w:
            if not has_gen:
                work[W_GEN, :] = 0.0
            pmax = row[K_M + M_PMAX * nk:K_M + (M_PMAX + 1) * nk]
            eta_path = row[K_M + M_ETA_PATH * nk:K_M + (M_ETA_PATH + 1) * nk]
            _resolve_shortfall(c, slot, work, wheel_w, engine_max_w, slip, pmax, eta_path,
                               link_dis_max, soc > c[C_SOC_MIN])
            engine_w = _engine_power(c, slot, wheel_w, m, slip)
        if engine_w < 0.0:
            engine_w = 0.0
        if engine_max_w < engine_w:
            engine_w = engine_max_w
        if level == FULL:
            _gen_curtailed(slot, m, rec, gen_request, gen_phase, S_GEN_SOURCE)
        if engine_w <= _TINY_W and has_es:
            pmax = row[K_M + M_PMAX * nk:K_M + (M_PMAX + 1) * nk]
            if _motor_unfuelled_engine(c, slot, work, pmax, link_dis_max, drag_w, slip):
                motored = True
        if motored:
            engine_w = -drag_w
            engine_on = False
        else:
            es_active = False
            for k in range(nk):
                if slot[S_PRESENT, k] != 0.0 and slot[S_ES, k] != 0.0 and abs(m[k]) > _TINY_W:
                    es_active = True
            engine_on = engine_w > _TINY_W or es_active
            if resolve and c[C_EMA_REF] == EMA_ENGINE_ON:
                engine_on = True  # the gated step's engine runs while driving
        engine_speed = row[K_ES_SPEED] if (engine_on or motored) else 0.0
    elif standstill:
        if level == FULL:
            _gen_curtailed(slot, m, rec, gen_request, gen_phase, S_IDLE_CHARGER)
        engine_w = 0.0
        for k in range(nk):
            if m[k] < 0.0:
                engine_w -= m[k]
        engine_on = c[C_ENGINE_STOP] == 0.0 or engine_w > _TINY_W
        engine_speed = c[C_IDLE_RADPS] if engine_on else 0.0
    elif es_engaged:  # braking through the closed clutch, engine motored
        if level == FULL:
            rec[F_GEN_CURTAILED] = 0.0
        engine_w = -drag_w
        engine_on = False
        engine_speed = row[K_ES_SPEED]
    else:  # braking, declutched
        if level == FULL:
            rec[F_GEN_CURTAILED] = 0.0
        engine_w = 0.0
        engine_on = c[C_ENGINE_STOP] == 0.0 or c[C_IDLES_BRAKING] != 0.0
        engine_speed = c[C_IDLE_RADPS] if engine_on else 0.0
    if engine_on:
        fuel_g = _fuel_gps(c, emap, engine_speed, _div(engine_w, engine_speed)) * dt
    else:
        fuel_g = 0.0

    # forward flow
    crank_w = 0.0
    if traction or es_engaged:
        crank_w = engine_w
        for k in range(nk):
            if slot[S_PRESENT, k] != 0.0 and slot[S_ES, k] != 0.0:
                crank_w += m[k]
    slip_loss_w = (0.0 if crank_w < 0.0 else crank_w) * (1.0 - slip)
    gbin_node = crank_w - slip_loss_w
    for k in range(nk):
        if slot[S_PRESENT, k] != 0.0 and slot[S_GBIN, k] != 0.0:
            gbin_node += m[k]
    gbin_out = _through(gbin_node, c[C_ETA_GB])
    gbout_node = gbin_out
    for k in range(nk):
        if slot[S_PRESENT, k] != 0.0 and slot[S_GBOUT, k] != 0.0:
            gbout_node += m[k]
    rear_m = 0.0
    for k in range(nk):
        if slot[S_PRESENT, k] != 0.0 and slot[S_REAR, k] != 0.0:
            rear_m += m[k]
    front_w = _through(gbout_node, c[C_ETA_FD])
    rear_w = _through(rear_m, c[C_ETA_RD])
    supplied_w = front_w + rear_w
    unmet_w = 0.0
    if traction:
        unmet_w = wheel_w - supplied_w
        if unmet_w < 0.0:
            unmet_w = 0.0
    friction_w = 0.0
    if braking:
        friction_w = supplied_w - wheel_w
        if friction_w < 0.0:
            friction_w = 0.0
    a = abs(wheel_w)
    missed = unmet_w > 1e-6 * (1.0 if a < 1.0 else a)

    # electrical side and battery
    link_w = 0.0
    motoring = generating = False
    for k in range(nk):
        if slot[S_PRESENT, k] != 0.0:
            x = m[k]
            eff = slot[S_EFF, k]
            if x > 0.0:
                link_w += x / eff
                if x > _TINY_W:
                    motoring = True
            else:
                link_w += x * eff
                if x < -_TINY_W:
                    generating = True
    eta_c = c[C_ETA_C]
    term_w = link_w / eta_c if link_w > 0.0 else link_w * eta_c
    soc_next, chem_j, loss_j = _battery_step(c, soc, term_w, ocv, res)

    if generating:
        mode = MODE_R if braking else MODE_G
    elif traction:
        mode = (MODE_A if engine_on else MODE_M) if motoring else MODE_E
    else:
        mode = MODE_I if engine_on else MODE_O
    regenerated_j = 0.0
    engine_brake_w = 0.0
    if braking:
        # the motored engine's drag, seen from the wheels (the links are linear in one
        # direction, so its share of the backward flow is exact)
        engine_brake_w = drag_w / (c[C_ETA_GB] * c[C_ETA_FD]) if es_engaged else 0.0
        regenerated_j = (-supplied_w - engine_brake_w) * dt
    if level == FULL:
        rec[F_ENGINE_SPEED] = engine_speed
        rec[F_ENGINE_TORQUE] = _div(engine_w, engine_speed)
        rec[F_COMMAND_LIMITED] = command_limited
        torque = work[W_TORQUE]
        speed = row[K_M + M_SPEED * nk:K_M + (M_SPEED + 1) * nk]
        for k in range(nk):
            torque[k] = _div(m[k], speed[k])
    if level != LEAN:
        fuel_j = fuel_g * c[C_LHV]
        rec[A_FUEL_CHEMICAL] = fuel_j
        rec[A_ENGINE_OUTPUT] = engine_w * dt
        rec[A_ENGINE_LOSS] = fuel_j - engine_w * dt
        mech = 0.0
        loss = 0.0
        for k in range(nk):
            mech += m[k]
            if slot[S_PRESENT, k] != 0.0:
                eff = slot[S_EFF, k]
                loss += (m[k] / eff if m[k] > 0.0 else m[k] * eff) - m[k]
        rec[A_MACHINE_MECH] = mech * dt
        rec[A_MACHINE_ELEC] = link_w * dt
        rec[A_MACHINE_LOSS] = loss * dt
        rec[A_CONVERTER_LOSS] = (term_w - link_w) * dt
        rec[A_BATTERY_TERMINAL] = term_w * dt
        rec[A_BATTERY_CHEMICAL] = chem_j
        rec[A_BATTERY_LOSS] = loss_j
        # braking work the machines took (>= 0 by definition: a sum that cancels to a
        # rounding error below zero is none)
        rec[A_REGENERATED] = regenerated_j if regenerated_j > 0.0 else 0.0
        rec[A_ENGINE_BRAKING] = engine_brake_w * dt
        rec[A_FRICTION_BRAKE] = friction_w * dt
        rec[A_CLUTCH_SLIP_LOSS] = slip_loss_w * dt
        rec[A_DRIVELINE_LOSS] = ((gbin_node - gbin_out) + (gbout_node - front_w)
                                 + (rear_m - rear_w)) * dt
        rec[A_ROAD_INERTIA] = row[K_ROAD_INERTIA_W] * dt
        rec[A_ROAD_AERO] = row[K_ROAD_AERO_W] * dt
        rec[A_ROAD_ROLLING] = row[K_ROAD_ROLLING_W] * dt
        rec[A_ROAD_GRADE] = row[K_ROAD_GRADE_W] * dt
        rec[A_UNMET_DEMAND] = unmet_w * dt
    return (soc_next, fuel_g, phase, mode, engine_on, wheel_w, unmet_w, missed, term_w,
            chem_j, regenerated_j, friction_w * dt, int(row[K_GEAR]), engine_w)


@njit(inline="always", **_JIT)  # (inlined: the batch loop calls it per vehicle and step)
def _step_one(kin, slot, c, rint, emap, work, r, soc, ema, gen, level, rec):
    """Plant.apply for one vehicle on table row ``r`` with action (EMA, GEN): the tuple of
    :class:`~hev_gym.plant.scalar.ScalarStep` but the machine powers (left in ``work[W_M]``);
    the step's record in ``rec`` as ``level`` asks (:func:`_finish`)."""
    row = kin[r]
    nk = EM_SLOTS
    pmax = row[K_M + M_PMAX * nk:K_M + (M_PMAX + 1) * nk]
    soc_min = c[C_SOC_MIN]
    link_dis_max, link_chg_max, ocv, res = _battery_limits(c, rint, soc)
    m = work[W_M]
    m[:] = 0.0
    has_gen = False
    es_engaged = False
    gen_request = 0.0
    gen_phase = False
    if row[K_ACCELERATING] != 0.0:
        if soc > soc_min and ema > 0.0:
            cap_ws = row[K_M + M_CAP_WS * nk:K_M + (M_CAP_WS + 1) * nk]
            cap_es = row[K_M + M_CAP_ES * nk:K_M + (M_CAP_ES + 1) * nk]
            wheel_w = row[K_WHEEL_W]
            ref = c[C_EMA_REF]
            if ref == EMA_CRANK:
                request = _min(_div(ema * wheel_w, c[C_ETA_GB] * c[C_ETA_FD] * row[K_SLIP]),
                               wheel_w)
            elif ref == EMA_ENVELOPE:
                cap_all = 0.0
                for k in range(nk):
                    cap_all += cap_ws[k] + cap_es[k]
                request = _min(ema * cap_all, wheel_w)
            elif ref == EMA_RATED_BOTH:
                rating = 0.0
                for k in range(nk):
                    if slot[S_PRESENT, k] != 0.0 and slot[S_ASSIST, k] != 0.0:
                        rating = _max(rating, slot[S_RATED, k])
                request = _min(ema * EM_SLOTS * rating, wheel_w)
            else:
                request = ema * wheel_w
            assist = work[W_ASSIST]
            assist[:] = 0.0
            for caps in (cap_ws, cap_es):
                tot = 0.0
                for k in range(nk):
                    tot += caps[k]
                share = request / tot if (tot > _TINY_W or tot < -_TINY_W) else 0.0
                if not share < 1.0:
                    share = 1.0
                for k in range(nk):
                    if slot[S_PRESENT, k] != 0.0 and caps[k] > 0.0:
                        assist[k] += pmax[k] * share
                taken = 0.0
                for k in range(nk):
                    taken += caps[k] * share
                request = request - taken
                if request < 0.0:
                    request = 0.0
            elec = 0.0
            for k in range(nk):
                elec += assist[k] / slot[S_EFF, k]
            scale = _fit_scale(link_dis_max, elec)
            for k in range(nk):
                if slot[S_PRESENT, k] != 0.0:
                    m[k] += assist[k] * scale
    elif row[K_CRUISING] != 0.0:
        any_gen = False
        for k in range(nk):
            if slot[S_PRESENT, k] != 0.0 and slot[S_GEN_SOURCE, k] != 0.0:
                any_gen = True
        if level == FULL and gen > 0.0:
            gen_phase = True
            for k in range(nk):
                if slot[S_PRESENT, k] != 0.0 and slot[S_GEN_SOURCE, k] != 0.0:
                    gen_request += gen * slot[S_RATED, k]
        if gen > 0.0 and any_gen:
            has_gen = True
            gen_mech = work[W_GEN]
            gen_mech[:] = 0.0
            for k in range(nk):
                if slot[S_PRESENT, k] != 0.0 and slot[S_GEN_SOURCE, k] != 0.0:
                    g = gen * slot[S_RATED, k]
                    p = pmax[k]
                    gen_mech[k] = p if p < g else g
            _fit_charge(slot, gen_mech, link_chg_max)
            for k in range(nk):
                if slot[S_PRESENT, k] != 0.0:
                    m[k] -= gen_mech[k]
    elif row[K_STANDSTILL] != 0.0:
        any_idle = False
        for k in range(nk):
            if slot[S_PRESENT, k] != 0.0 and slot[S_IDLE_CHARGER, k] != 0.0:
                any_idle = True
        if level == FULL and gen > 0.0 and c[C_CHARGE_AT_IDLE] != 0.0:
            gen_phase = True
            for k in range(nk):
                if slot[S_PRESENT, k] != 0.0 and slot[S_IDLE_CHARGER, k] != 0.0:
                    gen_request += gen * slot[S_RATED, k]
        if gen > 0.0 and c[C_CHARGE_AT_IDLE] != 0.0 and any_idle:
            idle_gen = work[W_TMP]
            idle_gen[:] = 0.0
            tot = 0.0
            for k in range(nk):
                if slot[S_PRESENT, k] != 0.0 and slot[S_IDLE_CHARGER, k] != 0.0:
                    idle_gen[k] = _min(gen * slot[S_RATED, k], pmax[k])
            for k in range(nk):
                tot += idle_gen[k]
            sc = _min(1.0, _div(c[C_IDLE_ENGINE_MAX_W], tot))
            for k in range(nk):
                idle_gen[k] = idle_gen[k] * sc
            _fit_charge(slot, idle_gen, link_chg_max)
            for k in range(nk):
                if slot[S_PRESENT, k] != 0.0:
                    m[k] -= idle_gen[k]
    elif soc < c[C_SOC_MAX]:  # braking, and the battery takes charge
        es_engaged = row[K_ES_ENGAGED] != 0.0
        regen = work[W_TMP]
        for k in range(nk):
            regen[k] = row[K_M + M_REGEN * nk + k]
        _fit_charge(slot, regen, link_chg_max)
        for k in range(nk):
            if slot[S_PRESENT, k] != 0.0:
                m[k] -= regen[k]
    return _finish(kin, r, slot, c, emap, work, soc, es_engaged, link_dis_max, ocv, res,
                   True, has_gen, level, rec, gen_request, gen_phase, 0.0)


@njit(**_JIT)
def _inverse2(y, c1, s1, c2, s2):
    y1 = s1 * c1
    x = _div(y, s1) if y <= y1 else c1 + _div(y - y1, s2)
    return _min(x, c1 + c2)


@njit(**_JIT)
def _split(kin, r, slot, c, work, soc, link_dis, link_chg):
    """(low, high, c1, c2): the feasible range of the machine power command
    (``Plant.power_limits``) and the assisting machines' envelopes; the capabilities in
    ``work[W_CAP1]``, ``work[W_CAP2]`` and what absorbs negative commands in
    ``work[W_ABSORB]``."""
    row = kin[r]
    nk = EM_SLOTS
    pmax = row[K_M + M_PMAX * nk:K_M + (M_PMAX + 1) * nk]
    cap1 = work[W_CAP1]
    cap2 = work[W_CAP2]
    absorb = work[W_ABSORB]
    cap1[:] = 0.0
    cap2[:] = 0.0
    if row[K_TRACTION] != 0.0:
        wheel_w = row[K_WHEEL_W]
        slip = row[K_SLIP]
        engine_max_w = row[K_ENGINE_MAX_W]
        eta_path = row[K_M + M_ETA_PATH * nk:K_M + (M_ETA_PATH + 1) * nk]
        c1 = c2 = 0.0
        for k in range(nk):
            if slot[S_ASSIST, k] != 0.0:
                if slot[S_ES, k] != 0.0:
                    cap2[k] = pmax[k]
                else:
                    cap1[k] = pmax[k]
        for k in range(nk):
            c1 += cap1[k]
        for k in range(nk):
            c2 += cap2[k]
        s1e = s2e = s1w = s2w = 0.0
        for k in range(nk):
            s1e += cap1[k] / slot[S_EFF, k]
        for k in range(nk):
            s2e += cap2[k] / slot[S_EFF, k]
        for k in range(nk):
            s1w += cap1[k] * eta_path[k]
        for k in range(nk):
            s2w += cap2[k] * eta_path[k]
        e1 = _div(s1e, c1)
        e2 = _div(s2e, c2)
        w1 = _div(s1w, c1)
        w2 = _div(s2w, c2)
        p_battery = _inverse2(link_dis, c1, e1, c2, e2)
        p_demand = _inverse2(wheel_w, c1, w1, c2, w2)
        high = _min(_min(c1 + c2, p_battery), p_demand)
        need = wheel_w - c[C_ETA_GB] * c[C_ETA_FD] * slip * engine_max_w
        for k in range(nk):
            absorb[k] = pmax[k] if slot[S_GENERATE, k] != 0.0 else 0.0
        if need > 0.0:
            low = _min(_inverse2(need, c1, w1, c2, w2), high)
        else:
            cg = 0.0
            for k in range(nk):
                cg += absorb[k]
            tmp = work[W_TMP]
            zero = work[W_ZERO]
            for k in range(nk):
                zero[k] = 0.0
                tmp[k] = -absorb[k]
            e0 = _engine_power(c, slot, wheel_w, zero, slip)
            e_all = _engine_power(c, slot, wheel_w, tmp, slip)
            slope = _div(e_all - e0, cg)
            g_engine = _max(_div(engine_max_w - e0, slope), 0.0)
            se = 0.0
            for k in range(nk):
                se += absorb[k] * slot[S_EFF, k]
            g_battery = _div(link_chg, _div(se, cg))
            low = -_min(_min(cg, g_engine), g_battery)
        return low, high, c1, c2
    if row[K_BRAKING] != 0.0:
        fitted = work[W_TMP]
        for k in range(nk):
            absorb[k] = row[K_M + M_REGEN * nk + k] if soc < c[C_SOC_MAX] else 0.0
            fitted[k] = absorb[k]
        _fit_charge(slot, fitted, link_chg)
        tot = 0.0
        for k in range(nk):
            tot += fitted[k]
        return -tot, 0.0, 0.0, 0.0
    at_idle = c[C_CHARGE_AT_IDLE] != 0.0
    for k in range(nk):
        absorb[k] = pmax[k] if slot[S_IDLE_CHARGER, k] != 0.0 and at_idle else 0.0
    ci = 0.0
    for k in range(nk):
        ci += absorb[k]
    se = 0.0
    for k in range(nk):
        se += absorb[k] * slot[S_EFF, k]
    most = _min(_min(ci, c[C_IDLE_ENGINE_MAX_W]), _div(link_chg, _div(se, ci)))
    return -most, 0.0, 0.0, 0.0


@njit(**_JIT)
def _power_limits_one(kin, slot, c, rint, work, r, soc):
    """Plant.power_limits of one vehicle's step: the (low, high) machine power command [W]."""
    link_dis, link_chg, _, _ = _battery_limits(c, rint, soc)
    low, high, _, _ = _split(kin, r, slot, c, work, soc, link_dis, link_chg)
    return low, high


@njit(**_JIT)
def _step_power_one(kin, slot, c, rint, emap, work, r, soc, value, mode, level, rec):
    """Plant.apply_power for one vehicle: the machines' total shaft power command given by
    ``value`` as ``mode`` says (``COMMAND_*``: watts, the fraction of Plant.apply_split, the
    engine-share action), limited to the step's power limits. Returns what
    :func:`step_one` returns."""
    row = kin[r]
    nk = EM_SLOTS
    link_dis, link_chg, ocv, res = _battery_limits(c, rint, soc)
    low, high, c1, c2 = _split(kin, r, slot, c, work, soc, link_dis, link_chg)
    if mode == COMMAND_FRACTION:
        command = low + value * (high - low)  # (Plant.apply_split's fraction)
    elif mode == COMMAND_ENGINE_SHARE:
        command = _engine_share_command_w(low, high, value, row[K_BRAKING] != 0.0)
    else:
        command = value
    applied = _min(_max(command, low), high)
    motor = _max(applied, 0.0)
    take = _max(-applied, 0.0)
    cap1 = work[W_CAP1]
    cap2 = work[W_CAP2]
    absorb = work[W_ABSORB]
    s1 = _min(1.0, _div(motor, c1))
    s2 = _min(_max(_div(motor - c1, c2), 0.0), 1.0)
    tot = 0.0
    for k in range(nk):
        tot += absorb[k]
    sa = _min(1.0, _div(take, tot))
    m = work[W_M]
    for k in range(nk):
        m[k] = cap1[k] * s1 + cap2[k] * s2 - absorb[k] * sa
    es_engaged = (row[K_BRAKING] != 0.0 and soc < c[C_SOC_MAX]
                  and row[K_ES_ENGAGED] != 0.0)
    gen_phase = row[K_BRAKING] == 0.0  # traction or standstill
    gen_request = _max(-command, 0.0) if gen_phase else 0.0
    return _finish(kin, r, slot, c, emap, work, soc, es_engaged, link_dis, ocv, res,
                   False, False, level, rec, gen_request, gen_phase, command - applied)


@njit(**_JIT)
def _ecms_command_w(kin, slot, c, rint, emap, work, r, soc, s):
    """The command of least equivalent fuel ``fuel_g + s * battery_chemical_j / LHV`` among
    :data:`~hev_gym.plant.commands.ECMS_CANDIDATES` evenly spaced commands over the step's
    feasible range and the neutral one (the first of equal costs: the most generating)."""
    link_dis, link_chg, _, _ = _battery_limits(c, rint, soc)
    low, high, _, _ = _split(kin, r, slot, c, work, soc, link_dis, link_chg)
    n = commands.ECMS_CANDIDATES
    best_w = low
    best = np.inf
    for j in range(n + 1):
        if j == n:
            command = _neutral_command_w(low, high)
        elif j == n - 1:
            command = high  # exactly the top (engine off where the machines can)
        else:
            command = low + (j / (n - 1)) * (high - low)
        res = _step_power_one(kin, slot, c, rint, emap, work, r, soc, command, _POWER_W,
                              _LEAN, work[W_ZERO])
        cost = res[R_FUEL_G] + s * res[R_BATTERY_CHEMICAL_J] / c[C_LHV]
        if cost < best:
            best = cost
            best_w = command
        if high <= low:  # one feasible command
            break
    return best_w


@njit(**_JIT)
def _step_command_one(kin, slot, c, rint, emap, work, r, soc, value, mode, level, rec):
    """One step with a power command (``mode`` a ``COMMAND_*``; :data:`COMMAND_EQUIVALENCE`
    resolves the equivalence factor ``value`` into the command by :func:`_ecms_command_w`)."""
    if mode == COMMAND_EQUIVALENCE:
        value = _ecms_command_w(kin, slot, c, rint, emap, work, r, soc, value)
        mode = COMMAND_POWER_W
    return _step_power_one(kin, slot, c, rint, emap, work, r, soc, value, mode, level, rec)


@njit(inline="always", **_JIT)
def _views(par):
    """(slot, c, rint, emap, work) inside ``par``."""
    c = par[P_C]
    slot = par[P_SLOT:P_SLOT + S_ROWS, :EM_SLOTS]
    work = par[P_WORK:P_WORK + W_ROWS, :EM_SLOTS]
    rint = par[P_RINT:P_RINT + 3, :int(c[C_RINT_LEN])]
    emap = par[P_EMAP:P_EMAP + int(c[C_MAP_ROWS]), :int(c[C_MAP_COLS])]
    return slot, c[:C_SIZE], rint, emap, work


@njit(**_JIT)
def step_one(kin, par, r, soc, ema, gen):
    """Plant.apply for one vehicle on table row ``r`` with action (EMA, GEN): the fields of
    :class:`~hev_gym.plant.scalar.ScalarStep` but the machine powers (left in the work row
    ``P_WORK + W_M`` of ``par``)."""
    slot, c, rint, emap, work = _views(par)
    return _step_one(kin, slot, c, rint, emap, work, r, soc, ema, gen, _LEAN, work[W_ZERO])


@njit(**_JIT)
def step_power_one(kin, par, r, soc, value, relative):
    """Plant.apply_power for one vehicle (``relative``: ``value`` is the fraction of
    Plant.apply_split, else watts); returns what :func:`step_one` returns."""
    slot, c, rint, emap, work = _views(par)
    mode = COMMAND_FRACTION if relative else COMMAND_POWER_W
    return _step_power_one(kin, slot, c, rint, emap, work, r, soc, value, mode, _LEAN,
                           work[W_ZERO])


@njit(**_JIT)
def step_split_one(kin, par, r, soc, fraction, _gen):
    """Plant.apply_split for one vehicle: :func:`step_one`'s signature and result with the
    power-split ``fraction`` in place of EMA (``_gen`` unused), so that a caller can hold
    either function."""
    slot, c, rint, emap, work = _views(par)
    return _step_power_one(kin, slot, c, rint, emap, work, r, soc, fraction, _FRACTION,
                           _LEAN, work[W_ZERO])


@njit(**_JIT)
def step_share_one(kin, par, r, soc, action, _gen):
    """:func:`step_split_one` for the engine-share ``action`` (in [-1, 1];
    :func:`~hev_gym.plant.commands.engine_share_command_w`)."""
    slot, c, rint, emap, work = _views(par)
    return _step_power_one(kin, slot, c, rint, emap, work, r, soc, action,
                           _ENGINE_SHARE, _LEAN, work[W_ZERO])


@njit(**_JIT)
def step_ecms_one(kin, par, r, soc, s, _gen):
    """:func:`step_split_one` for the equivalence factor ``s``: the command of least
    equivalent fuel among the ECMS candidates (:func:`_ecms_command_w`)."""
    slot, c, rint, emap, work = _views(par)
    return _step_command_one(kin, slot, c, rint, emap, work, r, soc, s, _EQUIVALENCE,
                             _LEAN, work[W_ZERO])


@njit(**_JIT)
def ecms_command_one(kin, par, r, soc, s):
    """The machine power command [W] the equivalence factor ``s`` chooses at this step."""
    slot, c, rint, emap, work = _views(par)
    return _ecms_command_w(kin, slot, c, rint, emap, work, r, soc, s)


@njit(**_JIT)
def step_candidates(kin, par, rows, soc, a, b, mode, soc_next, fuel_g, unmet_w,
                    battery_chemical_j, battery_w):
    """Vehicle ``k`` (table row ``rows[k]``, SOC ``soc[k]``) under each candidate action
    ``i``, as the one-vehicle steps step it: :func:`step_one` with (EMA, GEN) =
    ``(a[i], b[i])`` for ``mode`` :data:`MODE_EMA_GEN`, :func:`step_split_one` with the
    fraction ``a[i]`` for :data:`COMMAND_FRACTION`. Into the arrays after ``mode``, at
    ``k * len(a) + i``: what a choice among the candidates compares
    (:meth:`~hev_gym.plant.core.Plant.candidates`, ECMS; DP). (Calls, not inlined: they are
    compiled once, for both.)"""
    n = a.shape[0]
    for k in range(rows.shape[0]):
        for i in range(n):
            if mode == MODE_EMA_GEN:
                res = step_one(kin, par, rows[k], soc[k], a[i], b[i])
            else:
                res = step_split_one(kin, par, rows[k], soc[k], a[i], 0.0)
            j = k * n + i
            soc_next[j] = res[R_SOC_NEXT]
            fuel_g[j] = res[R_FUEL_G]
            unmet_w[j] = res[R_UNMET_W]
            battery_chemical_j[j] = res[R_BATTERY_CHEMICAL_J]
            battery_w[j] = res[R_BATTERY_W]


@njit(**_JIT)
def power_limits_one(kin, par, r, soc):
    """Plant.power_limits of one vehicle's step: the (low, high) machine power command [W]."""
    slot, c, rint, _, work = _views(par)
    return _power_limits_one(kin, slot, c, rint, work, r, soc)


@njit(**_JIT)
def _batch_range(kin, par, row_of_sample, offset, cycle_index, t, soc, ema, gen, command,
                 soc_next, fuel_g, phase, mode, gear, missed, battery_chemical_j,
                 unmet_demand_j, lo, hi):
    """Vehicles ``lo`` to ``hi - 1`` of :func:`step_batch` (``par``: this range's scratch)."""
    slot, c, rint, emap, work = _views(par)
    dt = c[C_DT]
    for i in range(lo, hi):
        r = row_of_sample[offset[cycle_index[i]] + t[i]]
        if command != MODE_EMA_GEN:
            res = _step_command_one(kin, slot, c, rint, emap, work, r, soc[i], ema[i], command,
                                    _LEAN, work[W_ZERO])
        else:
            res = _step_one(kin, slot, c, rint, emap, work, r, soc[i], ema[i], gen[i], _LEAN,
                            work[W_ZERO])
        soc_next[i] = res[R_SOC_NEXT]
        fuel_g[i] = res[R_FUEL_G]
        phase[i] = res[R_PHASE]
        mode[i] = res[R_MODE]
        missed[i] = res[R_MISSED]
        battery_chemical_j[i] = res[R_BATTERY_CHEMICAL_J]
        unmet_demand_j[i] = res[R_UNMET_W] * dt
        gear[i] = res[R_GEAR]


@njit(**{**_JIT, "parallel": True})
def step_batch(kin, pars, row_of_sample, offset, cycle_index, t, soc, ema, gen, command,
               soc_next, fuel_g, phase, mode, gear, missed, battery_chemical_j,
               unmet_demand_j, threaded):
    """Every vehicle ``i`` one step from sample ``t[i]`` of cycle ``cycle_index[i]``:
    (EMA, GEN) = (``ema[i]``, ``gen[i]``) with ``command`` = :data:`MODE_EMA_GEN`, else the
    power command ``ema[i]`` of mode ``command`` (``COMMAND_*``). Writes the step's results
    into the arrays after ``command``. With ``threaded``, the batch is split into
    ``pars.shape[0]`` equal ranges on numba's threads, each with its own ``par`` (scratch);
    else it runs in this thread with ``pars[0]`` (no thread is started: one compiled batch
    step serves both ways). Every vehicle's result is the serial one, bit for bit."""
    n = soc.shape[0]
    if not threaded:
        _batch_range(kin, pars[0], row_of_sample, offset, cycle_index, t, soc, ema, gen,
                     command, soc_next, fuel_g, phase, mode, gear, missed, battery_chemical_j,
                     unmet_demand_j, np.int64(0), n)  # (int64: see step_rows_full)
        return
    chunks = pars.shape[0]
    for j in prange(chunks):
        _batch_range(kin, pars[j], row_of_sample, offset, cycle_index, t, soc, ema, gen,
                     command, soc_next, fuel_g, phase, mode, gear, missed, battery_chemical_j,
                     unmet_demand_j, j * n // chunks, (j + 1) * n // chunks)


#: batches at least this large may step on numba's threads (numba.get_num_threads(); smaller
#: ones gain nothing from the threads' start-up)
PARALLEL_MIN_VEHICLES = 1024
# One parallel step at a time in this process: numba's "workqueue" threading layer (its
# fallback where neither TBB nor OpenMP is installed) aborts on concurrent launches.
_PARALLEL_LOCK = threading.Lock()
# GNU OpenMP's threads do not survive fork(): a forked child steps serially.
_parallel_ok = True


def _after_fork_in_child() -> None:
    global _parallel_ok
    _parallel_ok = False


os.register_at_fork(after_in_child=_after_fork_in_child)


class _ThreadChoice:
    """Whether numba's threads pay for one stepper's batches, decided by timing the steps as
    they run. The batch is split evenly between the threads, so a step waits for its slowest
    thread: with another process keeping a core busy, the threads make the step slower than
    one thread alone, and so do the threads' waits for the next step, which (OpenMP's) spin
    on the cores the caller's own work between steps needs. So each step is timed from its
    start to the next step's start, and runs on threads only while their recent steps took
    less than :attr:`MARGIN` times the serial ones' time per vehicle (medians of the last
    :attr:`SAMPLES`: robust to a pause of the caller or a step the OS preempted; the margin
    keeps noise from picking the threads, which cost far more when wrong than they gain);
    the other way is probed, so that the choice follows the machine's load: :attr:`PROBE_EVERY`
    steps after the choice, then each time twice as long after the last probe (at most
    :attr:`PROBE_EVERY_MAX`) while the probes confirm it -- under a steady load, a probe the
    wrong way costs a step several times slower (and the threads' spinning after it), so
    rarer probes keep the step nearer the better way's speed -- and :attr:`PROBE_EVERY` apart
    again once a probe finds the other way faster or the choice changes
    (``benchmarks/bench_threads.py`` measures the whole).
    Every vehicle's result is the same either way."""

    SAMPLES = 5
    PROBE_EVERY = 64
    PROBE_EVERY_MAX = 1024
    MARGIN = 0.9

    def __init__(self, pars: np.ndarray) -> None:
        self.pars = pars  #: one copy of ``par`` (scratch) per thread
        self.seconds = ([], [])  #: recent seconds per vehicle: serial, threads
        self.calls = 0
        self.threaded_calls = 0  #: (for benchmarks/bench_threads.py)
        self._last = None  #: (on threads, perf_counter at the start, vehicles) of the last step
        self._choice = None  #: the faster way at the last step
        self._interval = self.PROBE_EVERY
        self._next_probe = self.PROBE_EVERY

    def use_threads(self, vehicles: int) -> bool:
        """Whether the step about to start (of ``vehicles``) runs on threads."""
        now = time.perf_counter()
        doubt = False  # the last step probed the other way, and it looked faster
        if self._last is not None:
            on_threads, start, n = self._last
            sample = (now - start) / n
            recent = self.seconds[on_threads]
            recent.append(sample)
            if len(recent) > self.SAMPLES:
                del recent[0]
            if self._choice is not None and on_threads != self._choice:
                serial, threads = self.seconds
                t_s = sample if on_threads else statistics.median(threads)
                s_s = statistics.median(serial) if on_threads else sample
                doubt = (t_s < self.MARGIN * s_s) != self._choice
        serial, threads = self.seconds
        self.calls += 1
        if len(serial) < 3 or len(threads) < 3:  # both ways measured before choosing
            use = len(threads) <= len(serial)
        else:
            faster = statistics.median(threads) < self.MARGIN * statistics.median(serial)
            if faster != self._choice or doubt:  # probe often again
                self._choice, self._interval = faster, self.PROBE_EVERY
                self._next_probe = self.calls + self.PROBE_EVERY
            probe = self.calls >= self._next_probe
            if probe:  # each probe that keeps the choice doubles the wait for the next
                self._interval = min(2 * self._interval, self.PROBE_EVERY_MAX)
                self._next_probe = self.calls + self._interval
            use = faster != probe
        self.threaded_calls += use
        self._last = (use, now, vehicles)
        return use


def run_batch(arrays: KernelArrays, offset, cycle_index, t, soc, ema, gen, command, out) -> None:
    """:func:`step_batch` into ``out`` (the result arrays). A batch of at least
    :data:`PARALLEL_MIN_VEHICLES` runs on numba's threads when more than one is set
    (``numba.set_num_threads`` / ``NUMBA_NUM_THREADS``; 1 keeps every step serial) and they
    make it faster (:class:`_ThreadChoice`)."""
    n = soc.shape[0]
    threads = numba.get_num_threads() if n >= PARALLEL_MIN_VEHICLES and _parallel_ok else 1
    choice = arrays.scratch.get(threads) if threads > 1 else None
    if threads > 1 and choice is None:
        choice = arrays.scratch[threads] = _ThreadChoice(np.stack([arrays.par] * threads))
    if choice is not None and choice.use_threads(n):
        with _PARALLEL_LOCK:
            step_batch(arrays.kin, choice.pars, arrays.row_of_sample, offset, cycle_index, t,
                       soc, ema, gen, command, *out, True)
        return
    step_batch(arrays.kin, arrays.par[np.newaxis], arrays.row_of_sample, offset, cycle_index,
               t, soc, ema, gen, command, *out, False)


def entry_point(dispatcher, *example):
    """``dispatcher`` compiled for the types of ``example`` (called once with it), as the
    function that skips numba's per-call type dispatch (a sizeable part of a short call): for a hot
    caller whose argument types never change. Falls back to ``dispatcher`` itself where numba
    offers no single compiled entry point."""
    dispatcher(*example)
    try:
        (only,) = dispatcher.overloads.values()
        return only.entry_point
    except (AttributeError, ValueError):  # several signatures, or numba's internals moved
        return dispatcher


class KernelArrays(NamedTuple):
    """The arrays the kernel reads for one powertrain on one stepper's cycles (see the module
    docstring), and the table row of every sample (-1: the sample starts no step)."""

    kin: np.ndarray
    par: np.ndarray
    row_of_sample: np.ndarray
    #: :func:`run_batch`'s per-thread copies of ``par`` and its timing of serial and threaded
    #: steps (:class:`_ThreadChoice`), by thread count (filled lazily)
    scratch: dict


def supports(engine) -> bool:
    """True if the kernel computes ``engine``'s fuel rate (WillansEngine, MapEngine: the
    engine models the plant accepts)."""
    return type(engine) in (WillansEngine, MapEngine)


def kin_table(kn, present: np.ndarray) -> np.ndarray:
    """The kernel's table of the kinematics ``kn`` (a :class:`~hev_gym.plant.core.Kinematics`
    of R steps): one row per step (``K_*`` columns, ``M_*`` blocks of EM_SLOTS, the slots
    beyond the batch's K machines absent); ``present`` (K, R) or (K, 1): the machine slots
    that exist."""
    nk = kn.m_pmax_w.shape[0]
    rows = kn.wheel_w.shape[-1]
    cols = [np.asarray(getattr(kn, f), dtype=np.float64) for f in KIN_FIELDS]
    cols.append(np.where(kn.moving, kn.gear, 0).astype(np.float64))
    for f in M_FIELDS:
        block = np.asarray(getattr(kn, f), dtype=np.float64)
        if f == "m_speed_radps":
            block = block * present
        # broadcast_to only where the shape differs: it is slow next to a one-row table
        cols.extend(block if block.shape == (nk, rows) else np.broadcast_to(block, (nk, rows)))
        cols.extend([np.full(rows, _ABSENT_KIN.get(f, 0.0))] * (EM_SLOTS - nk))
    assert len(cols) == K_M + len(M_FIELDS) * EM_SLOTS
    return np.ascontiguousarray(np.stack(cols, axis=1))


#: an absent machine's kinematics (Plant.trace_kinematics': zero but its path efficiency)
_ABSENT_KIN = {"eta_path": 1.0}


def engine_constants(eng, c: np.ndarray) -> np.ndarray:
    """Write the fuel model of ``eng`` (a :class:`WillansEngine` or :class:`MapEngine`) into
    ``c`` (its ``C_ENGINE_KIND``, ``C_W_*`` or ``C_MAP_*`` entries); return its map table
    ``emap`` (speeds down the first column, torques along the first row; 3 x 3 zeros for the
    Willans model), as :func:`_fuel_gps` reads them."""
    emap = np.zeros((3, 3))
    if type(eng) is WillansEngine:
        c[C_ENGINE_KIND] = ENGINE_WILLANS
        c[C_W_LO], c[C_W_HI] = eng.idle_speed_radps, eng.max_speed_radps
        c[C_W_INV_REF_W] = 1.0 / eng.ref_speed_radps
        c[C_W_INV_REF_T] = 1.0 / eng.ref_torque_nm
        c[C_W_PEAK] = eng.peak_torque_nm
        a1, a2 = eng.noload_coeffs_gps
        xi = eng.idle_speed_radps / eng.ref_speed_radps
        c[C_W_A1], c[C_W_A2] = a1, a2
        c[C_W_C0] = eng.idle_fuel_gps - xi * (a1 + a2 * xi)
        c[C_W_B0], c[C_W_B1], c[C_W_B2] = eng.willans_offset_gps
        (c[C_W_G00], c[C_W_G10], c[C_W_G20], c[C_W_G01], c[C_W_G11],
         c[C_W_G02]) = eng.inverse_efficiency
        c[C_W_K] = eng.ref_torque_nm * eng.ref_speed_radps / eng.lhv_j_per_g
    else:
        c[C_ENGINE_KIND] = ENGINE_MAP
        s, t = np.asarray(eng.speed_axis_radps, float), np.asarray(eng.torque_axis_nm, float)
        emap = np.zeros((s.size + 1, t.size + 1))
        emap[1:, 0], emap[0, 1:] = s, t
        emap[1:, 1:] = eng.fuel_map_gps
        c[C_MAP_W_LO] = max(eng.idle_speed_radps, s[0])
        c[C_MAP_W_HI] = min(eng.max_speed_radps, s[-1])
        c[C_MAP_T_LO] = min(max(t[0], 0.0), t[-1])
        c[C_MAP_T_HI] = t[-1]
    return emap


@njit(**_JIT)
def _fuel_rates(c, emap, speed_radps, torque_nm, out):
    for i in range(out.shape[0]):
        out[i] = _fuel_gps(c, emap, speed_radps[i], torque_nm[i])


def fuel_rate_gps(eng, speed_radps, torque_nm):
    """The fuel rate [g/s] of ``eng`` at each (speed [rad/s], torque [N·m]), broadcast (a
    numpy scalar for scalars): the plant step's own :func:`_fuel_gps`, which the engine
    models' ``fuel_rate_gps`` call."""
    c = np.zeros(C_SIZE)
    emap = engine_constants(eng, c)
    w, t = np.asarray(speed_radps, dtype=float), np.asarray(torque_nm, dtype=float)
    shape = np.broadcast_shapes(w.shape, t.shape)
    # (fresh contiguous copies: numba reads a broadcast view's flags, which numpy warns of)
    w, t = (np.array(np.broadcast_to(x, shape)).reshape(-1) for x in (w, t))
    out = np.empty(shape)
    _fuel_rates(c, emap, w, t, out.reshape(-1))
    return out[()]


def pack_par(plant, j: int, dt_s: float) -> np.ndarray:
    """``par`` (see the module docstring) of vehicle ``j`` of ``plant`` (a
    :class:`~hev_gym.plant.core.Plant`) for steps of ``dt_s``."""
    p = plant.params
    pt = plant.powertrains
    eng = plant.engine
    if not supports(eng):
        raise TypeError(f"the compiled plant step has no fuel model for {type(eng).__name__}")
    nk = pt.present.shape[0]
    slot = np.zeros((S_ROWS, EM_SLOTS))
    slot[S_EFF] = 1.0  # (an absent slot's, as the batch's arrays hold it)
    slot[S_PRESENT, :nk] = pt.present[:, j]
    slot[S_EFF, :nk] = pt.efficiency[:, j]
    slot[S_RATED, :nk] = pt.rated_power_w[:, j]
    slot[S_ES, :nk] = plant._es[:, j]
    slot[S_GBIN, :nk] = plant._gbin[:, j]
    slot[S_GBOUT, :nk] = plant._gbout[:, j]
    slot[S_REAR, :nk] = plant._rear[:, j]
    slot[S_ASSIST, :nk] = plant._assist[:, j]
    slot[S_GENERATE, :nk] = plant._generate[:, j]
    slot[S_IDLE_CHARGER, :nk] = plant._idle_charger[:, j]
    slot[S_GEN_SOURCE, :nk] = plant._gen_source[:, j]

    bat, gb, ctl = p.battery, p.gearbox, p.control
    c = np.zeros(C_SIZE)
    c[C_DT] = dt_s
    c[C_SOC_MIN], c[C_SOC_MAX] = bat.soc_min, bat.soc_max
    c[C_CAPACITY_J] = bat.capacity_j
    c[C_CAPACITY_AS] = bat.capacity_ah * 3600.0
    c[C_ETA_C] = bat.converter_efficiency
    c[C_IDEAL] = bat.model == "ideal"
    c[C_ENGINE_STOP] = bool(pt.engine_stop[j])
    c[C_CHARGE_AT_IDLE] = ctl.charge_at_idle
    c[C_IDLES_BRAKING] = ctl.engine_idles_when_braking
    c[C_EMA_REF] = EMA_REFERENCES.index(ctl.ema_reference)
    c[C_ETA_GB], c[C_ETA_FD] = gb.gearbox_efficiency, gb.final_drive_efficiency
    c[C_ETA_RD] = gb.rear_reduction_efficiency
    idle = float(eng.idle_speed_radps)
    c[C_IDLE_RADPS] = idle
    c[C_IDLE_ENGINE_MAX_W] = float(eng.max_torque_nm(idle)) * idle
    rint = np.zeros((3, 2))
    if bat.model != "ideal":
        rint = np.array([bat.rint_soc, bat.rint_ocv_v, bat.rint_resistance_ohm], dtype=float)
    emap = engine_constants(eng, c)
    c[C_NK] = nk
    c[C_RINT_LEN] = rint.shape[1]
    c[C_MAP_ROWS], c[C_MAP_COLS] = emap.shape
    c[C_LHV] = p.fuel.lhv_j_per_g
    width = max(EM_SLOTS, C_SIZE, F_SIZE, rint.shape[1], emap.shape[1])
    par = np.zeros((P_EMAP + emap.shape[0], width))
    par[P_SLOT:P_SLOT + S_ROWS, :EM_SLOTS] = slot
    par[P_C, :C_SIZE] = c
    par[P_RINT:P_RINT + 3, :rint.shape[1]] = rint
    par[P_EMAP:, :emap.shape[1]] = emap
    return par


def pack(stepper) -> KernelArrays:
    """The kernel's arrays for :class:`~hev_gym.plant.stepper.CycleStepper` ``stepper``
    (vehicle 0's configuration: every vehicle of a stepper has the same one)."""
    present = stepper.plant.powertrains.present[:, :1]
    kin = kin_table(stepper.kinematics_rows(slice(None)), present)
    return KernelArrays(kin, pack_par(stepper.plant, 0, stepper.dt_s),
                        stepper._row_of_sample.copy(), {})


def work_row(par: np.ndarray) -> np.ndarray:
    """The machine shaft powers of the last one-vehicle step [W] (a view into ``par``)."""
    return par[P_WORK + W_M, :int(par[P_C, C_NK])]


# --- full steps and whole cycles -------------------------------------------------------------
# (the Plant's steps, CycleStepper.step*, simulate_batch: every vehicle ``i`` with its own
# ``par``, ``pars[group[i]]``, so that a batch may mix configurations)

#: columns of a full step's output (:func:`step_rows`): the step's result (R_*, in its
#: order), then the record (F_*)
(O_SOC_NEXT, O_FUEL_G, O_PHASE, O_MODE, O_ENGINE_ON, O_WHEEL_W, O_UNMET_W, O_MISSED,
 O_BATTERY_W, O_BATTERY_CHEMICAL_J, O_REGENERATED_J, O_FRICTION_J, O_GEAR,
 O_ENGINE_W) = range(14)
O_REC = 14
O_SIZE = O_REC + F_SIZE
#: rows of ``machines`` (3, K, N) of a full step: shaft power, torque, speed
MACHINE_POWER, MACHINE_TORQUE, MACHINE_SPEED = range(3)


@njit(inline="always", **_JIT)
def _step_of(kin, slot, c, rint, emap, work, rec, r, soc, a, b, mode, level):
    """One step of one vehicle (``mode``: :data:`MODE_EMA_GEN`, (EMA, GEN) = (a, b), or a
    ``COMMAND_*`` with the command ``a``): the result tuple; the record in ``rec`` as
    ``level`` asks."""
    if mode == MODE_EMA_GEN:
        return _step_one(kin, slot, c, rint, emap, work, r, soc, a, b, level, rec)
    return _step_command_one(kin, slot, c, rint, emap, work, r, soc, a, mode, level, rec)


@njit(inline="always", **_JIT)
def _record(par):
    """The record row of ``par``, typed as the lean steps' dummy one (a row of the ``work``
    block, any layout), so that one compiled step serves both: a contiguous row would be
    another specialisation of every step function, each compiled anew."""
    return par[P_REC:P_REC + 1, :F_SIZE][0]


@njit(inline="always", **_JIT)
def _full_step(kin, par, r, soc, a, b, mode):
    """One full step of one vehicle (``mode`` as for :func:`_step_of`): the result tuple;
    the record in ``par[P_REC]``."""
    slot, c, rint, emap, work = _views(par)
    return _step_of(kin, slot, c, rint, emap, work, _record(par), r, soc, a, b, mode,
                    _FULL)


@njit(**_JIT)
def _rows_range(kin, pars, group, rows, soc, a, b, mode, out, machines, lo, hi):
    """Vehicles ``lo`` to ``hi - 1`` of :func:`step_rows_full`."""
    for i in range(lo, hi):
        par = pars[group[i]]
        r = rows[i]
        res = _full_step(kin, par, r, soc[i], a[i], b[i], mode)
        out[O_SOC_NEXT, i] = res[R_SOC_NEXT]
        out[O_FUEL_G, i] = res[R_FUEL_G]
        out[O_PHASE, i] = res[R_PHASE]
        out[O_MODE, i] = res[R_MODE]
        out[O_ENGINE_ON, i] = res[R_ENGINE_ON]
        out[O_WHEEL_W, i] = res[R_WHEEL_W]
        out[O_UNMET_W, i] = res[R_UNMET_W]
        out[O_MISSED, i] = res[R_MISSED]
        out[O_BATTERY_W, i] = res[R_BATTERY_W]
        out[O_BATTERY_CHEMICAL_J, i] = res[R_BATTERY_CHEMICAL_J]
        out[O_REGENERATED_J, i] = res[R_REGENERATED_J]
        out[O_FRICTION_J, i] = res[R_FRICTION_J]
        out[O_GEAR, i] = res[R_GEAR]
        out[O_ENGINE_W, i] = res[R_ENGINE_W]
        for j in range(F_SIZE):
            out[O_REC + j, i] = par[P_REC, j]
        for k in range(machines.shape[1]):  # (the batch's machines)
            machines[MACHINE_POWER, k, i] = par[P_WORK + W_M, k]
            machines[MACHINE_TORQUE, k, i] = par[P_WORK + W_TORQUE, k]
            machines[MACHINE_SPEED, k, i] = kin[r, K_M + M_SPEED * EM_SLOTS + k]


@njit(**{**_JIT, "parallel": True})
def step_rows_full(kin, pars, group, rows, soc, a, b, mode, out, machines, threaded):
    """Every vehicle ``i`` one full step on table row ``rows[i]`` with ``pars[0][group[i]]``
    (``mode`` as for :func:`_full_step`): ``out`` (O_SIZE, N) and ``machines`` (3, K, N).
    With ``threaded``, in ``pars.shape[0]`` ranges on numba's threads, each with its own copy
    of the parameters (their scratch rows); else in this thread (one compiled function
    serves both ways, as :func:`step_batch`). Every result is the serial one."""
    n = soc.shape[0]
    if not threaded:  # (an int64 start: a literal 0 would compile _rows_range a second time)
        _rows_range(kin, pars[0], group, rows, soc, a, b, mode, out, machines, np.int64(0), n)
        return
    chunks = pars.shape[0]
    for j in prange(chunks):
        _rows_range(kin, pars[j], group, rows, soc, a, b, mode, out, machines,
                    j * n // chunks, (j + 1) * n // chunks)


def _threads(n: int) -> int:
    threads = numba.get_num_threads() if n >= PARALLEL_MIN_VEHICLES else 1
    return threads if _parallel_ok else 1


def step_rows(kin, pars, group, rows, soc, a, b, mode) -> tuple[np.ndarray, np.ndarray]:
    """Full steps of N vehicles (:func:`step_rows_full`; on numba's threads for at least
    :data:`PARALLEL_MIN_VEHICLES`): ``(out, machines)``. ``pars`` (G, rows, cols): one
    ``par`` per configuration; arrays as the kernel takes them (int64 / float64)."""
    n = soc.shape[0]
    nk = int(pars[0, P_C, C_NK])
    out = np.empty((O_SIZE, n))
    machines = np.empty((3, nk, n))
    threads = _threads(n)
    if threads > 1:
        with _PARALLEL_LOCK:
            step_rows_full(kin, np.stack([pars] * threads), group, rows, soc, a, b, mode, out,
                           machines, True)
    else:
        step_rows_full(kin, pars[np.newaxis].copy(), group, rows, soc, a, b, mode, out,
                       machines, False)
    return out, machines


@njit(**_JIT)
def _limits_rows(kin, pars, group, rows, soc, low, high):
    for i in range(soc.shape[0]):
        slot, c, rint, _, work = _views(pars[group[i]])
        low[i], high[i] = _power_limits_one(kin, slot, c, rint, work, rows[i], soc[i])


def power_limits_rows(kin, pars, group, rows, soc) -> tuple[np.ndarray, np.ndarray]:
    """``Plant.power_limits`` of N vehicles on table rows ``rows``: (low, high) [W]."""
    low = np.empty(soc.shape[0])
    high = np.empty(soc.shape[0])
    _limits_rows(kin, pars.copy(), group, rows, soc, low, high)
    return low, high


@njit(**_JIT)
def _battery_rows(par, soc, term_w, soc_next, chem_j, link_dis, link_chg):
    c = par[P_C]
    rint = par[P_RINT:P_RINT + 3, :int(c[C_RINT_LEN])]
    for i in range(soc.shape[0]):
        link_dis[i], link_chg[i], ocv, res = _battery_limits(c, rint, soc[i])
        soc_next[i], chem_j[i], _ = _battery_step(c, soc[i], term_w[i], ocv, res)


def battery_step(par, soc, term_w=0.0) -> tuple[np.ndarray, ...]:
    """The battery's part of a step alone, as the step computes it, at ``soc`` for the
    terminal powers ``term_w`` [W] (+ discharge; within the step's limits): (SOC after the
    step, chemical energy given up [J], the DC-link discharge and charge limits [W] at
    ``soc``), arrays of ``soc``'s shape."""
    soc = np.ascontiguousarray(soc, dtype=np.float64)
    term_w = np.ascontiguousarray(np.broadcast_to(term_w, soc.shape), dtype=np.float64)
    outs = [np.empty(soc.size) for _ in range(4)]
    _battery_rows(par, soc.ravel(), term_w.ravel(), *outs)
    return tuple(o.reshape(soc.shape) for o in outs)


#: columns of a whole-cycle run's totals (:func:`run_cycles`): fuel [g], SOC at the end and
#: the lowest and highest seen, steps that missed the trace, seconds in each mode (thesis
#: letters) and phase, then the energy audit's terms summed [J]
T_FUEL_G, T_SOC_FINAL, T_SOC_LO, T_SOC_HI, T_MISSED = range(5)
T_MODE = 5
T_PHASE = T_MODE + 7
T_AUDIT = T_PHASE + 4
T_SIZE = T_AUDIT + 20
#: rows of a recorded run's history (H_ROWS, T, N)
(H_SOC, H_FUEL_G, H_PHASE, H_MODE, H_GEAR, H_ENGINE_ON, H_ENGINE_SPEED, H_ENGINE_TORQUE,
 H_BATTERY_W, H_WHEEL_W, H_UNMET_W, H_FRICTION_W, H_REGENERATED_W) = range(13)
H_ROWS = 13


@njit(**_JIT)
def _cycles_range(kin, pars, group, row0, steps, soc0, a, b, mode, totals, hist, hist_m,
                  record, lo, hi):
    """Vehicles ``lo`` to ``hi - 1`` over their cycles: vehicle ``i`` drives ``steps[i]``
    steps on table rows ``row0[i]`` on, from SOC ``soc0[i]`` with the constant action
    (``a[i]``, ``b[i]``) of ``mode`` (as for :func:`_step_of`) and ``pars[group[i]]``:
    ``totals`` (N, T_SIZE) and, with ``record``, the history ``hist`` (H_ROWS, T, N) and
    machine powers ``hist_m`` (T, K, N). The totals need only the energy audit of each step
    (level AUDIT); the histories also its engine speed and torque (FULL)."""
    level = _FULL if record else _AUDIT
    for i in range(lo, hi):
        par = pars[group[i]]
        slot, c, rint, emap, work = _views(par)
        rec = _record(par)
        dt = c[C_DT]
        nk = hist_m.shape[1]  # (the batch's machines: the slots the history keeps)
        tot = totals[i]
        for j in range(T_SIZE):
            tot[j] = 0.0
        soc = soc0[i]
        soc_lo = soc
        soc_hi = soc
        for t in range(steps[i]):
            res = _step_of(kin, slot, c, rint, emap, work, rec, row0[i] + t, soc, a[i], b[i],
                           mode, level)
            soc = res[R_SOC_NEXT]
            soc_lo = _min(soc_lo, soc)
            soc_hi = _max(soc_hi, soc)
            tot[T_FUEL_G] += res[R_FUEL_G]
            if res[R_MISSED]:
                tot[T_MISSED] += 1.0
            tot[T_MODE + res[R_MODE]] += dt
            tot[T_PHASE + res[R_PHASE]] += dt
            for j in range(20):
                tot[T_AUDIT + j] += rec[F_AUDIT + j]
            if record:
                hist[H_SOC, t, i] = soc
                hist[H_FUEL_G, t, i] = res[R_FUEL_G]
                hist[H_PHASE, t, i] = res[R_PHASE]
                hist[H_MODE, t, i] = res[R_MODE]
                hist[H_GEAR, t, i] = res[R_GEAR]
                hist[H_ENGINE_ON, t, i] = res[R_ENGINE_ON]
                hist[H_ENGINE_SPEED, t, i] = rec[F_ENGINE_SPEED]
                hist[H_ENGINE_TORQUE, t, i] = rec[F_ENGINE_TORQUE]
                hist[H_BATTERY_W, t, i] = res[R_BATTERY_W]
                hist[H_WHEEL_W, t, i] = res[R_WHEEL_W]
                hist[H_UNMET_W, t, i] = res[R_UNMET_W]
                hist[H_FRICTION_W, t, i] = res[R_FRICTION_J] / dt
                hist[H_REGENERATED_W, t, i] = res[R_REGENERATED_J] / dt
                for k in range(nk):
                    hist_m[t, k, i] = work[W_M, k]
        if record:
            for t in range(steps[i], hist.shape[1]):  # after the cycle's end: SOC held
                hist[H_SOC, t, i] = soc
        tot[T_SOC_FINAL] = soc
        tot[T_SOC_LO] = soc_lo
        tot[T_SOC_HI] = soc_hi


#: vehicles in each piece of a whole-cycle batch that the threads take in turn (run_cycles)
CYCLES_CHUNK = 32


def run_cycles(kin, pars, group, row0, steps, soc0, a, b, mode, record: bool):
    """Whole cycles of N vehicles with constant actions (:func:`_cycles_range`):
    ``(totals, hist, hist_m)`` (the histories None unless ``record``).

    On ``numba.get_num_threads()`` threads when the batch has more than one piece of
    :data:`CYCLES_CHUNK` vehicles: each thread takes the next piece when it is done with
    its last (the compiled loop releases the GIL), so a thread on a core another process keeps
    busy drives fewer vehicles instead of holding up the batch (numba's ``prange`` deals its
    loop out in equal parts up front, on the OpenMP layer whatever its chunk size). Every
    vehicle's result is the serial one, bit for bit."""
    n = soc0.shape[0]
    nk = int(pars[0, P_C, C_NK])
    totals = np.empty((n, T_SIZE))
    t_max = int(steps.max()) if record else 0
    hist = np.zeros((H_ROWS, t_max, n if record else 0))
    hist_m = np.zeros((t_max, nk, n if record else 0))
    starts = iter(range(0, n, CYCLES_CHUNK))
    lock = threading.Lock()

    def drive() -> None:
        own = pars.copy()  # this thread's scratch rows
        while True:
            with lock:
                lo = next(starts, None)
            if lo is None:
                return
            _cycles_range(kin, own, group, row0, steps, soc0, a, b, mode, totals, hist, hist_m,
                          record, lo, min(lo + CYCLES_CHUNK, n))

    threads = min(numba.get_num_threads(), -(-n // CYCLES_CHUNK))
    if threads > 1:
        with ThreadPoolExecutor(threads - 1) as pool:
            others = [pool.submit(drive) for _ in range(threads - 1)]
            drive()
            for f in others:
                f.result()
    else:
        drive()
    return totals, (hist if record else None), (hist_m if record else None)
