"""``hev_gym.plant.warmup``: it reaches every compiled function that Python code calls, so a
process started after it loads the plant step from numba's cache and compiles nothing."""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

from numba.core.registry import CPUDispatcher

from hev_gym.plant import commands, kernel

ROOT = Path(__file__).resolve().parents[1]
MODULES = {"kernel": kernel, "commands": commands}


def _dispatcher(module, name: str) -> bool:
    return isinstance(getattr(module, name, None), CPUDispatcher)


def _called_from_python() -> set[str]:
    """``module.name`` of every numba function that Python code calls: the kernel's and the
    commands' own Python code (outside their compiled functions) and every other module of
    the package and the baselines (by ``kernel.X`` / ``commands.X`` or an imported name)."""
    found = set()
    for short, module in MODULES.items():
        tree = ast.parse(Path(module.__file__).read_text(encoding="utf-8"))
        compiled = {n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)
                    and any("njit" in ast.unparse(d) for d in n.decorator_list)}
        stack = [tree]
        while stack:
            node = stack.pop()
            if node in compiled:
                continue
            if isinstance(node, ast.Call):  # called, or passed to a call (np.vectorize)
                for arg in (node.func, *node.args):
                    if isinstance(arg, ast.Name) and _dispatcher(module, arg.id):
                        found.add(f"{short}.{arg.id}")
            stack.extend(ast.iter_child_nodes(node))
    sources = [*(ROOT / "hev_gym").rglob("*.py"), *(ROOT / "baselines").rglob("*.py")]
    for path in sources:
        if path.name in ("kernel.py", "commands.py", "warmup.py"):
            continue
        text = path.read_text(encoding="utf-8")
        for short, module in MODULES.items():
            for name in re.findall(rf"\b{short}\.(\w+)", text):
                if _dispatcher(module, name):
                    found.add(f"{short}.{name}")
            for names in re.findall(rf"from hev_gym\.plant\.{short} import \(?([\w ,\n]+)\)?",
                                    text):
                for name in re.split(r"[\s,]+", names.strip()):
                    if name and _dispatcher(module, name):
                        found.add(f"{short}.{name}")
    return found


_CHECK = r"""
import json, sys
from hev_gym.plant import commands, kernel, warmup
warmup.precompile(parallel=False)
modules = {"kernel": kernel, "commands": commands}
print(json.dumps([name for name in sys.argv[1:]
                  if not getattr(modules[name.split(".")[0]], name.split(".")[1]).signatures]))
"""


def test_precompile_reaches_every_compiled_function_python_calls():
    called = _called_from_python()
    # (the finder finds what it should: the env's, the vector env's and DP's entry points)
    assert {"kernel.step_one", "kernel.step_batch", "kernel.step_rows_full",
            "kernel._battery_rows", "commands.engine_share_of_command"} <= called
    # a process of its own: in this one, earlier tests may have compiled what it misses
    out = subprocess.run([sys.executable, "-c", _CHECK, *sorted(called)], capture_output=True,
                         text=True, check=True, timeout=900)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_precompile_in_processes_side_by_side_and_its_cli():
    out = subprocess.run([sys.executable, "-m", "hev_gym.plant.warmup"], capture_output=True,
                         text=True, check=True, timeout=900)
    assert "hev-gym: the plant step is in numba's cache (" in out.stdout
    for part in ("one_vehicle", "vector", "rows", "cycles"):  # each group's, from its process
        assert f"  {part}: " in out.stdout
