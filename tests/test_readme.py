"""The README's Python examples run as written (with smaller budgets where they train)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"
#: the README's PPO budget, and the test's: one rollout of the example's n_steps=512 and its
#: update (the same calls, a quarter of the steps)
README_BUDGET, TEST_BUDGET = "total_timesteps=2048", "total_timesteps=512"


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)


def test_readme_has_the_examples():
    blocks = _python_blocks()
    assert len(blocks) >= 2
    assert any("PowerManager-v0" in b for b in blocks)


@pytest.mark.parametrize("index", range(len(_python_blocks())))
def test_readme_python_block_runs(index, capsys, tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    code = _python_blocks()[index]
    if "PPO(" in code:
        assert README_BUDGET in code  # (a changed budget: update README_BUDGET)
        code = code.replace(README_BUDGET, TEST_BUDGET)
        # SB3's default logger makes an SB3-<time> folder: in the test's own, not the temp dir
        monkeypatch.setenv("SB3_LOGDIR", str(tmp_path))
    exec(compile(code, f"README.md python block {index}", "exec"), {"__name__": "__readme__"})


def _bash_blocks() -> list[str]:
    return re.findall(r"```bash\n(.*?)```", README.read_text(encoding="utf-8"), re.S)


def test_first_command_runs_the_benchmark_and_second_is_ci():
    """The front door: the first command sets up and runs the main job, the second is the
    test command that `.ci/run` runs."""
    first, second = (b.strip() for b in _bash_blocks()[:2])
    assert first == 'pip install ".[train,plot]" && hev-gym benchmark'
    assert second == 'pip install -e ".[test]" && python -m pytest'
    ci = (README.parent / ".ci" / "run").read_text(encoding="utf-8")
    assert 'python -m pip install -e ".[test]" && python -m pytest' in ci
