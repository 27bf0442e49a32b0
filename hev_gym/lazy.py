"""A package's exported names, imported on first use (PEP 562).

``import hev_gym`` and the ``hev-gym`` commands that need neither the compiled plant nor the
environments (``hev-gym cycles``, ``hev-gym configs``, ``hev-gym --help``) then do not load
numba or the plant step; ``hev_gym.Plant``, ``from hev_gym import simulate`` and
``dir(hev_gym)`` work as if every name were imported up front.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any


def lazy_exports(package: str, exports: Mapping[str, str]
                 ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package``: each name of ``exports`` (name -> the module
    that defines it) is imported from its module when first looked up, then kept in the
    package's namespace."""

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(exports))

    return __getattr__, __dir__
