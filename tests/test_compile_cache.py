"""numba's disk cache of hev-gym's compiled functions is checked against the plant step's
sources too (hev_gym.plant.jit.source_stamp): a function compiled against an older plant step
is compiled again, not loaded. Each case runs fresh processes on two small modules, a
"plant" and a "caller" whose compiled function calls the plant's."""

from __future__ import annotations

import os
import subprocess
import sys

from numba.core.caching import FunctionCache

from hev_gym.baselines import dp_loops
from hev_gym.plant import jit, kernel

_PLANT = "from numba import njit\n\n\n@njit(cache=True)\ndef f():\n    return {value}\n"
_CALLER = ("from numba import njit\n\nimport hev_gym._cache_test_plant as p\n\n\n"
           "@njit(cache=True)\ndef g():\n    return p.f()\n")
_RUN = """
import importlib.util, sys
from hev_gym.plant import jit
jit.PLANT_SOURCES = {sources!r}
def load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
load("hev_gym._cache_test_plant", {plant!r})
print(load("hev_gym._cache_test_caller", {caller!r}).g())
"""


def _caller_result(tmp_path, value: int, plant_is_a_source: bool) -> str:
    plant, caller = tmp_path / "plant.py", tmp_path / "caller.py"
    plant.write_text(_PLANT.format(value=value))
    caller.write_text(_CALLER)
    sources = (str(plant),) if plant_is_a_source else ()
    code = _RUN.format(sources=sources, plant=str(plant), caller=str(caller))
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), jit.QUIET_VARIABLE: "1"}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, env=env).stdout.strip()


def test_a_caller_compiled_against_an_older_plant_is_compiled_again(tmp_path):
    assert jit.LOCATORS_INSTALLED
    assert _caller_result(tmp_path, 1, True) == "1"
    assert _caller_result(tmp_path, 2, True) == "2"  # the plant changed: g compiled again


def test_checked_against_its_own_file_alone_a_caller_would_be_stale(tmp_path):
    """What numba's own check does (the reason for source_stamp): the caller's cached code,
    with the old plant's function built in, is loaded after the plant changed."""
    assert _caller_result(tmp_path, 1, False) == "1"
    assert _caller_result(tmp_path, 2, False) == "1"


def test_hev_gyms_functions_are_stamped_with_the_plant_sources_and_others_are_not(tmp_path):
    for func, own in ((kernel.step_one, kernel.__file__),
                      (dp_loops.forward_pass, dp_loops.__file__)):
        locator = FunctionCache(func.py_func)._impl.locator
        assert type(locator).__name__.startswith("HevGym")
        assert locator.get_source_stamp() == jit.source_stamp(own)
    assert jit.source_stamp(dp_loops.__file__) != jit.source_stamp(kernel.__file__)
    assert set(map(os.path.basename, jit.PLANT_SOURCES)) == {"kernel.py", "commands.py"}
    other = tmp_path / "other_package.py"  # (a module of another package: numba's own)
    other.write_text("from numba import njit\n\n\n@njit(cache=True)\ndef h():\n    return 0\n")
    namespace = {"__name__": "other_package", "__file__": str(other)}
    exec(compile(other.read_text(), str(other), "exec"), namespace)
    assert not type(FunctionCache(namespace["h"].py_func)._impl.locator).__name__.startswith(
        "HevGym")
