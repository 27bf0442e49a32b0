"""The equivalent consumption minimisation strategy (ECMS) and its adaptive variant.

At every step, ECMS picks the (EMA, GEN) of a grid that minimises the *equivalent* fuel

    fuel_g + s * battery_energy_j / LHV          (battery energy + when discharging)

evaluated on the plant for the step the observation describes (speed now and the upcoming
acceleration; the shipped cycles are flat, so the grade is taken as zero). ``s`` is the
equivalence factor: ``ECMSPolicy`` keeps it constant — :func:`tune_equivalence_factor` finds
the one that makes a cycle charge-sustaining — and ``AdaptiveECMSPolicy`` (A-ECMS) corrects
it with SOC feedback, ``s = s0 + kp * (soc_target - soc)``, which needs no tuning per cycle.
Both follow stable-baselines3's ``predict`` protocol.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from hev_gym.baselines.constant import as_batch
from hev_gym.baselines.evaluate import run_episode
from hev_gym.envs.reader import ObservationReader, env_settings, trace_observations
from hev_gym.errors import ParameterError
from hev_gym.plant.core import Plant, StepTable
from hev_gym.plant.powertrain import batch_powertrains
from hev_gym.plant.simulation import CHARGE_SUSTAINING_TOLERANCE, SOC_CORRECTION_EFFICIENCY

#: the equivalence factor of the SOC correction (fuel per battery energy at 0.3078)
S_NOMINAL = 1.0 / SOC_CORRECTION_EFFICIENCY
#: A-ECMS' base factor: what :func:`tune_equivalence_factor` finds for C-3 at 16 kW from
#: SOC 0.8 (THESIS-URBAN 2.74, NEDC 2.65), measured once, not per cycle
S0_ADAPTIVE = 2.7
#: how many steps' kinematics an :class:`ECMSPolicy` keeps beyond its env's cycles', by speeds
#: (observations of other traces: a cycle given at reset, a batch of a vector env's)
KINEMATICS_MEMO_SIZE = 1024
#: the most samples of the env's cycles an :class:`ECMSPolicy` tabulates ahead (about 18 h of
#: driving at 1 s, some 30 MB); longer traces are tabulated as they are observed
TRACE_STEPS_MAX = 1 << 16


class ECMSPolicy:
    """ECMS with a constant equivalence factor ``s`` over an (EMA, GEN) grid.

    :param env: the PowerManager env (or vector env / wrapper) whose observations it reads.
    :param s: equivalence factor (dimensionless; default the SOC correction's 1/0.3078).
    :param ema_levels, gen_levels: grid sizes (evenly spaced in [0, 1]).
    """

    def __init__(self, env: Any, s: float = S_NOMINAL, ema_levels: int = 9,
                 gen_levels: int = 5) -> None:
        settings = env_settings(env)
        if not (isinstance(s, (int, float)) and math.isfinite(s)):
            raise ParameterError(f"s must be a finite number, got {s!r}")
        for name, n in (("ema_levels", ema_levels), ("gen_levels", gen_levels)):
            if not (isinstance(n, int) and n >= 1):
                raise ParameterError(f"{name} must be an integer >= 1, got {n!r}")
        self.s = float(s)
        self.settings = settings
        self._reader = ObservationReader(settings.fields)
        ema, gen = np.meshgrid(np.linspace(0, 1, ema_levels) if ema_levels > 1 else [0.0],
                               np.linspace(0, 1, gen_levels) if gen_levels > 1 else [0.0],
                               indexing="ij")
        self.actions = np.stack([ema.ravel(), gen.ravel()], axis=1)
        self._ema, self._gen = ema.ravel().copy(), gen.ravel().copy()
        self._lhv = settings.params.fuel.lhv_j_per_g
        self._plants: dict[int, Plant] = {}
        # every step's kinematics, tabulated, by the speeds the observation gives: those of
        # the env's cycles computed at once here (the plant step's costliest part, done one
        # step at a time otherwise), others as they come
        self._trace_steps = self._tabulate_trace()
        self._kinematics_by_speeds: dict[tuple[bytes, bytes], StepTable] = {}

    @property
    def name(self) -> str:
        return "ecms"

    def _plant(self, n_obs: int) -> Plant:
        """A plant of one vehicle per observation (the step's kinematics)."""
        plant = self._plants.get(n_obs)
        if plant is None:
            s = self.settings
            plant = Plant(batch_powertrains([s.config] * n_obs, s.em_kw), s.params, s.engine)
            self._plants[n_obs] = plant
        return plant

    def _speeds(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The speeds [m/s] at the start and the end of the step each observation
        describes (its speed and the upcoming acceleration)."""
        v0 = self._reader.physical(obs, "speed_mps")
        v1 = np.maximum(v0 + self._reader.physical(obs, "accel_mps2") * self.settings.dt_s, 0.0)
        return v0, v1

    def _tabulate_trace(self) -> dict[tuple[bytes, bytes], StepTable]:
        """The tabulated kinematics of every step of the env's cycles, by the speeds of one
        observation (:func:`~hev_gym.envs.reader.trace_observations`)."""
        s = self.settings
        if sum(c.speed_mps.size for c in s.cycles) > TRACE_STEPS_MAX:
            return {}
        obs, _ = as_batch(trace_observations(s), self._reader.dim)
        v0, v1 = self._speeds(obs)
        plant = Plant(batch_powertrains([s.config] * len(obs), s.em_kw), s.params, s.engine)
        table = plant.tabulate(plant.kinematics(v0, v1, 0.0, s.dt_s))
        return {(v0[k:k + 1].tobytes(), v1[k:k + 1].tobytes()): table[k]
                for k in range(len(obs))}

    def _kinematics(self, plant: Plant, v0: np.ndarray, v1: np.ndarray) -> StepTable:
        """``plant``'s tabulated kinematics of the observations' steps (speeds ``v0`` to
        ``v1``, zero grade), computed once per distinct speeds."""
        key = (v0.tobytes(), v1.tobytes())
        kin = self._trace_steps.get(key)
        if kin is None:
            kin = self._kinematics_by_speeds.get(key)
        if kin is None:
            if len(self._kinematics_by_speeds) >= KINEMATICS_MEMO_SIZE:
                self._kinematics_by_speeds.clear()
            kin = plant.tabulate(plant.kinematics(v0, v1, 0.0, self.settings.dt_s))
            self._kinematics_by_speeds[key] = kin
        return kin

    def equivalence_factor(self, soc: np.ndarray) -> np.ndarray:
        return np.full(soc.shape, self.s)

    def with_factor(self, s: float) -> ECMSPolicy:
        """This policy with the equivalence factor ``s`` (A-ECMS: its base factor ``s0``),
        sharing its tabulated steps (they do not depend on ``s``)."""
        if not (isinstance(s, (int, float)) and math.isfinite(s)):
            raise ParameterError(f"s must be a finite number, got {s!r}")
        other = copy.copy(self)
        other.s = float(s)
        return other

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        obs, single = as_batch(observation, self._reader.dim)
        soc = self._reader.physical(obs, "soc")
        v0, v1 = self._speeds(obs)
        plant = self._plant(len(obs))
        steps = plant.candidates(self._kinematics(plant, v0, v1), soc, self._ema, self._gen,
                                 self.settings.dt_s)
        s = self.equivalence_factor(soc)[:, np.newaxis]
        cost = steps.fuel_g + s * steps.battery_chemical_j / self._lhv
        best = cost.argmin(axis=1)
        action = self.actions[best].astype(np.float32)
        return (action[0] if single else action), state


class AdaptiveECMSPolicy(ECMSPolicy):
    """A-ECMS: ``s = s0 + kp * (soc_target - soc)``; holds SOC near its target without
    tuning per cycle, but cannot spend beforehand what a cycle's last deceleration
    regenerates (measured: C-3 NEDC ends +0.12, nearly all of it in the final stop from
    120 km/h; kp = 100 changes nothing there) — docs/baselines.md.

    :param soc_target: default the env's initial SOC (the middle of its range).
    :param kp: SOC feedback gain [1 per unit SOC].
    """

    def __init__(self, env: Any, s0: float = S0_ADAPTIVE, kp: float = 20.0,
                 soc_target: float | None = None, ema_levels: int = 9,
                 gen_levels: int = 5) -> None:
        super().__init__(env, s0, ema_levels, gen_levels)
        lo, hi = self.settings.soc_init
        self.soc_target = 0.5 * (lo + hi) if soc_target is None else float(soc_target)
        if not (isinstance(kp, (int, float)) and math.isfinite(kp) and kp >= 0):
            raise ParameterError(f"kp must be a finite number >= 0, got {kp!r}")
        self.kp = float(kp)

    @property
    def name(self) -> str:
        return "aecms"

    def equivalence_factor(self, soc: np.ndarray) -> np.ndarray:
        return self.s + self.kp * (self.soc_target - soc)


#: :func:`tune_equivalence_factor`'s slack: its bracket after k episodes is at most as wide
#: as bisection's after k - this many (ITP's n0; chosen by the episodes it needs on the
#: benchmark's training cycles, docs/baselines.md)
TUNING_SLACK_EPISODES = 2


def factor_policies(**kwargs: Any) -> Callable[[gym.Env, float], ECMSPolicy]:
    """``make(env, s)``: an :class:`ECMSPolicy` (with ``kwargs``) of the equivalence factor
    ``s`` on ``env``: the first call builds it, tabulating the steps of the env's cycles, the
    later ones are :meth:`~ECMSPolicy.with_factor` of it (one env: the same steps). What
    :func:`tune_equivalence_factor` tries, and the policy of the factor it finds."""
    first: list[ECMSPolicy] = []

    def make(env: gym.Env, s: float) -> ECMSPolicy:
        if not first:
            first.append(ECMSPolicy(env, s, **kwargs))
            return first[0]
        return first[0].with_factor(s)

    return make


def tune_equivalence_factor(env: gym.Env, low: float = 0.5, high: float = 8.0,
                            tolerance: float = CHARGE_SUSTAINING_TOLERANCE,
                            iterations: int = 14,
                            make_policy: Callable[[gym.Env, float], Any] | None = None,
                            **kwargs: Any) -> tuple[float, dict]:
    """The constant ``s`` that ends the env's episode charge-sustaining: the search stops at
    the first episode with |dSOC| <= tolerance / 2, after at most ``iterations`` episodes.

    A larger ``s`` makes battery energy dearer, so dSOC rises with ``s`` (in steps: the
    candidate actions are discrete). The search keeps a bracket ``[lo, hi]`` of ``s`` with
    dSOC < 0 at ``lo`` and > 0 at ``hi`` and tries, by ITP (interpolate, truncate, project;
    Oliveira & Takahashi, ACM TOMS 47(1), 2020), near where the straight line through the
    two ends' dSOC crosses zero, nudged towards the bracket's middle and kept close enough
    to it that the bracket after k episodes is never wider than bisection's after
    k - :data:`TUNING_SLACK_EPISODES`, whatever the steps of dSOC(s). Until both ends have
    been run it bisects.

    ``make_policy(env, s)`` builds the controller of a given ``s`` (default
    :class:`ECMSPolicy` over the (EMA, GEN) grid, with ``kwargs``; the power-split ECMS of
    :mod:`hev_gym.baselines.ecms_split` passes its own). Returns ``(s, episode_metrics)``; if
    no ``s`` in [low, high] gets within the tolerance, the closest one found is returned (its
    metrics say ``charge_sustaining`` False).
    """
    if make_policy is None:
        make_policy = factor_policies(**kwargs)
    elif kwargs:
        raise ParameterError(f"tune_equivalence_factor: {', '.join(kwargs)} given with "
                             "make_policy (pass them to make_policy instead)")
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise ParameterError(f"need finite low < high, got low={low!r}, high={high!r}")
    if not (isinstance(tolerance, (int, float)) and tolerance > 0):
        raise ParameterError(f"tolerance must be a number > 0, got {tolerance!r}")
    if not (isinstance(iterations, int) and iterations >= 1):
        raise ParameterError(f"iterations must be an integer >= 1, got {iterations!r}")
    span = float(high) - float(low)
    s_lo, s_hi = float(low), float(high)
    d_lo = d_hi = None  # dSOC at the bracket's ends (None: not run)
    best: tuple[float, float, dict] | None = None
    for k in range(iterations):
        width = s_hi - s_lo
        mid = s_lo + 0.5 * width
        s = mid
        if d_lo is not None and d_hi is not None:
            falsi = s_lo - d_lo * width / (d_hi - d_lo)  # where the line crosses zero
            toward_mid = math.copysign(1.0, mid - falsi)
            nudge = 0.2 / span * width**2  # ITP's truncation (its suggested k1, k2)
            s = falsi + toward_mid * nudge if nudge <= abs(mid - falsi) else mid
            # projection: as far from the middle as the width bound allows
            radius = span * 2.0 ** (TUNING_SLACK_EPISODES - 1 - k) - 0.5 * width
            if abs(s - mid) > radius:
                s = mid - toward_mid * radius
        m = run_episode(env, make_policy(env, s))
        d = m["delta_soc"]
        if best is None or abs(d) < abs(best[1]):
            best = (s, d, m)
        if abs(d) <= 0.5 * tolerance:
            break
        if d < 0:
            s_lo, d_lo = s, d
        else:
            s_hi, d_hi = s, d
    assert best is not None
    return best[0], best[2]
