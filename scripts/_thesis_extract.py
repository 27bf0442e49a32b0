"""The command line of the ``scripts/extract_*.py`` transcriptions: the thesis text in, CSV
files out.

Each script gives its description and a function from the thesis text's lines to its outputs
(file name, rows, columns); :func:`main` reads the arguments and the text, writes each output
into ``--out-dir`` (default ``hev_gym/thesis_data/``, where the committed files are) and says
what it wrote.
"""

from __future__ import annotations

import argparse
import csv
import io
import os
from collections.abc import Callable, Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
OUT_DIR = REPO / "hev_gym" / "thesis_data"

#: one output file: its name, its rows and its columns in order
Output = tuple[str, list[dict[str, str]], list[str]]


def csv_text(rows: list[dict[str, str]], columns: list[str]) -> str:
    """``rows`` as the committed CSV files hold them (``\\n`` line ends, header first)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def main(description: str, extract: Callable[[list[str]], Sequence[Output]],
         argv: list[str] | None = None) -> int:
    """Run a transcription: ``extract`` gets the thesis text's lines (line ends kept)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("thesis", nargs="?", type=Path,
                        default=os.environ.get("HEV_GYM_THESIS") or None,
                        help="path to the thesis text (default: $HEV_GYM_THESIS)")
    parser.add_argument("--out-dir", type=Path, default=OUT_DIR)
    args = parser.parse_args(argv)
    if args.thesis is None:
        parser.error("give the path of the thesis text (it is not in the repository), or set "
                     "HEV_GYM_THESIS to it")

    lines = args.thesis.read_text(encoding="utf-8").splitlines(keepends=True)
    outputs = extract(lines)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    for name, rows, columns in outputs:
        path = args.out_dir / name
        with path.open("w", encoding="utf-8", newline="") as fh:
            fh.write(csv_text(rows, columns))
        print(f"wrote {path} ({len(rows)} rows)")
    return 0
