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
"""

from __future__ import annotations

from collections.abc import Sequence

from hev_gym.errors import ParameterError

__all__ = ["CYCLE_SETS", "TEST_CYCLES", "TRAIN_CYCLES", "resolve_cycles"]

TRAIN_CYCLES: tuple[str, ...] = ("ECE-15", "EUDC", "NEDC", "THESIS-URBAN", "THESIS-HIGHWAY")
TEST_CYCLES: tuple[str, ...] = ("WLTC-3B", "UDDS", "HWFET", "US06", "FTP-75")
CYCLE_SETS: dict[str, tuple[str, ...]] = {"train": TRAIN_CYCLES, "test": TEST_CYCLES}


def resolve_cycles(spec: str | Sequence[str]) -> tuple[str, ...]:
    """A set name (``train``, ``test``), a comma-separated list of cycle names, or a
    sequence of names, as a tuple of shipped cycle names (each checked)."""
    from hev_gym.cycles import list_cycles

    if isinstance(spec, str):
        if spec in CYCLE_SETS:
            return CYCLE_SETS[spec]
        names = [s.strip() for s in spec.split(",") if s.strip()]
    else:
        names = [str(s) for s in spec]
    if not names:
        raise ParameterError(
            f"no cycles given; valid: a set ({', '.join(CYCLE_SETS)}) or cycle names"
        )
    known = {c.upper(): c for c in list_cycles()}
    out = []
    for name in names:
        if name.upper() not in known:
            raise ParameterError(
                f"unknown cycle or cycle set {name!r}; valid sets: {', '.join(CYCLE_SETS)}; "
                f"cycles: {', '.join(list_cycles())}"
            )
        out.append(known[name.upper()])
    return tuple(out)
