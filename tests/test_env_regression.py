"""Trajectories are pinned: speed-ups of the envs and the scalar plant path change no bit.

``tests/trajectory_digests.json`` holds SHA-256 digests of every observation, reward,
termination, truncation and info of the single env and the native vector env over random
actions (some outside [0, 1]) for ten configurations, cycles and options
(``scripts/trajectory_digest.py``). A deliberate behaviour change is a new env version, and
each digest it moves is explained in the CHANGELOG: rewrite the file with
``python scripts/trajectory_digest.py --write tests/trajectory_digests.json --steps 1000``.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
GOLDEN = json.loads((Path(__file__).parent / "trajectory_digests.json").read_text())


def _digest_module():
    spec = importlib.util.spec_from_file_location(
        "trajectory_digest", REPO / "scripts" / "trajectory_digest.py"
    )
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


MOD = _digest_module()


@pytest.mark.parametrize("k", range(len(MOD.CASES)), ids=list(MOD.CASES))
def test_trajectories_are_bit_identical_to_the_pinned_ones(k):
    name, kw = list(MOD.CASES.items())[k]
    steps = GOLDEN["steps"]
    digests = GOLDEN["digests"]
    assert MOD.single_digest(kw, steps, seed=k) == digests[f"single {name}"]
    assert MOD.vector_digest(kw, 5, max(steps // 4, 50), seed=100 + k) == digests[
        f"vector {name}"
    ]
