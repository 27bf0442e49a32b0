"""The ``hev-gym`` command's start-up: the whole process of a quick command, and what it loads.

Runs each command in a new process of the interpreter given (default: this one) from a
temporary directory, ``--repeat`` times, and prints the median wall time of the process
(interpreter start to exit) and whether numba (the compiled plant step) and torch were
loaded. Nothing is written but the temporary directory, which is removed.

    python benchmarks/bench_cli.py [--repeat N] [--python PATH]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time

#: quick commands: they list or explain, and need neither the plant step nor an agent
COMMANDS = (["cycles"], ["configs"], ["--help"], ["simulate", "--help"])

# the child runs the command as the console script does, then says what it loaded
_CHILD = """
import sys
from hev_gym.cli import main
try:
    main({argv!r})
except SystemExit:
    pass
sys.stdout.flush()
print("loaded:", "numba" in sys.modules, "torch" in sys.modules, file=sys.stderr)
"""


def measure(python: str, argv: list[str], repeat: int, cwd: str) -> tuple[float, str]:
    walls, loaded = [], ""
    for _ in range(repeat):
        t0 = time.perf_counter()
        proc = subprocess.run([python, "-c", _CHILD.format(argv=argv)], capture_output=True,
                              text=True, check=True, cwd=cwd, timeout=300)
        walls.append(time.perf_counter() - t0)
        loaded = proc.stderr.strip().splitlines()[-1]
    return statistics.median(walls), loaded


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="processes per command (5)")
    ap.add_argument("--python", default=sys.executable,
                    help="the interpreter whose hev_gym is timed (default: this one)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        print(f"hev-gym start-up, {args.python}, median of {args.repeat} processes")
        for argv in COMMANDS:
            wall, loaded = measure(args.python, argv, args.repeat, tmp)
            _, numba, torch = loaded.split()
            print(f"hev-gym {' '.join(argv):<16} {wall:5.2f} s   numba loaded: {numba:<5}  "
                  f"torch loaded: {torch}")


if __name__ == "__main__":
    main()
