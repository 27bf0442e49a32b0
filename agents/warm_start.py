"""A warm start by behaviour cloning: before reinforcement learning, the policy is fitted to a
baseline's actions on the training cycles (never the test cycles).

``warm_start = "aecms-split"`` in a training configuration drives that baseline
(:data:`hev_gym.baselines.evaluate.POLICIES`) once over every training cycle from
``warm_start_socs`` initial SOCs spread over the run's ``soc_init`` range, with the env the
agent trains on (its observation, action type and reward), and records each step's
observation, the baseline's action and the learner's reward. The policy's mean action is then
fitted to the actions and its value function to the discounted returns (least squares,
``warm_start_epochs`` passes), so the reinforcement learning that follows starts from the
baseline's behaviour with values that fit it. PPO only (its Gaussian policy's mean is the
deterministic action).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hev_gym.agents.config import TrainConfig
from hev_gym.errors import ParameterError

__all__ = ["WarmStartData", "collect", "fit"]

ENV_ID = "hev_gym/PowerManager-v0"
_BATCH = 256
_LEARNING_RATE = 1e-3


class WarmStartData:
    """The teacher's steps: observations (S, D), actions (S, A), discounted returns (S,)."""

    def __init__(self, obs: np.ndarray, actions: np.ndarray, returns: np.ndarray) -> None:
        self.obs, self.actions, self.returns = obs, actions, returns

    def __len__(self) -> int:
        return len(self.obs)


def collect(cfg: TrainConfig, config: str, em_kw: float, cycles: Sequence[str],
            gamma: float) -> WarmStartData:
    """Drive the baseline ``cfg.warm_start`` over ``cycles`` (see the module docstring)."""
    import gymnasium as gym

    from hev_gym.baselines.evaluate import POLICIES
    from hev_gym.cycles import load_cycle

    if cfg.warm_start not in POLICIES:
        raise ParameterError(
            f"warm_start {cfg.warm_start!r} is not a baseline; valid: {', '.join(POLICIES)}"
        )
    make_policy, extra_env = POLICIES[cfg.warm_start]
    lo, hi = cfg.soc_init
    n = cfg.warm_start_socs
    socs = np.linspace(lo, hi, n) if n > 1 else [0.5 * (lo + hi)]
    obs_all, act_all, ret_all = [], [], []
    for name in cycles:
        cycle = load_cycle(name)
        for soc0 in socs:
            kwargs = {"config": config, "em_kw": em_kw, "cycle": cycle,
                      "soc_init": float(soc0), "soc_target": cfg.soc_target, **dict(cfg.env)}
            if extra_env is not None:
                kwargs.update(extra_env(cycle))
            env = gym.make(ENV_ID, **kwargs)
            if env.unwrapped.settings.action_type != cfg.env.get("action_type", "ema_gen"):
                raise ParameterError(
                    f"warm_start {cfg.warm_start!r} acts with action_type="
                    f"{env.unwrapped.settings.action_type!r}; the agent trains with "
                    f"{cfg.env.get('action_type', 'ema_gen')!r}"
                )
            teacher = make_policy(env, cycle)
            obs, _ = env.reset(seed=0)
            rewards = []
            while True:
                action, _ = teacher.predict(obs, deterministic=True)
                obs_all.append(obs)
                act_all.append(np.asarray(action, dtype=np.float32).reshape(-1))
                obs, reward, terminated, truncated, _ = env.step(action)
                rewards.append(float(reward) * cfg.reward_scale)
                if terminated or truncated:
                    break
            env.close()
            ret = np.empty(len(rewards))
            acc = 0.0
            for i in range(len(rewards) - 1, -1, -1):
                acc = rewards[i] + gamma * acc
                ret[i] = acc
            ret_all.append(ret)
    return WarmStartData(np.asarray(obs_all, dtype=np.float32),
                         np.asarray(act_all, dtype=np.float32),
                         np.concatenate(ret_all).astype(np.float32))


def fit(model: Any, data: WarmStartData, epochs: int, seed: int) -> dict[str, float]:
    """Fit ``model``'s (PPO) policy mean to the actions and its values to the returns;
    returns the last pass' mean squared errors (``action``, ``value``)."""
    import torch

    policy = model.policy
    obs = torch.as_tensor(data.obs)
    actions = torch.as_tensor(data.actions)
    returns = torch.as_tensor(data.returns)
    opt = torch.optim.Adam(policy.parameters(), lr=_LEARNING_RATE)
    rng = np.random.default_rng(seed)
    errors = {"action": float("nan"), "value": float("nan")}
    policy.set_training_mode(True)
    for _ in range(epochs):
        order = rng.permutation(len(data))
        sums = np.zeros(2)
        for start in range(0, len(order), _BATCH):
            idx = torch.as_tensor(order[start:start + _BATCH])
            dist = policy.get_distribution(obs[idx])
            action_err = ((dist.distribution.mean - actions[idx]) ** 2).mean()
            value_err = ((policy.predict_values(obs[idx]).squeeze(-1) - returns[idx]) ** 2).mean()
            opt.zero_grad()
            (action_err + value_err).backward()
            opt.step()
            sums += (action_err.item() * len(idx), value_err.item() * len(idx))
        errors = {"action": sums[0] / len(data), "value": sums[1] / len(data)}
    policy.set_training_mode(False)
    return errors
