"""Baseline power-management policies (``hev_gym.baselines``).

Installed as ``hev_gym.baselines`` (see ``pyproject.toml``), above the plant, cycles and envs
and below the trained agents (``docs/baselines.md``):

``thesis``: the thesis' smart controller (Tables 7.1-7.3, driving-mode recognition) and Fig. 6.16's
schedules; ``constant``: constant (EMA, GEN) policies; ``rules``, ``ecms``, ``ecms_split``:
the classic strategies; ``dp``: the dynamic-programming optimum over the (EMA, GEN) grid or
the power split (``docs/dp.md``); ``evaluate``: the evaluation protocol.
"""

from hev_gym.baselines.constant import ConstantPolicy as ConstantPolicy
from hev_gym.baselines.dp import DPPolicy as DPPolicy
from hev_gym.baselines.dp import DPResult as DPResult
from hev_gym.baselines.dp import solve_dp as solve_dp
from hev_gym.baselines.thesis import ModeSchedule as ModeSchedule
from hev_gym.baselines.thesis import PowerManagerTable as PowerManagerTable
from hev_gym.baselines.thesis import ThesisAutoController as ThesisAutoController
from hev_gym.baselines.thesis import ThesisController as ThesisController
