"""The quasi-static HEV plant: pure, batched functions over numpy arrays of shape (N,).

* :mod:`~hev_gym.plant.vehicle` – road load and ideal brake distribution
* :mod:`~hev_gym.plant.gearbox` – 5-speed gearbox and shift schedule
* :mod:`~hev_gym.plant.engine` – the calibrated diesel model and measured-map loader
* :mod:`~hev_gym.plant.machine` – electric-machine envelope and efficiency
* :mod:`~hev_gym.plant.battery` – ideal and internal-resistance battery
* :mod:`~hev_gym.plant.powertrain` – declarative powertrain specs and their batched form
* :mod:`~hev_gym.plant.core` – the plant: parameters, kinematics, the step and its energy audit
* :mod:`~hev_gym.plant.kernel` – the step compiled (numba), the one implementation every
  caller runs
* :mod:`~hev_gym.plant.simulation` – running cycles with constant (EMA, GEN)

The names below are imported from their modules on first use, so that reading a
configuration (``hev-gym configs``) does not load numba and the compiled step.
"""

from typing import TYPE_CHECKING

from hev_gym.lazy import lazy_exports

__getattr__, __dir__ = lazy_exports(__name__, {
    **dict.fromkeys(("MODE_LETTERS", "PHASE_NAMES", "Candidates", "ControlParams",
                     "EnergyAudit", "Plant", "PlantParams", "StepResult", "load_params"),
                    "hev_gym.plant.core"),
    **dict.fromkeys(("MachineSpec", "PowertrainSpec", "batch_powertrains", "get_config",
                     "list_configs", "load_spec_file"), "hev_gym.plant.powertrain"),
    **dict.fromkeys(("SimulationResult", "simulate", "simulate_batch"),
                    "hev_gym.plant.simulation"),
})

if TYPE_CHECKING:
    from hev_gym.plant.core import (
        MODE_LETTERS,
        PHASE_NAMES,
        Candidates,
        ControlParams,
        EnergyAudit,
        Plant,
        PlantParams,
        StepResult,
        load_params,
    )
    from hev_gym.plant.powertrain import (
        MachineSpec,
        PowertrainSpec,
        batch_powertrains,
        get_config,
        list_configs,
        load_spec_file,
    )
    from hev_gym.plant.simulation import SimulationResult, simulate, simulate_batch

__all__ = [
    "MODE_LETTERS",
    "PHASE_NAMES",
    "Candidates",
    "ControlParams",
    "EnergyAudit",
    "MachineSpec",
    "Plant",
    "PlantParams",
    "PowertrainSpec",
    "SimulationResult",
    "StepResult",
    "batch_powertrains",
    "get_config",
    "list_configs",
    "load_params",
    "load_spec_file",
    "simulate",
    "simulate_batch",
]
