"""Baseline power-management policies (``hev_gym.baselines``).

Installed as ``hev_gym.baselines`` (see ``pyproject.toml``). The thesis' smart controller,
the classic strategies and the dynamic-programming optimum land here (issue 4). Until then
the plant is driven directly with constant (EMA, GEN) actions: ``hev_gym.simulate``.

``thesis``: the thesis' smart controller (Tables 7.1-7.3, driving-mode recognition) and Fig. 6.16's
schedules; ``constant``: constant (EMA, GEN) policies (``docs/baselines.md``).
``dp``: the dynamic-programming optimum over the (EMA, GEN) grid (``docs/dp.md``).
"""

from hev_gym.baselines.constant import ConstantPolicy as ConstantPolicy
from hev_gym.baselines.dp import DPPolicy as DPPolicy
from hev_gym.baselines.dp import DPResult as DPResult
from hev_gym.baselines.dp import solve_dp as solve_dp
from hev_gym.baselines.thesis import ModeSchedule as ModeSchedule
from hev_gym.baselines.thesis import PowerManagerTable as PowerManagerTable
from hev_gym.baselines.thesis import ThesisAutoController as ThesisAutoController
from hev_gym.baselines.thesis import ThesisController as ThesisController
