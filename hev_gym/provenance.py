"""Which code computed a result: a digest of the source files of packages.

The DP cache and the sweeps' cell files are keyed by it, so that an upgraded hev-gym, or an
edited checkout, never reads back what another code computed.
"""

from __future__ import annotations

import hashlib
import importlib.util
from pathlib import Path

#: the files that make a result: code, configurations and data tables
SOURCE_SUFFIXES = frozenset({".py", ".toml", ".csv"})


def source_digest(*packages: str) -> str:
    """SHA-256 (hex) of every source file of each package named (:data:`SOURCE_SUFFIXES`, by
    path within the package, in order; compiled caches left out). The packages are found, not
    imported: hashing them needs only their files."""
    h = hashlib.sha256()
    for package in packages:
        spec = importlib.util.find_spec(package)
        if spec is None or spec.origin is None:
            raise ModuleNotFoundError(f"no package {package!r} to digest")
        root = Path(spec.origin).parent
        for path in sorted(root.rglob("*")):
            if path.suffix in SOURCE_SUFFIXES and "__pycache__" not in path.parts:
                h.update(path.relative_to(root).as_posix().encode())
                h.update(path.read_bytes())
    return h.hexdigest()
