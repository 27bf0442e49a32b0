"""Training configurations: one TOML file per algorithm, defaults shipped in ``hyperparams/``.

A file holds the run's settings at the top level and the algorithm's stable-baselines3
keyword arguments under ``[model]`` (``[model.policy_kwargs]`` for the network); ``[env]``
adds env keyword arguments (observation options, reward weights). Unknown keys are errors,
and so are ``[model]`` keys the algorithm does not take::

    algo = "ppo"
    num_envs = 16
    [model]
    learning_rate = 3e-4
    [model.policy_kwargs]
    net_arch = [64, 64]

``hev-gym train --hyperparams FILE`` replaces the shipped file; a file need only hold what
it changes (missing keys keep the shipped defaults of its ``algo``).
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import inspect
import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hev_gym.errors import ParameterError
from hev_gym.params import read_toml

__all__ = ["ALGOS", "DISCRETE_ALGOS", "TrainConfig", "algo_class", "load_train_config"]

#: algorithm name -> stable-baselines3 class name
ALGOS: dict[str, str] = {"ppo": "PPO", "sac": "SAC", "td3": "TD3", "dqn": "DQN"}
#: algorithms that act on the thesis tables' discrete action set
DISCRETE_ALGOS = frozenset({"dqn"})
#: env keyword arguments the training run sets itself (not allowed under [env])
_RUN_ENV_KEYS = frozenset({"config", "em_kw", "cycle", "soc_init", "soc_target", "render_mode"})


#: the most sub-envs of one training run's vector env (each holds its rollout buffer rows)
MAX_NUM_ENVS = 4096
#: the most ``cycle_speedups`` factors (each adds a copy of the training cycles)
MAX_CYCLE_SPEEDUPS = 8

@dataclass(frozen=True)
class TrainConfig:
    """One algorithm's training settings (see the module docstring)."""

    algo: str
    num_envs: int = 16
    soc_init: tuple[float, float] = (0.65, 0.95)
    reward_scale: float = 0.1
    soc_shaping: float = 0.0
    soc_target: float = 0.8
    eval_every_steps: int = 100_000
    checkpoint_every_steps: int = 100_000
    #: a baseline to clone before learning (agents/warm_start.py); "" for none
    warm_start: str = ""
    warm_start_socs: int = 5  #: initial SOCs per training cycle of the warm start
    warm_start_epochs: int = 30  #: least-squares passes over the warm start's steps
    #: also train on the training cycles time-compressed by each factor, those the powertrain
    #: follows (``hev_gym.agents.protocol.training_cycles``); () for the cycles alone
    cycle_speedups: tuple[float, ...] = ()
    env: Mapping[str, Any] = field(default_factory=dict)
    model: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ParameterError(f"unknown algo {self.algo!r}; valid: {', '.join(ALGOS)}")
        from hev_gym.params import MAX_TIMESTEPS, check_int

        check_int("num_envs", self.num_envs, 1, MAX_NUM_ENVS)  # the vector env's sub-envs
        for name in ("eval_every_steps", "checkpoint_every_steps"):
            check_int(name, getattr(self, name), 1, MAX_TIMESTEPS)
        check_int("warm_start_socs", self.warm_start_socs, 1, 100)
        check_int("warm_start_epochs", self.warm_start_epochs, 1, 10_000)
        lo_hi = tuple(self.soc_init)
        if len(lo_hi) != 2 or not all(isinstance(v, (int, float)) for v in lo_hi) \
                or not 0.0 <= lo_hi[0] <= lo_hi[1] <= 1.0:
            raise ParameterError(f"soc_init must be [low, high] in [0, 1], got {self.soc_init!r}")
        object.__setattr__(self, "soc_init", (float(lo_hi[0]), float(lo_hi[1])))
        speedups = self.cycle_speedups
        if not (isinstance(speedups, (list, tuple)) and len(speedups) <= MAX_CYCLE_SPEEDUPS
                and all(isinstance(k, (int, float)) and not isinstance(k, bool)
                        and math.isfinite(k) and 1.0 < k <= 2.0 for k in speedups)):
            raise ParameterError(
                f"cycle_speedups must be a list of at most {MAX_CYCLE_SPEEDUPS} factors in "
                f"(1, 2], got {speedups!r}")
        object.__setattr__(self, "cycle_speedups", tuple(float(k) for k in speedups))
        if not (isinstance(self.reward_scale, (int, float)) and math.isfinite(self.reward_scale)
                and self.reward_scale > 0):
            raise ParameterError(f"reward_scale must be a number > 0, got {self.reward_scale!r}")
        if not (isinstance(self.soc_shaping, (int, float)) and math.isfinite(self.soc_shaping)
                and self.soc_shaping >= 0):
            raise ParameterError(f"soc_shaping must be a number >= 0, got {self.soc_shaping!r}")
        if not (isinstance(self.soc_target, (int, float)) and 0.0 <= self.soc_target <= 1.0):
            raise ParameterError(f"soc_target must be a number in [0, 1], got {self.soc_target!r}")
        clash = sorted(set(self.env) & _RUN_ENV_KEYS)
        if clash:
            raise ParameterError(
                f"[env] must not set {', '.join(clash)}: the training run sets them "
                "(--config, --em-kw, --cycles; soc_init and soc_target at the top level)"
            )
        if self.discrete and self.env.get("action_type", "ema_gen") != "ema_gen":
            raise ParameterError(
                f"algo {self.algo!r} acts on the thesis' discrete (EMA, GEN) grid: [env] "
                f"action_type must be 'ema_gen', got {self.env['action_type']!r}"
            )
        _check_model_kwargs(self.algo, self.model)
        if not isinstance(self.warm_start, str):
            raise ParameterError(f"warm_start must be a baseline's name or '', got "
                                 f"{self.warm_start!r}")
        if self.warm_start and self.algo != "ppo":
            raise ParameterError(f"warm_start clones a baseline into PPO's policy; algo is "
                                 f"{self.algo!r}")

    @property
    def discrete(self) -> bool:
        """Whether the agent acts on the thesis' 25 discrete actions."""
        return self.algo in DISCRETE_ALGOS

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["soc_init"] = list(self.soc_init)
        d["cycle_speedups"] = list(self.cycle_speedups)
        return d


def algo_class(algo: str):
    """The stable-baselines3 class of ``algo`` (imports stable-baselines3)."""
    if algo not in ALGOS:
        raise ParameterError(f"unknown algo {algo!r}; valid: {', '.join(ALGOS)}")
    import stable_baselines3

    return getattr(stable_baselines3, ALGOS[algo])


def _check_model_kwargs(algo: str, model: Mapping[str, Any]) -> None:
    if not isinstance(model, Mapping):
        raise ParameterError(f"[model] must be a table, got {type(model).__name__}")
    params = inspect.signature(algo_class(algo).__init__).parameters
    # set by the training run itself
    reserved = {"env", "seed", "tensorboard_log", "verbose", "device", "_init_setup_model"}
    valid = sorted(set(params) - reserved)
    unknown = sorted(set(model) - set(valid))
    if unknown:
        raise ParameterError(
            f"[model]: unknown or reserved {ALGOS[algo]} argument(s) {', '.join(unknown)}; "
            f"valid: {', '.join(valid)}"
        )
    kwargs = model.get("policy_kwargs", {})
    if isinstance(kwargs, Mapping) and "net_arch" in kwargs:
        _check_net_arch(kwargs["net_arch"])


#: the most weights between the hidden layers of one network (net_arch): 4e7 (160 MB of
#: float32, before the optimizer's copies); the shipped agents' [64, 64] have 4096
MAX_NET_WEIGHTS = 40_000_000


def _check_net_arch(net_arch: Any) -> None:
    """Refuse a ``net_arch`` that is not layer widths (integers >= 1) or whose network
    could not be allocated (more than :data:`MAX_NET_WEIGHTS`), before torch tries."""
    nets = net_arch.values() if isinstance(net_arch, Mapping) else [net_arch]
    for widths in nets:
        if not isinstance(widths, (list, tuple)) or not all(
                isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in widths):
            raise ParameterError(f"[model.policy_kwargs] net_arch must be a list of layer "
                                 f"widths (integers >= 1) or a table of such lists, got "
                                 f"{net_arch!r}")
        weights = sum(a * b for a, b in itertools.pairwise(widths))
        if weights > MAX_NET_WEIGHTS or max(widths, default=0) > MAX_NET_WEIGHTS:
            raise ParameterError(f"[model.policy_kwargs] net_arch {list(widths)} has "
                                 f"{weights:,} weights between its layers, more than the "
                                 f"{MAX_NET_WEIGHTS:,} a network may have here")


def _shipped(algo: str) -> dict[str, Any]:
    res = importlib.resources.files("hev_gym.agents").joinpath("hyperparams", f"{algo}.toml")
    with importlib.resources.as_file(res) as path:
        return read_toml(path, "hyper-parameter file", ParameterError)


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k),
                                                                           Mapping) else v
    return out


def load_train_config(algo: str, path: str | Path | None = None) -> TrainConfig:
    """The shipped configuration of ``algo``, with the file ``path`` (if given) over it."""
    if algo not in ALGOS:
        raise ParameterError(f"unknown algo {algo!r}; valid: {', '.join(ALGOS)}")
    values = _shipped(algo)
    if path is not None:
        over = read_toml(path, "hyper-parameter file", ParameterError)
        if over.get("algo", algo) != algo:
            raise ParameterError(
                f"{path}: the file is for algo {over['algo']!r}, but --algo is {algo!r}"
            )
        values = _merge(values, over)
    valid = [f.name for f in dataclasses.fields(TrainConfig)]
    unknown = sorted(set(values) - set(valid))
    if unknown:
        where = path or f"hyperparams/{algo}.toml"
        raise ParameterError(
            f"{where}: unknown key(s) {', '.join(unknown)}; valid: {', '.join(valid)}"
        )
    return TrainConfig(**values)
