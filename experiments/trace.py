"""An episode replayed through the plant, plant step by plant step, for the benchmark's figures.

The env reports a few numbers per step (SOC, fuel, the mode); the figures need the power split
and the engine's operating point. :func:`replay` takes the actions an episode applied
(``evaluate(..., record=True)``, :class:`hev_gym.baselines.evaluate.EpisodeRecord`) and drives
them through a :class:`hev_gym.plant.stepper.CycleStepper` built from the env's own settings
(same powertrain, parameters, engine and action mode: ``step`` for (EMA, GEN),
``step_split`` for the power split; the engine-share and the equivalence-factor actions are
first resolved into the machine power command the env's step took, then ``step_power``),
with ``full=True`` outputs. :func:`replay_error`
says how far the replay is from what the env itself reported (SOC after every env step, fuel
of every env step); the benchmark records it and its test holds it to 1e-9.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

__all__ = ["Trace", "replay", "replay_error"]


class Trace(NamedTuple):
    """Per plant step (T steps; ``soc`` has T + 1 samples, the first the initial SOC)."""

    time_s: np.ndarray  #: (T + 1,) episode time of each SOC sample [s]
    speed_mps: np.ndarray  #: (T + 1,) the trace's speed at each sample
    soc: np.ndarray  #: (T + 1,)
    fuel_g: np.ndarray  #: (T,)
    action: np.ndarray  #: (T, A) the action applied in the step ((EMA, GEN) or the split)
    engine_on: np.ndarray  #: (T,) bool, fuelled
    engine_speed_radps: np.ndarray  #: (T,)
    engine_torque_nm: np.ndarray  #: (T,)
    engine_power_w: np.ndarray  #: (T,) crank power (negative when motored unfuelled)
    machine_power_w: np.ndarray  #: (T,) all machines' shaft power, + motoring
    friction_brake_w: np.ndarray  #: (T,) >= 0
    wheel_power_w: np.ndarray  #: (T,) demanded at the wheels (+ traction, - braking)
    battery_power_w: np.ndarray  #: (T,) terminal, + discharge
    mode: np.ndarray  #: (T,) thesis mode codes (hev_gym.plant.MODE_LETTERS)
    env_step_end: np.ndarray  #: (S,) plant steps done at the end of each env step


def replay(episode: Any) -> Trace:
    """Drive ``episode``'s applied actions (an ``EpisodeRecord``) through the plant."""
    s = episode.settings
    cycle = episode.cycle
    stepper = s.make_stepper([cycle], 1)
    n = int(stepper.n_steps[0])
    dt = float(s.dt_s)
    ends = np.rint(np.asarray(episode.time_s) / dt).astype(np.int64)
    counts = np.diff(np.concatenate(([0], ends)))
    if ends.size == 0 or np.any(counts < 1):
        raise ValueError("an episode record needs increasing env-step times")
    actions = np.repeat(np.asarray(episode.actions, dtype=np.float64), counts, axis=0)
    total = int(ends[-1])
    out = {k: np.zeros(total) for k in (
        "fuel_g", "engine_speed_radps", "engine_torque_nm", "machine_power_w",
        "friction_brake_w", "wheel_power_w", "battery_power_w")}
    engine_on = np.zeros(total, dtype=bool)
    mode = np.zeros(total, dtype=np.int64)
    soc = np.empty(total + 1)
    soc[0] = float(episode.soc_init)
    ci = np.zeros(1, dtype=np.int64)
    action_type = getattr(s, "action_type", "ema_gen")
    command_w = _command_resolver(s, stepper) if action_type not in (
        "ema_gen", "power_split") else None
    for e in range(total):
        t = np.array([e % n])
        if action_type == "power_split":  # the machine power fraction
            r = stepper.step_split(ci, t, soc[e:e + 1], actions[e:e + 1, 0], full=True)
        elif command_w is not None:  # engine share, equivalence factor: the command [W]
            w = command_w(int(t[0]), float(soc[e]), float(actions[e, 0]))
            r = stepper.step_power(ci, t, soc[e:e + 1], np.array([w]), full=True)
        else:
            r = stepper.step(ci, t, soc[e:e + 1], actions[e:e + 1, 0], actions[e:e + 1, 1],
                             full=True)
        soc[e + 1] = float(r.soc_next[0])
        out["fuel_g"][e] = float(r.fuel_g[0])
        out["engine_speed_radps"][e] = float(r.engine_speed_radps[0])
        out["engine_torque_nm"][e] = float(r.engine_torque_nm[0])
        out["machine_power_w"][e] = float(np.sum(r.machine_power_w[:, 0]))
        out["friction_brake_w"][e] = float(r.audit.friction_brake_j[0]) / dt
        out["wheel_power_w"][e] = float(r.wheel_power_w[0])
        out["battery_power_w"][e] = float(r.battery_power_w[0])
        engine_on[e] = bool(r.engine_on[0])
        mode[e] = int(r.mode[0])
    samples = np.arange(total + 1)
    k = np.where(samples == 0, 0, (samples - 1) % n + 1)
    return Trace(
        time_s=samples * dt,
        speed_mps=np.asarray(cycle.speed_mps)[k],
        soc=soc,
        action=actions,
        engine_on=engine_on,
        engine_power_w=out["engine_speed_radps"] * out["engine_torque_nm"],
        mode=mode,
        env_step_end=ends,
        **{k2: out[k2] for k2 in ("fuel_g", "engine_speed_radps", "engine_torque_nm",
                                   "machine_power_w", "friction_brake_w", "wheel_power_w",
                                   "battery_power_w")},
    )


def _command_resolver(settings: Any, stepper: Any):
    """``(t, soc, action) -> machine power command [W]`` of a power-command action type:
    the engine-share rule (:func:`hev_gym.plant.commands.engine_share_command_w`) or the
    env's ECMS for the equivalence factor (the compiled step's own choice)."""
    from hev_gym.plant.commands import engine_share_command_w
    from hev_gym.plant.scalar import ScalarStepper

    kind = settings.action
    scalar = ScalarStepper(stepper)
    if settings.action_type == "equivalence_factor":
        def resolve(t: int, soc: float, a: float) -> float:
            return scalar.ecms_command_w(0, t, soc, float(kind.command(kind.unit(a), settings)))
    elif settings.action_type == "engine_share":
        def resolve(t: int, soc: float, a: float) -> float:
            low, high = scalar.power_limits(0, t, soc)
            row = stepper._row_of_sample[stepper._offset[0] + t]
            braking = bool(stepper.kinematics_rows(np.array([row])).braking[0])
            return engine_share_command_w(low, high, a, braking)
    else:
        raise ValueError(f"cannot replay action_type {settings.action_type!r}")
    return resolve


def replay_error(trace: Trace, episode: Any) -> dict[str, float]:
    """Largest relative differences between the replay and the env's own per-step reports:
    SOC after each env step, fuel of each env step, and the episode's total fuel."""
    ends = trace.env_step_end
    soc_env = np.asarray(episode.soc, dtype=np.float64)
    soc_rel = np.abs(trace.soc[ends] - soc_env) / np.maximum(np.abs(soc_env), 1e-12)
    cum = np.concatenate(([0.0], np.cumsum(trace.fuel_g)))
    step_fuel = cum[ends] - cum[np.concatenate(([0], ends[:-1]))]
    fuel_env = np.asarray(episode.fuel_g, dtype=np.float64)
    scale = max(float(np.max(np.abs(fuel_env), initial=0.0)), 1e-12)
    total_env = float(np.sum(fuel_env))
    return {
        "soc_max_rel": float(np.max(soc_rel, initial=0.0)),
        "step_fuel_max_rel": float(np.max(np.abs(step_fuel - fuel_env), initial=0.0) / scale),
        "total_fuel_rel": abs(float(cum[-1]) - total_env) / max(abs(total_env), 1e-12),
    }
