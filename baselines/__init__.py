"""Baseline power-management policies (``hev_gym.baselines``).

Installed as ``hev_gym.baselines`` (see ``pyproject.toml``). The thesis' smart controller,
the classic strategies and the dynamic-programming optimum land here (issue 4). Until then
the plant is driven directly with constant (EMA, GEN) actions: ``hev_gym.simulate``.
"""
