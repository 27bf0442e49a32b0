"""The one-line notice on stderr while the plant compiles (hev_gym.plant.jit): shown once
when numba compiles a plant function, not when numba's disk cache has it, not when silenced.
Each case is a fresh process on a small plant function (the full plant step takes a minute)."""

from __future__ import annotations

import os
import subprocess
import sys

from hev_gym.plant import jit

# two compiled plant functions, the second calling the first
_CALL = """
from hev_gym.plant import commands
commands.neutral_command_w(0.0, 1.0)
commands.engine_share_command_w(-1.0, 1.0, 0.25, False)
"""


def _stderr(cache_dir, **env) -> str:
    environ = {k: v for k, v in os.environ.items() if k != jit.QUIET_VARIABLE}
    proc = subprocess.run([sys.executable, "-c", _CALL], capture_output=True, text=True,
                          check=True, env={**environ, "NUMBA_CACHE_DIR": str(cache_dir), **env})
    return proc.stderr


def test_the_notice_is_shown_once_while_compiling_and_not_from_the_cache(tmp_path):
    first = _stderr(tmp_path)
    lines = [line for line in first.splitlines() if line.startswith("hev-gym: compiling")]
    assert len(lines) == 1, first
    assert lines[0].startswith("hev-gym: compiling the plant step for first use (about a "
                               "minute; cached in " + str(tmp_path))
    assert lines[0].endswith(")...")
    assert "hev-gym: compiling" not in _stderr(tmp_path)  # numba's cache is warm


def test_the_notice_can_be_silenced(tmp_path):
    assert "hev-gym: compiling" not in _stderr(tmp_path, **{jit.QUIET_VARIABLE: "1"})
    # (and it was compiled: the next process, not silenced, loads it quietly from the cache)
    assert "hev-gym: compiling" not in _stderr(tmp_path)
