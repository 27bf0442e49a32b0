"""Training pipeline and pretrained agents (``hev_gym.agents``, the ``[train]`` extra).

Installed as ``hev_gym.agents`` (see ``pyproject.toml``). Importing it makes
:func:`hev_gym.baselines.evaluate.evaluate` accept the trained agents as policies,
``agent:PATH.zip`` and ``pretrained`` (:func:`hev_gym.agents.artifact.load_policy`): the
baselines sit below the agents and never import them.
"""

from hev_gym.agents.artifact import load_policy as _load_policy
from hev_gym.baselines.evaluate import register_policy_loader as _register

_register("agent:", _load_policy, usage="agent:PATH.zip")
_register("pretrained", _load_policy)
