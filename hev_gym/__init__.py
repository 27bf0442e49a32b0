"""hev-gym: a quasi-static hybrid-electric-vehicle plant and driving cycles for HEV energy
management, after the Ford Tourneo Connect study of *Design of Smart Controllers for Hybrid
Electric Vehicles* (M.Sc. thesis, METU).

Quick use::

    import hev_gym
    cycle = hev_gym.load_cycle("NEDC")
    result = hev_gym.simulate("C-3", cycle, em_kw=16, ema=1.0, gen=0.0)
    result["fuel_l_per_100km"], result["delta_soc"]
"""

from typing import TYPE_CHECKING

from hev_gym import envs as _envs  # noqa: F401 (registers hev_gym/PowerManager-v0)
from hev_gym.cycles import Cycle, CycleError, list_cycles, load_cycle, read_cycle_csv
from hev_gym.errors import ConfigError, HevGymError, ParameterError
from hev_gym.lazy import lazy_exports

# the plant's names load the compiled step (numba) when first used, not on import (through
# hev_gym.plant, which knows the module of each)
__getattr__, __dir__ = lazy_exports(__name__, dict.fromkeys(
    ("Plant", "PlantParams", "load_params", "PowertrainSpec", "batch_powertrains",
     "get_config", "list_configs", "simulate", "simulate_batch"), "hev_gym.plant"))

if TYPE_CHECKING:
    from hev_gym.plant import (
        Plant,
        PlantParams,
        PowertrainSpec,
        batch_powertrains,
        get_config,
        list_configs,
        load_params,
        simulate,
        simulate_batch,
    )

__version__ = "0.1.0.dev0"

__all__ = [
    "ConfigError",
    "Cycle",
    "CycleError",
    "HevGymError",
    "ParameterError",
    "Plant",
    "PlantParams",
    "PowertrainSpec",
    "__version__",
    "batch_powertrains",
    "get_config",
    "list_configs",
    "list_cycles",
    "load_cycle",
    "load_params",
    "read_cycle_csv",
    "simulate",
    "simulate_batch",
]
