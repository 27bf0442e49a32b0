"""Training pipeline and pretrained agents (``hev_gym.agents``, the ``[train]`` extra).

Installed as ``hev_gym.agents`` (see ``pyproject.toml``); populated by issue 5.
"""
