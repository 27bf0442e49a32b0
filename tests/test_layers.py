"""The package's layers point one way: each imports only from its own layer and those below.

From the bottom: the core ``hev_gym`` (plant, cycles, envs, the transcribed thesis tables and
the generic helpers), ``hev_gym.baselines`` (folder ``baselines/``), ``hev_gym.agents``
(``agents/``), ``hev_gym.experiments`` (``experiments/``) and the command line
``hev_gym.cli``. A lower layer reaches a higher one only through a registry the higher one
fills (the agent policies of ``hev_gym.baselines.evaluate``).

Every module of the package is parsed with :mod:`ast`; every import counts, at module level or
inside a function, as does ``importlib.import_module`` (or ``__import__``) of a literal name.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
#: repository folder -> the package it is installed as (``pyproject.toml``'s ``package-dir``)
FOLDERS = {
    "hev_gym": "hev_gym",
    "baselines": "hev_gym.baselines",
    "agents": "hev_gym.agents",
    "experiments": "hev_gym.experiments",
    "cycles": "hev_gym.cycles_data",
}
#: the layers above the core, from the bottom
LAYERS = ("hev_gym.baselines", "hev_gym.agents", "hev_gym.experiments", "hev_gym.cli")
#: names the repository folders would have if imported from the repository root: never used
TOP_LEVEL_FOLDERS = ("baselines", "agents", "experiments", "cycles")


def layer(module: str) -> int | None:
    """0 for the core, 1... for :data:`LAYERS`, None for a module outside the package."""
    for i in range(len(LAYERS) - 1, -1, -1):
        if module == LAYERS[i] or module.startswith(LAYERS[i] + "."):
            return i + 1
    return 0 if module == "hev_gym" or module.startswith("hev_gym.") else None


def module_name(path: Path, root: Path = REPO) -> str:
    rel = path.relative_to(root)
    parts = [FOLDERS[rel.parts[0]], *rel.parts[1:]]
    parts[-1] = parts[-1].removesuffix(".py")
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_names(tree: ast.AST, module: str, is_package: bool) -> list[tuple[int, str]]:
    """``(line, module)`` of every import in ``tree`` (``from m import n`` gives ``m`` and
    ``m.n``: ``n`` may be a submodule)."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                package = module.split(".")
                if not is_package:
                    package = package[:-1]
                package = package[: len(package) - (node.level - 1)]
                base = ".".join([*package, *([base] if base else [])])
            out.append((node.lineno, base))
            out += [(node.lineno, f"{base}.{a.name}") for a in node.names]
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
            if name in ("import_module", "__import__"):
                out.append((node.lineno, node.args[0].value))
    return out


def upward_imports(root: Path = REPO) -> list[str]:
    """One line per import of a module from a higher layer (or of a repository folder by its
    top-level name), for every module of the package under ``root``."""
    bad = []
    for folder in FOLDERS:
        for path in sorted((root / folder).rglob("*.py")):
            me = module_name(path, root)
            mine = layer(me)
            tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
            seen = set()
            for line, target in imported_names(tree, me, path.name == "__init__.py"):
                where = f"{path.relative_to(root)}:{line}"
                if target.split(".")[0] in TOP_LEVEL_FOLDERS:
                    bad.append(f"{where}: {target} (import hev_gym.{target} instead)")
                theirs = layer(target)
                if theirs is not None and mine is not None and theirs > mine \
                        and (line, theirs) not in seen:
                    seen.add((line, theirs))
                    bad.append(f"{where}: {me} (layer {mine}) imports {target} (layer {theirs})")
    return bad


def test_no_module_imports_from_a_higher_layer():
    assert upward_imports() == []


def test_every_folder_of_the_package_is_parsed():
    assert sum(1 for f in FOLDERS for _ in (REPO / f).rglob("*.py")) > 50


@pytest.mark.parametrize("source, found", [
    ("from hev_gym.agents.artifact import load_agent", "hev_gym.agents.artifact"),
    ("def f():\n    import hev_gym.experiments.merit\n", "hev_gym.experiments.merit"),
    ("import importlib\nimportlib.import_module('hev_gym.cli')\n", "hev_gym.cli"),
    ("from hev_gym import agents\n", "hev_gym.agents"),
    ("from .. import experiments\n", "hev_gym.experiments"),
])
def test_an_upward_import_is_found(tmp_path, source, found):
    for folder in FOLDERS:
        (tmp_path / folder).mkdir()
    (tmp_path / "baselines" / "__init__.py").write_text("")
    (tmp_path / "baselines" / "leaf.py").write_text(source)
    (bad,) = upward_imports(tmp_path)
    assert bad.startswith("baselines/leaf.py:") and found in bad
    assert "hev_gym.baselines.leaf (layer 1)" in bad


def test_a_downward_import_is_allowed(tmp_path):
    for folder in FOLDERS:
        (tmp_path / folder).mkdir()
    (tmp_path / "agents" / "leaf.py").write_text(
        "from hev_gym.baselines.evaluate import run_episode\nfrom hev_gym.envs import reader\n"
        "from . import artifact\n")
    assert upward_imports(tmp_path) == []


@pytest.mark.parametrize("argv", [["cycles"], ["configs"], ["simulate", "--help"]])
def test_a_command_imports_only_what_it_runs(argv):
    """``hev-gym cycles`` lists cycles: it loads neither the baselines nor anything above."""
    code = (
        "import sys\nfrom hev_gym.cli import main\n"
        f"try:\n    main({argv!r})\nexcept SystemExit:\n    pass\n"
        "print(sorted(m for m in sys.modules if m.split('.')[:2] in "
        "(['hev_gym', 'baselines'], ['hev_gym', 'agents'], ['hev_gym', 'experiments'])))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=REPO).stdout
    assert out.splitlines()[-1] == "[]"


@pytest.mark.parametrize("code", [
    "import hev_gym",
    "import gymnasium, hev_gym; gymnasium.spec('hev_gym/PowerManager-v0')",
    "from hev_gym.cli import main; main(['cycles'])",
    "from hev_gym.cli import main; main(['configs', '--json'])",
    "from hev_gym.cli import main\ntry: main(['--help'])\nexcept SystemExit: pass",
])
def test_import_listings_and_help_load_no_compiled_step(code):
    """The plant step (numba) loads when a name that needs it is first used."""
    check = (f"import sys\n{code}\n"
             "print(*(m in sys.modules for m in ('numba', 'hev_gym.plant.kernel', "
             "'hev_gym.plant.core', 'hev_gym.baselines')))")
    out = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True,
                         check=True, cwd=REPO).stdout
    assert out.splitlines()[-1] == "False False False False"


def test_lazy_names_are_the_modules_own():
    code = ("import importlib, hev_gym, hev_gym.envs\n"
            "sim, core, pm = (importlib.import_module(f'hev_gym.{m}') for m in\n"
            "                 ('plant.simulation', 'plant.core', 'envs.power_manager'))\n"
            "import hev_gym.plant\n"
            "print(hev_gym.simulate is sim.simulate is hev_gym.plant.simulate,\n"
            "      hev_gym.Plant is core.Plant is hev_gym.plant.Plant,\n"
            "      hev_gym.envs.PowerManagerEnv is pm.PowerManagerEnv,\n"
            "      set(hev_gym.__all__) <= set(dir(hev_gym)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=REPO).stdout
    assert out.split() == ["True"] * 4
    import hev_gym

    with pytest.raises(AttributeError, match="has no attribute 'no_such_name'"):
        hev_gym.no_such_name  # noqa: B018


def test_agent_policies_reach_evaluate_through_its_registry(monkeypatch):
    """The baselines name no agent module: ``hev_gym.agents`` registers its policies."""
    from hev_gym.baselines import evaluate as ev
    from hev_gym.errors import ParameterError

    monkeypatch.setattr(ev, "_LOADERS", {})
    with pytest.raises(ParameterError, match=r"once hev_gym\.agents is imported"):
        ev.evaluate("pretrained", with_dp=False)
    assert ev.policy_names() == tuple(ev.POLICIES)

    import importlib

    import hev_gym.agents

    importlib.reload(hev_gym.agents)  # registers again, into the emptied registry
    assert ev.policy_names()[-2:] == ("agent:PATH.zip", "pretrained")
    with pytest.raises(ValueError, match="is a baseline"):
        ev.register_policy_loader("dp", lambda *a: None)
