"""A scalar fast path of the plant step, for one vehicle at a time (the single env).

numpy's per-call overhead makes one batched step of one vehicle cost ~0.3 ms; this module
computes the same step with Python floats on the precomputed kinematics of a
:class:`~hev_gym.plant.stepper.CycleStepper`, about fifty times faster. It mirrors
:meth:`hev_gym.plant.core.Plant.apply` line by line, and ``tests/test_plant_scalar.py`` proves
the two equal on random trajectories for every configuration. Any change to ``apply`` must be
made here too (the test fails otherwise).
"""

from __future__ import annotations

from bisect import bisect_right
from typing import NamedTuple

from hev_gym.plant.core import (
    _TINY_W,
    ACCELERATING,
    BRAKING,
    CRUISING,
    MODE_A,
    MODE_E,
    MODE_G,
    MODE_I,
    MODE_M,
    MODE_O,
    MODE_R,
    STANDSTILL,
    split_command_w,  # power split
)
from hev_gym.plant.engine import WillansEngine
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


def _div(num: float, den: float) -> float:
    """``_safe_div`` of core: 0 where |den| <= 1e-9."""
    return num / den if abs(den) > _TINY_W else 0.0


def _through(p: float, eta: float) -> float:
    return p * eta if p > 0.0 else p / eta


def _back(p: float, eta: float) -> float:
    return p / eta if p > 0.0 else p * eta


def _interp(x: float, xs: tuple[float, ...], ys: tuple[float, ...]) -> float:
    """np.interp for a scalar on a small table."""
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    i = bisect_right(xs, x) - 1
    return ys[i] + (x - xs[i]) * (ys[i + 1] - ys[i]) / (xs[i + 1] - xs[i])


class ScalarStepper:
    """One vehicle on the cycles of ``stepper`` (a :class:`CycleStepper`, any batch size).

    ``step(cycle_index, t, soc, ema, gen)`` takes and returns Python numbers.
    """

    def __init__(self, stepper: CycleStepper) -> None:
        self.stepper = stepper
        plant = stepper.plant
        p = plant.params
        pt = plant.powertrains
        self.dt_s = stepper.dt_s
        self._row_of_sample = stepper._row_of_sample.tolist()
        self._offset = stepper._offset.tolist()
        # the kinematics table as Python lists (one per field; machines: one list per slot)
        kn = {
            name: arr.tolist() if arr.ndim == 1 else [row.tolist() for row in arr]
            for name, arr in stepper.kinematics_rows(slice(None))._asdict().items()
        }
        # machine slots of the (single) configuration: column 0 of the batch
        k_all = range(pt.present.shape[0])
        col = 0
        self._slots = [k for k in k_all if pt.present[k, col]]
        self._eff = [float(pt.efficiency[k, col]) for k in k_all]
        self._rated = [float(pt.rated_power_w[k, col]) for k in k_all]
        self._es = [bool(plant._es[k, col]) for k in k_all]
        self._gbin = [bool(plant._gbin[k, col]) for k in k_all]
        self._gbout = [bool(plant._gbout[k, col]) for k in k_all]
        self._rear = [bool(plant._rear[k, col]) for k in k_all]
        self._assist = [bool(plant._assist[k, col]) for k in k_all]
        self._generate = [bool(plant._generate[k, col]) for k in k_all]
        self._idle_charger = [bool(plant._idle_charger[k, col]) for k in k_all]
        self._engine_stop = bool(pt.engine_stop[col])
        # index lists of the configuration's slots by role/position (sums without filtering)
        self._es_slots = [k for k in self._slots if self._es[k]]
        self._gbin_slots = [k for k in self._slots if self._gbin[k]]
        self._gbout_slots = [k for k in self._slots if self._gbout[k]]
        self._rear_slots = [k for k in self._slots if self._rear[k]]
        self._gen_slots = [k for k in self._slots if self._generate[k]]
        self._idle_slots = [k for k in self._slots if self._idle_charger[k]]
        self._es_assist_slots = [k for k in self._slots if self._es[k] and self._assist[k]]
        # one tuple per step of the table: a single index and unpack per step
        n_rows = len(kn["wheel_w"])
        nk = len(self._eff)
        self._rows = [
            (
                kn["braking"][r], kn["traction"][r], kn["accelerating"][r], kn["cruising"][r],
                kn["standstill"][r], kn["wheel_w"][r], kn["es_speed_radps"][r], kn["slip"][r],
                kn["drag_w"][r], kn["engine_max_w"][r], kn["es_engaged"][r],
                [kn["m_pmax_w"][k][r] for k in range(nk)],
                [kn["eta_path"][k][r] for k in range(nk)],
                [kn["assist_cap_ws_w"][k][r] for k in range(nk)],
                [kn["assist_cap_es_w"][k][r] for k in range(nk)],
                [kn["regen_mech_w"][k][r] for k in range(nk)],
                kn["gear"][r] if kn["moving"][r] else 0,
            )
            for r in range(n_rows)
        ]
        # the row of every sample (a sample that starts no step has row -1, as in the table)
        self._row_at = [self._rows[r] for r in self._row_of_sample]
        self._bat = p.battery
        self._ideal = p.battery.model == "ideal"
        self._soc_min = p.battery.soc_min
        self._soc_max = p.battery.soc_max
        self._capacity_j = p.battery.capacity_j
        self._eta_c = p.battery.converter_efficiency
        self._ctl = p.control
        gb = p.gearbox
        self._eta_gb = gb.gearbox_efficiency
        self._eta_fd = gb.final_drive_efficiency
        self._eta_rd = gb.rear_reduction_efficiency
        eng = plant.engine
        self._idle = float(eng.idle_speed_radps)
        self._idle_engine_max_w = float(eng.max_torque_nm(self._idle)) * self._idle
        self._fuel = self._scalar_fuel(eng)

    @staticmethod
    def _scalar_fuel(eng):
        """A Python-float fuel-rate function equal to ``eng.fuel_rate_gps``."""
        if type(eng) is not WillansEngine:
            return lambda w, t: float(eng.fuel_rate_gps(w, t))
        lo, hi = float(eng.idle_speed_radps), float(eng.max_speed_radps)
        inv_ref_w, inv_ref_t = 1.0 / eng.ref_speed_radps, 1.0 / eng.ref_torque_nm
        peak = float(eng.peak_torque_nm)
        a1, a2 = eng.noload_coeffs_gps
        xi = eng.idle_speed_radps / eng.ref_speed_radps
        c0 = eng.idle_fuel_gps - xi * (a1 + a2 * xi)
        b0, b1, b2 = eng.willans_offset_gps
        g00, g10, g20, g01, g11, g02 = eng.inverse_efficiency
        k = eng.ref_torque_nm * eng.ref_speed_radps / eng.lhv_j_per_g

        def fuel(w: float, t: float) -> float:
            # min(max(w, lo), hi) and min(max(t, 0.0), peak), as comparisons
            if lo > w:
                w = lo
            if hi < w:
                w = hi
            if 0.0 > t:
                t = 0.0
            if peak < t:
                t = peak
            x = w * inv_ref_w
            tau = t * inv_ref_t
            g = (((g02 * tau + g11 * x) + g01) * tau + ((g20 * x + g10) * x + g00)) * x * tau * k
            g += (b2 * x + b1) * x + b0
            noload = (a2 * x + a1) * x + c0
            return g if g > noload else noload

        return fuel

    def step(self, cycle_index: int, t: int, soc: float, ema: float, gen: float) -> ScalarStep:
        """Advance the vehicle from sample ``t`` of cycle ``cycle_index`` by one step."""
        # (hot path: constants are read into locals, ``min``/``max`` of two floats are written
        # as the comparisons they make, ``max(x, 0.0)`` as ``0.0 if x < 0.0 else x`` -- the
        # same result for every float, NaN and signed zeros included)
        (
            braking, traction, accelerating, cruising, standstill, wheel_w, es_speed, slip,
            drag_w, engine_max_w, es_engaged_kin, pmax, eta_path, cap_ws, cap_es, regen_kin,
            gear,
        ) = self._row_at[self._offset[cycle_index] + t]
        slots = self._slots
        eff = self._eff
        nk = len(eff)
        dt = self.dt_s
        soc_min = self._soc_min
        soc_max = self._soc_max
        phase = (
            BRAKING if braking else ACCELERATING if accelerating else CRUISING if cruising
            else STANDSTILL
        )

        # battery limits (terminal, then DC link)
        if self._ideal:
            x = soc - soc_min
            dis_term = (0.0 if x < 0.0 else x) * self._capacity_j / dt
            x = soc_max - soc
            chg_term = (0.0 if x < 0.0 else x) * self._capacity_j / dt
        else:
            bat = self._bat
            ocv = _interp(soc, bat.rint_soc, bat.rint_ocv_v)
            res = _interp(soc, bat.rint_soc, bat.rint_resistance_ohm)
            q_as = bat.capacity_ah * 3600.0
            i_dis = min(max(soc - soc_min, 0.0) * q_as / dt, ocv / (2.0 * res))
            i_chg = max(soc_max - soc, 0.0) * q_as / dt
            dis_term = max(ocv * i_dis - i_dis * i_dis * res, 0.0)
            chg_term = ocv * i_chg + i_chg * i_chg * res
        eta_c = self._eta_c
        link_dis_max = dis_term * eta_c
        link_chg_max = chg_term / eta_c

        m = [0.0] * nk
        gen_mech = None
        es_engaged = False

        if accelerating:
            if soc > soc_min and ema > 0.0:
                request = ema * wheel_w
                assist = [0.0] * nk
                for caps in (cap_ws, cap_es):
                    tot = sum(caps)
                    share = request / tot if (tot > _TINY_W or tot < -_TINY_W) else 0.0
                    if not share < 1.0:  # min(1.0, share)
                        share = 1.0
                    for k in slots:
                        if caps[k] > 0.0:
                            assist[k] += pmax[k] * share
                    request = request - sum([c * share for c in caps])
                    if request < 0.0:
                        request = 0.0
                elec = 0.0
                for k in range(nk):
                    elec += assist[k] / eff[k]
                scale = (
                    link_dis_max / elec if (elec > _TINY_W or elec < -_TINY_W) else 0.0
                ) + (elec <= _TINY_W)
                if not scale < 1.0:
                    scale = 1.0
                for k in slots:
                    m[k] += assist[k] * scale
        elif cruising:
            gen_slots = self._gen_slots
            if gen > 0.0 and gen_slots:
                gen_mech = [0.0] * nk
                rated = self._rated
                for k in gen_slots:
                    g = gen * rated[k]
                    p = pmax[k]
                    gen_mech[k] = p if p < g else g
                self._fit_charge(gen_mech, link_chg_max)
                for k in slots:
                    m[k] -= gen_mech[k]
        elif standstill:
            if gen > 0.0 and self._ctl.charge_at_idle and self._idle_slots:
                idle_gen = [0.0] * nk
                for k in self._idle_slots:
                    idle_gen[k] = min(gen * self._rated[k], pmax[k])
                sc = min(1.0, _div(self._idle_engine_max_w, sum(idle_gen)))
                idle_gen = [g * sc for g in idle_gen]
                self._fit_charge(idle_gen, link_chg_max)
                for k in slots:
                    m[k] -= idle_gen[k]
        elif soc < soc_max:  # braking, and the battery takes charge
            es_engaged = es_engaged_kin
            regen = list(regen_kin)
            self._fit_charge(regen, link_chg_max)
            for k in slots:
                m[k] -= regen[k]

        motored = es_engaged
        es_slots = self._es_slots
        if traction:
            engine_w = self._engine_power(wheel_w, m, slip)
            if engine_w > engine_max_w:
                self._resolve_shortfall(
                    wheel_w, m, gen_mech or [0.0] * nk, engine_max_w, slip, pmax, eta_path,
                    link_dis_max, soc > soc_min,
                )
                engine_w = self._engine_power(wheel_w, m, slip)
            if engine_w < 0.0:  # min(max(engine_w, 0.0), engine_max_w)
                engine_w = 0.0
            if engine_max_w < engine_w:
                engine_w = engine_max_w
            if engine_w <= _TINY_W and es_slots and self._motor_unfuelled_engine(
                m, pmax, eff, link_dis_max, drag_w, slip
            ):
                motored = True
            if motored:
                engine_w = -drag_w
                engine_on = False
            else:
                es_active = False
                for k in es_slots:
                    if abs(m[k]) > _TINY_W:
                        es_active = True
                engine_on = engine_w > _TINY_W or es_active
            engine_speed = es_speed if (engine_on or motored) else 0.0
        elif standstill:
            engine_w = 0.0
            for x in m:
                if x < 0.0:
                    engine_w -= x
            engine_on = not self._engine_stop or engine_w > _TINY_W
            engine_speed = self._idle if engine_on else 0.0
        elif es_engaged:  # braking through the closed clutch, engine motored
            engine_w = -drag_w
            engine_on = False
            engine_speed = es_speed
        else:  # braking, declutched
            engine_w = 0.0
            engine_on = not self._engine_stop or self._ctl.engine_idles_when_braking
            engine_speed = self._idle if engine_on else 0.0
        if engine_on:
            torque = (
                engine_w / engine_speed
                if (engine_speed > _TINY_W or engine_speed < -_TINY_W) else 0.0
            )
            fuel_g = self._fuel(engine_speed, torque) * dt
        else:
            fuel_g = 0.0

        # forward flow
        coupled = traction or es_engaged
        crank_w = 0.0
        if coupled:
            crank_w = engine_w
            for k in es_slots:
                crank_w += m[k]
        slip_loss_w = (0.0 if crank_w < 0.0 else crank_w) * (1.0 - slip)
        gbin_node = crank_w - slip_loss_w
        for k in self._gbin_slots:
            gbin_node += m[k]
        eta = self._eta_gb
        gbout_node = gbin_node * eta if gbin_node > 0.0 else gbin_node / eta
        for k in self._gbout_slots:
            gbout_node += m[k]
        rear_m = 0.0
        for k in self._rear_slots:
            rear_m += m[k]
        eta = self._eta_fd
        eta_rd = self._eta_rd
        supplied_w = (gbout_node * eta if gbout_node > 0.0 else gbout_node / eta) + (
            rear_m * eta_rd if rear_m > 0.0 else rear_m / eta_rd
        )
        if traction:
            unmet_w = wheel_w - supplied_w
            if unmet_w < 0.0:
                unmet_w = 0.0
        else:
            unmet_w = 0.0
        if braking:
            friction_w = supplied_w - wheel_w
            if friction_w < 0.0:
                friction_w = 0.0
        else:
            friction_w = 0.0
        a = abs(wheel_w)
        missed = unmet_w > 1e-6 * (1.0 if a < 1.0 else a)

        # electrical side and battery
        link_w = 0.0
        motoring = generating = False
        for k in slots:
            x = m[k]
            if x > 0.0:
                link_w += x / eff[k]
                if x > _TINY_W:
                    motoring = True
            else:
                link_w += x * eff[k]
                if x < -_TINY_W:
                    generating = True
        term_w = link_w / eta_c if link_w > 0.0 else link_w * eta_c
        if self._ideal:
            chem_j = term_w * dt
            soc_next = soc - chem_j / self._capacity_j
        else:
            disc = max(ocv * ocv - 4.0 * res * term_w, 0.0)
            current = 2.0 * term_w / (ocv + disc**0.5)
            chem_j = ocv * current * dt
            soc_next = soc - current * dt / (bat.capacity_ah * 3600.0)

        if generating:
            mode = MODE_R if braking else MODE_G
        elif traction:
            mode = (MODE_A if engine_on else MODE_M) if motoring else MODE_E
        else:
            mode = MODE_I if engine_on else MODE_O
        if braking:
            engine_brake_w = drag_w / (self._eta_gb * self._eta_fd) if es_engaged else 0.0
            regenerated_j = (-supplied_w - engine_brake_w) * dt
        else:
            regenerated_j = 0.0
        return _new_step(ScalarStep, (  # ScalarStep(...) without its Python-level __new__
            soc_next, fuel_g, phase, mode, engine_on, wheel_w, unmet_w, missed, term_w,
            chem_j, regenerated_j, friction_w * dt, gear, engine_w, tuple(m),
        ))

    # ------------------------------------------------------------------ helpers
    def _motor_unfuelled_engine(self, m: list[float], pmax: list[float], eff: list[float],
                                link_dis_max: float, drag_w: float, slip: float) -> bool:
        """When the engine-side machines motor while the engine is not needed, they must
        also turn the unfuelled engine: add its drag ``drag_w`` to them (in proportion to
        their spare power, into ``m``) if the clutch is closed and they and the link can
        carry it; True if they do (MODEL.md §6, the batched plant's rule)."""
        nk = len(eff)
        if not any(m[k] > _TINY_W for k in self._es_slots):
            return False
        spare = [0.0] * nk
        for k in self._es_assist_slots:
            spare[k] = max(pmax[k] - m[k], 0.0)
        used_link = 0.0
        for k in self._slots:
            used_link += m[k] / eff[k] if m[k] > 0.0 else m[k] * eff[k]
        spare_link = max(link_dis_max - used_link, 0.0)
        tot = sum(spare)
        frac = _div(drag_w, tot)
        need_link = 0.0
        for k in range(nk):
            need_link += spare[k] * frac / eff[k]
        if slip >= 1.0 and tot >= drag_w and spare_link >= need_link:
            for k in self._slots:
                m[k] += spare[k] * frac
            return True
        return False

    def _fit_charge(self, mech: list[float], link_max: float) -> None:
        """In place: scale generating magnitudes to what the battery takes."""
        eff = self._eff
        elec = sum([mech[k] * eff[k] for k in range(len(mech))])
        scale = (
            link_max / elec if (elec > _TINY_W or elec < -_TINY_W) else 0.0
        ) + (elec <= _TINY_W)
        if not scale < 1.0:  # min(1.0, scale)
            scale = 1.0
        for k in range(len(mech)):
            mech[k] *= scale

    def _engine_power(self, wheel_w: float, m: list[float], slip: float) -> float:
        """Crank power of the engine in a traction step (mirror of Plant._engine_power)."""
        rear = 0.0
        for k in self._rear_slots:
            rear += m[k]
        eta = self._eta_rd
        gbout = wheel_w - (rear * eta if rear > 0.0 else rear / eta)
        eta = self._eta_fd
        gbout = gbout / eta if gbout > 0.0 else gbout * eta
        for k in self._gbout_slots:
            gbout -= m[k]
        eta = self._eta_gb
        gbin = gbout / eta if gbout > 0.0 else gbout * eta
        for k in self._gbin_slots:
            gbin -= m[k]
        crank = gbin / slip if (slip > _TINY_W or slip < -_TINY_W) else 0.0
        for k in self._es_slots:
            crank -= m[k]
        return crank

    def _resolve_shortfall(
        self, wheel_w, m, gen_mech, engine_max_w, slip, pmax, eta_path, link_dis_max,
        can_discharge,
    ) -> None:
        """In place on ``m``: mirror of ``Plant._resolve_shortfall`` for one vehicle."""
        n = len(m)
        no_gen = [m[k] + gen_mech[k] for k in range(n)]
        e_full = self._engine_power(wheel_w, m, slip)
        e_nogen = self._engine_power(wheel_w, no_gen, slip)
        keep = min(max(_div(engine_max_w - e_nogen, e_full - e_nogen), 0.0), 1.0)
        out = [no_gen[k] - gen_mech[k] * keep for k in range(n)]
        still = e_nogen > engine_max_w
        if not (still and can_discharge):
            # no spare assistance: share 0, extra 0, scale 1 (what the general case computes)
            for k in range(n):
                m[k] = out[k] + 0.0
            return
        deficit = (e_nogen - engine_max_w) * slip * (self._eta_gb * self._eta_fd)
        eff = self._eff
        spare = [
            max(pmax[k] - max(out[k], 0.0), 0.0) if self._assist[k] else 0.0
            for k in range(n)
        ]
        share = min(1.0, _div(deficit, sum([spare[k] * eta_path[k] for k in range(n)])))
        used = sum([
            (out[k] / eff[k] if out[k] > 0.0 else out[k] * eff[k]) for k in self._slots
        ])
        extra = [spare[k] * share for k in range(n)]
        elec = sum([extra[k] / eff[k] for k in range(n)])
        scale = min(1.0, _div(max(link_dis_max - used, 0.0), elec) + (elec <= _TINY_W))
        for k in range(n):
            m[k] = out[k] + extra[k] * scale

    # ------------------------------------------------------------------ power split
    # (the full machine/engine power split: mirrors Plant.power_limits / Plant.apply_power;
    # tests/test_plant_scalar.py proves them equal. ``step`` above is untouched by it.)
    _split_memo: tuple | None = None  # (key, value) of step_power's last range

    def _battery_link_limits(self, soc: float):
        """(DC-link discharge limit, DC-link charge limit, OCV, R) at ``soc`` (as ``step``)."""
        bat = self._bat
        dt = self.dt_s
        ocv = res = 0.0
        if bat.model == "ideal":
            dis_term = max(soc - bat.soc_min, 0.0) * bat.capacity_j / dt
            chg_term = max(bat.soc_max - soc, 0.0) * bat.capacity_j / dt
        else:
            ocv = _interp(soc, bat.rint_soc, bat.rint_ocv_v)
            res = _interp(soc, bat.rint_soc, bat.rint_resistance_ohm)
            q_as = bat.capacity_ah * 3600.0
            i_dis = min(max(soc - bat.soc_min, 0.0) * q_as / dt, ocv / (2.0 * res))
            i_chg = max(bat.soc_max - soc, 0.0) * q_as / dt
            dis_term = max(ocv * i_dis - i_dis * i_dis * res, 0.0)
            chg_term = ocv * i_chg + i_chg * i_chg * res
        eta_c = bat.converter_efficiency
        return dis_term * eta_c, chg_term / eta_c, ocv, res

    def _split(self, row, soc: float, link_dis: float, link_chg: float):
        """(low, high, cap1, cap2, c1, c2, absorb) of ``Plant._split`` for one vehicle."""
        (
            braking, traction, _acc, _cru, _still, wheel_w, _es_speed, slip,
            _drag, engine_max_w, _es_eng, pmax, eta_path, _cws, _ces, regen_kin, _gear,
        ) = row
        eff = self._eff
        nk = len(eff)
        zeros = [0.0] * nk
        if traction:
            cap1 = [pmax[k] if self._assist[k] and not self._es[k] else 0.0 for k in range(nk)]
            cap2 = [pmax[k] if self._assist[k] and self._es[k] else 0.0 for k in range(nk)]
            c1, c2 = sum(cap1), sum(cap2)
            e1 = _div(sum([cap1[k] / eff[k] for k in range(nk)]), c1)
            e2 = _div(sum([cap2[k] / eff[k] for k in range(nk)]), c2)
            w1 = _div(sum([cap1[k] * eta_path[k] for k in range(nk)]), c1)
            w2 = _div(sum([cap2[k] * eta_path[k] for k in range(nk)]), c2)
            p_battery = _inverse2(link_dis, c1, e1, c2, e2)
            p_demand = _inverse2(wheel_w, c1, w1, c2, w2)
            high = min(min(c1 + c2, p_battery), p_demand)
            need = wheel_w - self._eta_gb * self._eta_fd * slip * engine_max_w
            gen_cap = [pmax[k] if self._generate[k] else 0.0 for k in range(nk)]
            if need > 0.0:
                low = min(_inverse2(need, c1, w1, c2, w2), high)
            else:
                cg = sum(gen_cap)
                e0 = self._engine_power(wheel_w, zeros, slip)
                e_all = self._engine_power(wheel_w, [-g for g in gen_cap], slip)
                slope = _div(e_all - e0, cg)
                g_engine = max(_div(engine_max_w - e0, slope), 0.0)
                g_battery = _div(link_chg, _div(sum([gen_cap[k] * eff[k] for k in range(nk)]),
                                                cg))
                low = -min(min(cg, g_engine), g_battery)
            return low, high, cap1, cap2, c1, c2, gen_cap
        if braking:
            regen = list(regen_kin) if soc < self._bat.soc_max else list(zeros)
            fitted = list(regen)
            self._fit_charge(fitted, link_chg)
            return -sum(fitted), 0.0, zeros, zeros, 0.0, 0.0, regen
        idle_cap = [
            pmax[k] if self._idle_charger[k] and self._ctl.charge_at_idle else 0.0
            for k in range(nk)
        ]
        ci = sum(idle_cap)
        most = min(min(ci, self._idle_engine_max_w),
                   _div(link_chg, _div(sum([idle_cap[k] * eff[k] for k in range(nk)]), ci)))
        return -most, 0.0, zeros, zeros, 0.0, 0.0, idle_cap

    def power_limits(self, cycle_index: int, t: int, soc: float) -> tuple[float, float]:
        """``Plant.power_limits`` of the step: the (low, high) machine power command [W]."""
        row = self._rows[self._row_of_sample[self._offset[cycle_index] + t]]
        link_dis, link_chg, _, _ = self._battery_link_limits(soc)
        return self._split(row, soc, link_dis, link_chg)[:2]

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
        row = self._rows[self._row_of_sample[self._offset[cycle_index] + t]]
        braking, es_engaged_kin = row[0], row[10]
        # one entry of memory: a caller trying every level at one (step, SOC) -- DP's
        # forward pass -- computes the range once (a pure function of both)
        key = (cycle_index, t, soc)
        if self._split_memo is not None and self._split_memo[0] == key:
            link_dis, ocv, res, split = self._split_memo[1]
        else:
            link_dis, link_chg, ocv, res = self._battery_link_limits(soc)
            split = self._split(row, soc, link_dis, link_chg)
            self._split_memo = (key, (link_dis, ocv, res, split))
        low, high, cap1, cap2, c1, c2, absorb = split
        command = split_command_w(low, high, machine_power_w) if relative else machine_power_w
        applied = min(max(command, low), high)
        motor = max(applied, 0.0)
        take = max(-applied, 0.0)
        s1 = min(1.0, _div(motor, c1))
        s2 = min(max(_div(motor - c1, c2), 0.0), 1.0)
        sa = min(1.0, _div(take, sum(absorb)))
        m = [cap1[k] * s1 + cap2[k] * s2 - absorb[k] * sa for k in range(len(self._eff))]
        es_engaged = braking and soc < self._bat.soc_max and es_engaged_kin
        return self._finish_power(
            row, soc, m, es_engaged, link_dis, ocv, res,
        )

    def _finish_power(self, row, soc, m, es_engaged, link_dis_max, ocv, res) -> ScalarStep:
        """The tail of ``step`` (engine, fuel, power flow, battery, mode) once the machine
        powers ``m`` are set, without the shortfall resolution (mirror of Plant._finish
        with ``shortfall_gen_w=None``)."""
        (
            braking, traction, accelerating, cruising, standstill, wheel_w, es_speed, slip,
            drag_w, engine_max_w, _es_eng, pmax, _eta, _cws, _ces, _regen, gear,
        ) = row
        slots = self._slots
        eff = self._eff
        bat = self._bat
        dt = self.dt_s
        phase = (
            BRAKING if braking else ACCELERATING if accelerating else CRUISING if cruising
            else STANDSTILL
        )
        motored = es_engaged
        if traction:
            engine_w = self._engine_power(wheel_w, m, slip)
            engine_w = min(max(engine_w, 0.0), engine_max_w)
            if engine_w <= _TINY_W and self._es_slots and self._motor_unfuelled_engine(
                m, pmax, eff, link_dis_max, drag_w, slip
            ):
                motored = True
            if motored:
                engine_w = -drag_w
                engine_on = False
            else:
                es_active = False
                for k in self._es_slots:
                    if abs(m[k]) > _TINY_W:
                        es_active = True
                engine_on = engine_w > _TINY_W or es_active
            engine_speed = es_speed if (engine_on or motored) else 0.0
        elif standstill:
            engine_w = 0.0
            for x in m:
                if x < 0.0:
                    engine_w -= x
            engine_on = not self._engine_stop or engine_w > _TINY_W
            engine_speed = self._idle if engine_on else 0.0
        elif es_engaged:
            engine_w = -drag_w
            engine_on = False
            engine_speed = es_speed
        else:
            engine_w = 0.0
            engine_on = not self._engine_stop or self._ctl.engine_idles_when_braking
            engine_speed = self._idle if engine_on else 0.0
        if engine_on:
            fuel_g = self._fuel(engine_speed, _div(engine_w, engine_speed)) * dt
        else:
            fuel_g = 0.0

        coupled = traction or es_engaged
        crank_w = 0.0
        if coupled:
            crank_w = engine_w
            for k in self._es_slots:
                crank_w += m[k]
        slip_loss_w = max(crank_w, 0.0) * (1.0 - slip)
        gbin_node = crank_w - slip_loss_w
        for k in self._gbin_slots:
            gbin_node += m[k]
        gbout_node = _through(gbin_node, self._eta_gb)
        for k in self._gbout_slots:
            gbout_node += m[k]
        rear_m = 0.0
        for k in self._rear_slots:
            rear_m += m[k]
        supplied_w = _through(gbout_node, self._eta_fd) + _through(rear_m, self._eta_rd)
        unmet_w = max(wheel_w - supplied_w, 0.0) if traction else 0.0
        friction_w = max(supplied_w - wheel_w, 0.0) if braking else 0.0
        missed = unmet_w > 1e-6 * max(abs(wheel_w), 1.0)

        link_w = 0.0
        motoring = generating = False
        for k in slots:
            x = m[k]
            if x > 0.0:
                link_w += x / eff[k]
                if x > _TINY_W:
                    motoring = True
            else:
                link_w += x * eff[k]
                if x < -_TINY_W:
                    generating = True
        eta_c = bat.converter_efficiency
        term_w = link_w / eta_c if link_w > 0.0 else link_w * eta_c
        if bat.model == "ideal":
            chem_j = term_w * dt
            soc_next = soc - chem_j / bat.capacity_j
        else:
            disc = max(ocv * ocv - 4.0 * res * term_w, 0.0)
            current = 2.0 * term_w / (ocv + disc**0.5)
            chem_j = ocv * current * dt
            soc_next = soc - current * dt / (bat.capacity_ah * 3600.0)

        if generating:
            mode = MODE_R if braking else MODE_G
        elif traction:
            mode = (MODE_A if engine_on else MODE_M) if motoring else MODE_E
        else:
            mode = MODE_I if engine_on else MODE_O
        if braking:
            engine_brake_w = drag_w / (self._eta_gb * self._eta_fd) if es_engaged else 0.0
            regenerated_j = (-supplied_w - engine_brake_w) * dt
        else:
            regenerated_j = 0.0
        return ScalarStep(
            soc_next, fuel_g, phase, mode, engine_on, wheel_w, unmet_w, missed, term_w,
            chem_j, regenerated_j, friction_w * dt, gear, engine_w, tuple(m),
        )


def _inverse2(y: float, c1: float, s1: float, c2: float, s2: float) -> float:
    """``core._inverse2`` for Python floats."""
    y1 = s1 * c1
    x = _div(y, s1) if y <= y1 else c1 + _div(y - y1, s2)
    return min(x, c1 + c2)
