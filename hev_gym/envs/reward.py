"""Rewards: named terms with weights of the same names (HighwayEnv style).

A reward *family* (chosen by the env's ``reward`` argument) names its terms and their default
weights and computes each term -- its raw value times its weight -- from one env step's
:class:`Interval` (the sums over the plant steps of the decision interval,
:meth:`RewardFamily.weighted_terms`). The reward is ``sum(weight[k] * raw[k])``;
``info["reward_terms"]`` holds every weighted term, which sum (in order) to the reward.

The same code computes scalars (single env) and arrays (vector env): the terms use only
arithmetic, ``abs`` and comparisons.

Families
--------
``"charge-sustaining"`` (default): charge-sustaining fuel minimisation.

* ``fuel`` = -(fuel burnt) [g];
* ``battery`` = -(net battery energy used) / (``SOC_CORRECTION_EFFICIENCY`` x LHV) [g]: the
  SOC-equivalent fuel of the charge used (credited when charging), as in the SOC-corrected
  fuel metric, so ``fuel + battery`` summed over an episode is minus the SOC-corrected fuel;
* ``soc`` = -max(0, |SOC_end - SOC_target| - ``soc_band``) at the episode's last step, 0
  before [fraction of capacity]: ending away from the target (default: the initial SOC);
* ``violation`` = -(traction energy the powertrain could not deliver) [kJ].

Default weights: fuel 1, battery 1, soc 1000 (g per unit of SOC beyond the band: 10 g per
1 %, about three times the fuel equivalent of the charge itself), violation 1 (g per kJ, about
13 times the fuel equivalent of the missing work).

``"soc-feedback"``: charge-sustaining fuel minimisation whose step-by-step optimum holds the
charge: the adaptive ECMS cost, ``fuel + (s0 + (kp + kp_end g) (SOC_ref - SOC)) x battery
energy / LHV``, with the terms named after its parts. The default weights are C-3 16 kW's
``aecms-split-cs`` settings (chosen on the training cycles; that controller is this reward's
greedy optimum).

* ``fuel`` = -(fuel burnt) [g];
* ``battery`` = -(net battery energy used) / LHV [g]: weighted by the equivalence factor
  ``s0`` (default 3.0, near the constant factors that end the modal training cycles
  charge-sustaining: C-3 2.7-2.95, P-4 2.2-3.2, the lowest on THESIS-HIGHWAY);
* ``soc_feedback`` = -(net battery energy used) / LHV x (SOC_ref - SOC) [g]: weighted by
  the feedback gain ``kp`` (default 10): below the reference, battery energy is dearer (and
  charging pays more), above it cheaper. The reference SOC_ref = SOC_target - R(v) counts
  the charge the vehicle's motion will return when it stops as held (v the speed at the
  step's end; R the powertrain's own :class:`StopRegenCurve`, measured on the plant: the SOC
  a stop from v at the env's ``stop_decel_mps2`` returns; ``EnvSettings.stop_regen``): a causal
  controller cannot know when the last stop comes, and without it ends every cycle that
  finishes with a stop from speed high (C-3 NEDC +0.13);
* ``soc_end_feedback`` = ``soc_feedback``'s raw value x g [g], g = max(0, 1 - remaining /
  ``END_WINDOW_FRAC``) with ``remaining`` the episode's time still to run as a fraction of its
  duration (the observation's ``time_remaining_frac``): weighted by the end gain (default
  100), it stiffens the feedback over the episode's last 30 %, so the greedy optimum ends the
  episode charge-sustaining (``aecms-split-cs`` is that optimum);
* ``soc``, ``violation`` as for ``"charge-sustaining"`` (``soc`` against SOC_ref: the same as
  SOC_target for an episode that ends at a standstill).

The ``"charge-sustaining"`` family credits stored energy at 1/0.3078 = 3.25, more than charging
costs at the margin: its own step-by-step optimum fills the battery. Summed over an episode,
``fuel + battery + soc_feedback + soc_end_feedback`` is not the SOC-corrected fuel (the metrics
in ``info`` say that); it is a shaping whose greedy optimum is the adaptive ECMS.

``"thesis-merit"``: per plant step, in the spirit of the thesis' merit function (eq. 6.35,
J = w1 (FC_max - FC)/(FC_max - FC_min) + w2 (1 - (SOC_max - SOC)/(SOC_max - SOC_min))) with
FC_min = 0, FC_max the engine's full-load fuel rate and the SOC window as SOC_min, SOC_max:

* ``fuel`` = sum over plant steps of 1 - fuel / (full-load fuel rate x dt), in [0, 1] each;
* ``soc`` = sum over plant steps of (SOC - soc_min) / (soc_max - soc_min), in [0, 1] each;
* ``violation`` as above.

Default weights: fuel 0.5, soc 0.5 (Table 6.8, w1 = w2; Table 6.9 is 0.7 / 0.3), violation 1.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import reduce
from operator import add
from types import SimpleNamespace
from typing import Any, ClassVar, NamedTuple

import numpy as np

from hev_gym.errors import ParameterError

__all__ = [
    "END_WINDOW_FRAC",
    "REWARD_FAMILIES",
    "Interval",
    "RewardContext",
    "RewardFamily",
    "StopRegenCurve",
    "end_window_gain",
    "feedback_equivalence_factor",
    "make_reward",
    "render_reward_table",
]


class Interval(NamedTuple):
    """One env step: its plant steps (the decision interval) summed, and where the episode
    stands after it (floats, or arrays of shape (N,) for the vector env's sub-envs). The
    envs build it; the reward families read it."""

    fuel_g: Any  #: fuel burnt [g]
    battery_j: Any  #: net battery (chemical) energy given up [J], + discharge
    unmet_j: Any  #: traction energy not delivered [J]
    missed_steps: Any  #: plant steps that missed the trace
    soc_sum: Any  #: sum of SOC after each plant step
    steps: Any  #: plant steps taken
    soc: Any  #: SOC after the last plant step
    mode: Any  #: thesis mode code of the last plant step (MODE_LETTERS)
    terminated: Any  #: SOC reached its window's bound (``terminate_on_soc_limit``)
    done: Any  #: bool: the episode ended in this env step (terminated or truncated)
    remaining: Any  #: the episode's time still to run after this step, a fraction of its duration
    #: the SOC the reward holds to: the episode's target, less (for a family with
    #: ``kinetic_reference``) the SOC a stop from the step's end speed returns
    soc_target: Any


@dataclass(frozen=True)
class StopRegenCurve:
    """The SOC a stop returns to the battery, by the speed it starts from: ``soc[k]`` from
    ``speed_mps[k]`` (increasing, from 0), linear in between, held beyond the last."""

    speed_mps: np.ndarray
    soc: np.ndarray

    def __call__(self, speed_mps):
        """The SOC a stop from ``speed_mps`` returns (a float for a float, else an array)."""
        out = np.interp(speed_mps, self.speed_mps, self.soc)
        return float(out) if np.ndim(out) == 0 else out


@dataclass(frozen=True)
class RewardContext:
    """Constants the families need (from the plant's parameters)."""

    dt_s: float
    fuel_g_per_battery_j: float  #: 1 / (SOC_CORRECTION_EFFICIENCY x LHV)
    soc_min: float
    soc_max: float
    #: the engine's highest fuel rate [g/s] (families with ``full_load_reference``); None:
    #: not computed
    full_load_fuel_gps: float | None
    soc_band: float
    lhv_j_per_g: float  #: the fuel's lower heating value
    #: the SOC a stop returns to the battery by the speed it starts from (families with
    #: ``kinetic_reference``; ``EnvSettings.stop_regen``); None: no reference offset
    stop_regen: StopRegenCurve | None = None


#: the window at the episode's end over which the ``soc-feedback`` family's
#: ``soc_end_feedback`` term grows from 0 to its full weight, as a fraction of the episode's
#: duration (chosen with ``aecms-split-cs``'s settings on the training cycles,
#: ``experiments/tune_aecms_split.py``)
END_WINDOW_FRAC = 0.3


def feedback_equivalence_factor(s0, kp, kp_end, soc, soc_ref, remaining):
    """``s0 + (kp + kp_end g) (soc_ref - soc)``, g = :func:`end_window_gain` (remaining): the
    equivalence factor of the adaptive ECMS that is this family's greedy optimum with weights
    ``battery = s0``, ``soc_feedback = kp``, ``soc_end_feedback = kp_end`` (floats or
    arrays). ``aecms-split-cs`` and the equivalence-factor action's feedback centre use it."""
    return s0 + (kp + kp_end * end_window_gain(remaining)) * (soc_ref - soc)


def end_window_gain(remaining):
    """0 until the last :data:`END_WINDOW_FRAC` of the episode, then rising linearly to 1 at
    its end (``remaining``: the time still to run, a fraction of the duration)."""
    g = 1.0 - remaining / END_WINDOW_FRAC
    return g * (g > 0.0)


def _soc_end_penalty(s: Interval, c: RewardContext):
    """The ``soc`` term: -max(0, |SOC - target| - soc_band) at the episode's last step, 0
    before (floats or arrays)."""
    beyond_band = abs(s.soc - s.soc_target) - c.soc_band
    return -(beyond_band * (beyond_band > 0.0)) * s.done


class RewardFamily:
    """Base class: a name, term names, default weights and :meth:`weighted_terms`."""

    name: str = ""
    terms: tuple[str, ...] = ()
    #: the envs pass ``soc_target - reference_offset(speed)`` (speed at the step's end) as the
    #: target: the charge the vehicle's motion will still return is counted as held
    kinetic_reference: ClassVar[bool] = False
    #: the family's fuel term is relative to the engine's full-load fuel rate
    #: (``RewardContext.full_load_fuel_gps``)
    full_load_reference: ClassVar[bool] = False
    default_weights: ClassVar[Mapping[str, float]] = {}
    units: ClassVar[Mapping[str, str]] = {}
    descriptions: ClassVar[Mapping[str, str]] = {}

    def __init__(self, context: RewardContext, weights: Mapping[str, float] | None = None):
        self.context = context
        w = dict(self.default_weights)
        if weights is not None:
            if not isinstance(weights, Mapping):
                raise ParameterError(
                    f"reward_weights must be a dict of term name -> weight, got "
                    f"{type(weights).__name__}"
                )
            unknown = sorted(set(weights) - set(self.terms))
            if unknown:
                raise ParameterError(
                    f"reward_weights: unknown term(s) {', '.join(map(repr, unknown))} for reward "
                    f"{self.name!r}; valid: {', '.join(self.terms)}"
                )
            for k, v in weights.items():
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ParameterError(
                        f"reward_weights[{k!r}] must be a finite number, got {v!r}")
                w[k] = float(v)
        #: the weights by term name (``w.fuel``), as the formulas read them
        self.w = SimpleNamespace(**w)

    @property
    def weights(self) -> tuple[float, ...]:
        """The weights in the order of :attr:`terms`."""
        return tuple(getattr(self.w, k) for k in self.terms)

    def reference_offset(self, speed_mps):
        """What the envs subtract from the SOC target they pass at a step ending at
        ``speed_mps``: the SOC a stop from there returns (:class:`StopRegenCurve`) for a
        family with ``kinetic_reference``, else 0."""
        curve = self.context.stop_regen
        if not self.kinetic_reference or curve is None:
            return 0.0 * np.asarray(speed_mps) if np.ndim(speed_mps) else 0.0
        return curve(speed_mps)

    def weighted_terms(self, s: Interval) -> dict[str, Any]:
        """The family's formulas: each term over the env step ``s`` times its weight
        (``self.w``), by name in the order of :attr:`terms` (floats for the single env,
        arrays of shape (N,) for the vector env: the formulas use only arithmetic, ``abs``
        and comparisons). The only place a term is written: the reward,
        ``info["reward_terms"]`` and both envs come from it."""
        raise NotImplementedError

    def reward(self, s: Interval) -> tuple[Any, dict[str, Any]]:
        """The reward of the env step ``s`` and its weighted terms (:meth:`weighted_terms`,
        ``info["reward_terms"]``): their sum in the order of :attr:`terms` from 0.0 (a
        float, or a fresh array)."""
        weighted = self.weighted_terms(s)
        return reduce(add, weighted.values(), 0.0), weighted


class ChargeSustainingReward(RewardFamily):
    name = "charge-sustaining"
    terms = ("fuel", "battery", "soc", "violation")
    default_weights: ClassVar[Mapping[str, float]] = {
        "fuel": 1.0, "battery": 1.0, "soc": 1000.0, "violation": 1.0
    }
    units: ClassVar[Mapping[str, str]] = {
        "fuel": "g", "battery": "g", "soc": "-", "violation": "kJ"
    }
    descriptions: ClassVar[Mapping[str, str]] = {
        "fuel": "−(fuel burnt in the step)",
        "battery": "−(net battery energy used) / (SOC_CORRECTION_EFFICIENCY × LHV): its "
                   "SOC-equivalent fuel, credited when charging",
        "soc": "−max(0, \\|SOC_end − SOC_target\\| − `soc_band`), at the episode's last step "
               "only (fraction of capacity)",
        "violation": "−(traction energy the powertrain could not deliver)",
    }

    def weighted_terms(self, s: Interval) -> dict[str, Any]:
        c, w = self.context, self.w
        return {
            "fuel": w.fuel * -s.fuel_g,
            "battery": w.battery * (-s.battery_j * c.fuel_g_per_battery_j),
            "soc": w.soc * _soc_end_penalty(s, c),
            "violation": w.violation * (-s.unmet_j * 1e-3),
        }


class SocFeedbackReward(RewardFamily):
    name = "soc-feedback"
    kinetic_reference = True
    terms = ("fuel", "battery", "soc_feedback", "soc_end_feedback", "soc", "violation")
    default_weights: ClassVar[Mapping[str, float]] = {
        "fuel": 1.0, "battery": 3.0, "soc_feedback": 10.0, "soc_end_feedback": 100.0,
        "soc": 1000.0, "violation": 1.0,
    }
    units: ClassVar[Mapping[str, str]] = {
        "fuel": "g", "battery": "g", "soc_feedback": "g", "soc_end_feedback": "g", "soc": "-",
        "violation": "kJ",
    }
    descriptions: ClassVar[Mapping[str, str]] = {
        "fuel": "−(fuel burnt in the step)",
        "battery": "−(net battery energy used) / LHV; its weight is the equivalence factor s0",
        "soc_feedback": "−(net battery energy used) / LHV × (SOC_ref − SOC_end), SOC_ref = "
                        "SOC_target − R(v_end), R the SOC a stop from v_end returns; its weight "
                        "is the SOC feedback gain kp",
        "soc_end_feedback": "`soc_feedback` × g, g rising from 0 to 1 over the episode's last "
                            f"{END_WINDOW_FRAC:g} of its duration; its weight is the end gain",
        "soc": "as for `charge-sustaining`",
        "violation": "as for `charge-sustaining`",
    }

    def weighted_terms(self, s: Interval) -> dict[str, Any]:
        c, w = self.context, self.w
        energy_g = s.battery_j / c.lhv_j_per_g  # the battery energy used, as fuel [g]
        soc_feedback = -energy_g * (s.soc_target - s.soc)  # (unweighted)
        return {
            "fuel": w.fuel * -s.fuel_g,
            "battery": w.battery * -energy_g,
            "soc_feedback": w.soc_feedback * soc_feedback,
            "soc_end_feedback": w.soc_end_feedback * (soc_feedback * end_window_gain(s.remaining)),
            "soc": w.soc * _soc_end_penalty(s, c),
            "violation": w.violation * (-s.unmet_j * 1e-3),
        }


class ThesisMeritReward(RewardFamily):
    name = "thesis-merit"
    terms = ("fuel", "soc", "violation")
    full_load_reference = True
    default_weights: ClassVar[Mapping[str, float]] = {"fuel": 0.5, "soc": 0.5, "violation": 1.0}
    units: ClassVar[Mapping[str, str]] = {"fuel": "-", "soc": "-", "violation": "kJ"}
    descriptions: ClassVar[Mapping[str, str]] = {
        "fuel": "Σ over plant steps of 1 − fuel / (engine full-load fuel rate × dt)",
        "soc": "Σ over plant steps of (SOC − soc_min) / (soc_max − soc_min)",
        "violation": "−(traction energy the powertrain could not deliver)",
    }

    def weighted_terms(self, s: Interval) -> dict[str, Any]:
        c, w = self.context, self.w
        return {
            # per plant step 1 - fuel / (full-load fuel), summed over the s.steps plant steps
            "fuel": w.fuel * (s.steps - s.fuel_g / (c.full_load_fuel_gps * c.dt_s)),
            # per plant step the SOC's place in its window, summed
            "soc": w.soc * ((s.soc_sum - s.steps * c.soc_min) / (c.soc_max - c.soc_min)),
            "violation": w.violation * (-s.unmet_j * 1e-3),
        }


REWARD_FAMILIES: dict[str, type[RewardFamily]] = {
    ChargeSustainingReward.name: ChargeSustainingReward,
    SocFeedbackReward.name: SocFeedbackReward,
    ThesisMeritReward.name: ThesisMeritReward,
}


def render_reward_table() -> str:
    """The reward terms of every family, with units and default weights (Markdown)."""
    rows = ["| `reward=` | term | unit | default weight | raw value per env step |",
            "|---|---|---|---|---|"]
    for name, fam in REWARD_FAMILIES.items():
        for term in fam.terms:
            rows.append(
                f"| `{name}` | `{term}` | {fam.units[term]} | {fam.default_weights[term]:g} | "
                f"{fam.descriptions[term]} |"
            )
    return "\n".join(rows)


def make_reward(
    name: str, context: RewardContext, weights: Mapping[str, float] | None = None
) -> RewardFamily:
    """The reward family ``name`` (a key of :data:`REWARD_FAMILIES`) with ``weights``
    overriding its defaults."""
    if not isinstance(name, str) or name not in REWARD_FAMILIES:
        raise ParameterError(
            f"unknown reward {name!r}; valid: {', '.join(REWARD_FAMILIES)}"
        )
    return REWARD_FAMILIES[name](context, weights)
