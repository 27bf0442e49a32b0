"""Writing result files so that none is ever half written.

Every file hev-gym writes as a result goes through :func:`atomic_write`: the data goes to a
temporary file beside the target (``.<name>.tmp-<pid>``, the pattern a resumed sweep cleans
up), which is then renamed over it. A reader sees the old file or the complete new one; a
write that fails (a full disk, Ctrl-C) leaves no temporary file behind.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["atomic_write", "temporary_name"]


def temporary_name(path: str | os.PathLike[str]) -> Path:
    """The temporary file :func:`atomic_write` uses for ``path``."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def atomic_write(path: str | os.PathLike[str], data: str | bytes) -> None:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` atomically."""
    tmp = temporary_name(path)
    try:
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
