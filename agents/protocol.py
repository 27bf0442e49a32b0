"""The benchmark protocol: which cycles agents train on, which they are tested on.

**The split.** Agents train on the *modal* cycles — the European regulation cycles built from
constant-acceleration segments and the thesis' own profiles — and are tested on *transient*
cycles measured from real driving, which they never see:

=========  =================================================================================
``train``  ECE-15, EUDC, NEDC, THESIS-URBAN, THESIS-HIGHWAY
``test``   WLTC-3B, UDDS, HWFET, US06, FTP-75
=========  =================================================================================

Why this split:

* it is the hard direction of generalisation: piecewise-constant accelerations in training,
  second-by-second measured speed (and US06's aggressive driving) in testing, the way a
  power manager calibrated on type-approval cycles meets the road;
* no test cycle shares a second of trace with a training cycle. FTP-75 *contains* UDDS (its
  first 1370 s are UDDS's), so the two must sit on the same side; both are test cycles.
  THESIS-NEDC is the thesis' NEDC profile, a near copy of NEDC: it is left out of both sets
  (it would only double NEDC's weight in training);
* both sets span urban, suburban and highway driving, so neither is a single driving mode.

Nothing reads the test cycles to choose a model or a hyper-parameter: training evaluates on
them periodically for the learning curves only, and the model kept is always the last one.

**Harder training cycles.** A training configuration's ``cycle_speedups`` adds the training
cycles driven faster (:func:`compressed`: speeds x k, accelerations x k²), those the
powertrain can follow (:func:`followed`): the agent meets harder stops than the modal cycles
hold, from the training cycles alone.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hev_gym.cycles import Cycle
from hev_gym.errors import ParameterError
from hev_gym.params import comma_list
from hev_gym.plant.simulation import DEFAULT_SOC_INIT

__all__ = ["CYCLE_SETS", "TEST_CYCLES", "TRAIN_CYCLES", "compressed", "followed",
           "resolve_cycles", "training_cycles"]

TRAIN_CYCLES: tuple[str, ...] = ("ECE-15", "EUDC", "NEDC", "THESIS-URBAN", "THESIS-HIGHWAY")
TEST_CYCLES: tuple[str, ...] = ("WLTC-3B", "UDDS", "HWFET", "US06", "FTP-75")
CYCLE_SETS: dict[str, tuple[str, ...]] = {"train": TRAIN_CYCLES, "test": TEST_CYCLES}


def resolve_cycles(spec: str | Sequence[str]) -> tuple[str, ...]:
    """A set name (``train``, ``test``), a comma-separated list of cycles, or a sequence of
    them, as a tuple of cycles: each a shipped cycle's name, or the path of a cycle CSV file
    (``hev_gym.cycles.read_cycle_csv``'s format; read here, so that a bad file is refused
    before anything runs), made absolute so that a resumed run finds it from anywhere."""
    from hev_gym.cycles import list_cycles, load_cycle

    if isinstance(spec, str):
        if spec in CYCLE_SETS:
            return CYCLE_SETS[spec]
        names = comma_list(spec)
    else:
        names = [str(s) for s in spec]
    if not names:
        raise ParameterError(
            f"no cycles given; valid: a set ({', '.join(CYCLE_SETS)}), cycle names or the "
            "paths of cycle CSV files"
        )
    known = {c.upper(): c for c in list_cycles()}
    out = []
    for name in names:
        if name.upper() in known:
            out.append(known[name.upper()])
        elif _looks_like_a_path(name):
            load_cycle(Path(name))  # (its CycleError says what is wrong with the file)
            out.append(str(Path(name).resolve()))
        else:
            raise ParameterError(
                f"unknown cycle or cycle set {name!r}; valid sets: {', '.join(CYCLE_SETS)}; "
                f"cycles: {', '.join(list_cycles())}; or the path of a cycle CSV file"
            )
    return tuple(out)


def _looks_like_a_path(name: str) -> bool:
    """Whether a cycle that is no shipped name is meant as a file: it exists, holds a path
    separator, or ends in ``.csv``."""
    return Path(name).exists() or "/" in name or os.sep in name or name.lower().endswith(".csv")


def compressed(cycle: Cycle, factor: float) -> Cycle:
    """``cycle`` driven ``factor`` times faster: the speed at time t is factor x the original
    speed at time factor x t (the same distance in 1/factor of the time), sampled at 1 Hz."""
    if not factor >= 1.0:
        raise ValueError(f"factor must be >= 1 (a harder cycle), got {factor!r}")
    if factor == 1.0:
        return cycle
    n = int(np.floor(cycle.time_s[-1] / factor)) + 1
    speed = factor * np.interp(np.arange(n) * factor, cycle.time_s, cycle.speed_mps)
    grade = np.interp(np.arange(n) * factor, cycle.time_s, cycle.grade_rad)
    return Cycle.from_speed_mps(f"{cycle.name}x{factor:g}", speed, grade,
                                source=f"{cycle.name} time-compressed by {factor:g}")


def followed(config: str, em_kw: float, cycle: Cycle,
             soc_init: float = DEFAULT_SOC_INIT) -> bool:
    """Whether the powertrain follows the whole of ``cycle``: an episode of ``aecms-split-cs``
    (which uses engine and machines together) from ``soc_init`` misses none of its trace."""
    from hev_gym.baselines.evaluate import evaluate

    m = evaluate("aecms-split-cs", config, em_kw, cycle, soc_init, with_dp=False,
                 use_cache=False)
    return m["trace_missed_s"] == 0


def training_cycles(config: str, em_kw: float, names: Sequence[str],
                    speedups: Sequence[float] = ()) -> list[str | Cycle]:
    """The cycles a run trains on: ``names``, then each of them :func:`compressed` by each
    factor of ``speedups`` where the powertrain :func:`followed` it."""
    from hev_gym.cycles import load_cycle

    out: list[str | Cycle] = list(names)
    for k in speedups:
        for name in names:
            cyc = compressed(load_cycle(name), k)
            if followed(config, em_kw, cyc):
                out.append(cyc)
    return out
