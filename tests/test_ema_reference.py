"""ControlParams.ema_reference: what EMA is a fraction of while accelerating (docs/model.md,
"What EMA is a fraction of"). Closed forms of each reading on one step, the energy audit
over a cycle, and the readings' documented coincidence at EMA 0 and 100 %."""

from __future__ import annotations

import numpy as np
import pytest

from hev_gym.cycles import load_cycle
from hev_gym.errors import ParameterError
from hev_gym.plant import PlantParams
from hev_gym.plant.core import EMA_REFERENCES, ControlParams, Plant, params_from_mapping
from hev_gym.plant.powertrain import batch_powertrains
from hev_gym.plant.simulation import simulate_batch


def _plant(config: str, ref: str) -> Plant:
    return Plant(batch_powertrains([config], [16.0]),
                 PlantParams(control=ControlParams(ema_reference=ref)))


def test_unknown_reading_is_an_error():
    with pytest.raises(ParameterError, match="ema_reference"):
        ControlParams(ema_reference="demand")
    with pytest.raises(ParameterError, match="ema_reference"):
        params_from_mapping({"control": {"ema_reference": "Wheel"}})
    assert params_from_mapping({"control": {"ema_reference": "envelope"}}).control \
        == ControlParams(ema_reference="envelope")
    assert ControlParams().ema_reference == "wheel"


@pytest.mark.parametrize("config", ["P-4", "C-3", "P-2"])
@pytest.mark.parametrize("ema", [0.25, 0.5])
@pytest.mark.parametrize("v0", [1.0, 8.0])  # slipping clutch at launch, and a closed one
def test_each_reading_in_closed_form(config, ema, v0):
    """The machines' power at the wheels on one accelerating step, for each reading."""
    got = {}
    for ref in ("wheel", "crank", "envelope", "rated-both"):
        plant = _plant(config, ref)
        kin = plant.kinematics(np.array([v0]), np.array([v0 + 0.8]))
        assert kin.accelerating[0]
        res = plant.apply(kin, np.array([0.8]), np.array([ema]), np.array([0.0]))
        got[ref] = float((res.machine_power_w * kin.eta_path).sum())
        wheel = float(kin.wheel_w[0])
        caps = float((kin.assist_cap_ws_w + kin.assist_cap_es_w).sum())
    gb = PlantParams().gearbox
    crank = ema * wheel / (gb.gearbox_efficiency * gb.final_drive_efficiency * kin.slip[0])
    assert got["wheel"] == pytest.approx(min(ema * wheel, caps), rel=1e-12)
    assert got["crank"] == pytest.approx(min(crank, wheel, caps), rel=1e-12)
    assert got["envelope"] == pytest.approx(min(ema * caps, wheel), rel=1e-12)
    # 2 x the configuration's 16 kW rating (the generalised model's two machine slots)
    assert got["rated-both"] == pytest.approx(min(ema * 2 * 16e3, wheel, caps), rel=1e-12)
    # the readings differ where the test says they should (the test can fail)
    assert got["envelope"] != pytest.approx(got["wheel"], rel=1e-6) or ema * caps >= wheel


def test_engine_on_reading_keeps_the_engine_fuelled_while_the_machines_drive():
    """wheel-engine-on: with EMA 100 % on a gentle step the machines carry the demand, the
    engine runs at no load (fuelled) instead of stopping."""
    fuel = {}
    for ref in ("wheel", "wheel-engine-on"):
        plant = _plant("P-4", ref)
        kin = plant.kinematics(np.array([3.0]), np.array([3.5]))
        res = plant.apply(kin, np.array([0.8]), np.array([1.0]), np.array([0.0]))
        assert not res.missed[0]
        fuel[ref] = float(res.fuel_g[0])
        assert res.engine_on[0] == (ref != "wheel")
    assert fuel["wheel"] == 0.0 < fuel["wheel-engine-on"]


@pytest.mark.parametrize("ref", EMA_REFERENCES)
def test_energy_audit_closes_for_every_reading(ref):
    configs = ["P-1", "P-2", "P-4", "SP-1", "C-2", "C-3"]
    plant = Plant(batch_powertrains(configs, [12.0] * len(configs)),
                  PlantParams(control=ControlParams(ema_reference=ref)))
    res = simulate_batch(plant, load_cycle("THESIS-URBAN"), 0.5, 0.0, 0.8)
    assert np.all(res.audit_relative_residual < 1e-9)


def test_readings_coincide_at_no_and_full_assistance():
    """At EMA 0 and 100 % the demand readings give the same fuel (docs/model.md): why the
    ranking at EMA 100 % and Table 7.4 do not depend on them."""
    cyc = load_cycle("THESIS-URBAN")
    for ema in (0.0, 1.0):
        fuel = {ref: simulate_batch(_plant("C-3", ref), cyc, ema, 0.0, 0.8).fuel_g[0]
                for ref in ("wheel", "crank", "envelope")}
        assert fuel["crank"] == pytest.approx(fuel["wheel"], rel=1e-12)
        assert fuel["envelope"] == pytest.approx(fuel["wheel"], rel=1e-12)
    half = {ref: simulate_batch(_plant("C-3", ref), cyc, 0.25, 0.0, 0.8).fuel_g[0]
            for ref in ("wheel", "envelope")}
    # 16 kW machines: the envelope reading assists more
    assert half["envelope"] < half["wheel"] * 0.99


@pytest.mark.parametrize("config", ["P-2", "P-4", "SP-1", "C-3"])
def test_rated_both_saturates_single_machines_at_half(config):
    """rated-both: a one-machine configuration is asked 2 x its rating x EMA, so from EMA 50 %
    on its machine is at its envelope at every accelerating step -- fuel stops falling at
    50 % for every rating, as in the thesis' Appendix A; C-3's two machines keep going."""
    cyc = load_cycle("THESIS-URBAN")
    for kw in (8.0, 16.0):
        plant = Plant(batch_powertrains([config] * 3, [kw] * 3),
                      PlantParams(control=ControlParams(ema_reference="rated-both")))
        fuel = simulate_batch(plant, [cyc] * 3, [0.25, 0.5, 1.0], 0.0, 0.8).fuel_g
        assert fuel[1] < fuel[0]
        if config == "C-3":
            assert fuel[2] < fuel[1] * 0.95
        else:
            assert fuel[2] == pytest.approx(fuel[1], rel=1e-12)
