"""How the plant's functions are compiled (numba): the options every one of them takes, the
check that numba can cache them on disk, and the one-line notice shown while they compile.

A first use compiles the plant step for about a minute with nothing else on screen; numba
then caches it on disk, and later processes load it in about a second. So when numba starts
compiling one of the plant's functions (numba's ``numba:compile`` event, which a load from the
disk cache does not raise), one line goes to stderr, once per process::

    hev-gym: compiling the plant step for first use (about a minute; cached in DIR)...

A process forked after it was shown does not show it again (the flag is inherited); the
environment variable :data:`QUIET_VARIABLE` set to ``1`` silences it.
"""

from __future__ import annotations

import os
import sys

from numba.core import event

#: set to "1" to silence the notice
QUIET_VARIABLE = "HEV_GYM_QUIET_COMPILE"


def _can_cache() -> bool:
    """Whether numba can cache compiled code for this directory's modules: beside the source
    (``__pycache__``), in ``NUMBA_CACHE_DIR`` or in the user's cache directory. Where none is
    writable (a read-only install run by a user without a writable home) numba's
    ``cache=True`` fails at import; the plant is then compiled in every process instead."""
    from numba.core.caching import FunctionCache

    try:
        FunctionCache(_can_cache)
    except RuntimeError:  # "no locator available"
        import warnings

        warnings.warn("hev-gym: numba cannot cache the compiled plant step here (no writable "
                      "__pycache__ beside hev_gym/plant, NUMBA_CACHE_DIR or user cache "
                      "directory), so each process compiles it anew (about a minute); set "
                      "NUMBA_CACHE_DIR to a writable directory", RuntimeWarning, stacklevel=2)
        return False
    return True


#: numba options of every compiled function of the plant
JIT_OPTIONS = {"cache": _can_cache(), "error_model": "numpy", "nogil": True, "_nrt": False}


def cache_dir() -> str | None:
    """The directory numba caches the plant's compiled functions in (None: none)."""
    if not JIT_OPTIONS["cache"]:
        return None
    from numba.core.caching import FunctionCache

    try:
        return FunctionCache(_can_cache)._cache_path
    except (RuntimeError, AttributeError):  # (numba's internals moved)
        return None


def notice() -> str:
    """The line shown while the plant step compiles."""
    where = cache_dir()
    cached = f"cached in {where}" if where else "not cached: no writable cache directory"
    return f"hev-gym: compiling the plant step for first use (about a minute; {cached})..."


class _Notice(event.Listener):
    """Shows :func:`notice` on stderr when numba starts compiling a function of the plant."""

    shown = False

    def on_start(self, ev: event.Event) -> None:
        if _Notice.shown or os.environ.get(QUIET_VARIABLE) == "1":
            return
        func = getattr(ev.data.get("dispatcher"), "py_func", None)
        # (the plant's, which its "about a minute" is about; DP's own loops compile far sooner)
        if not getattr(func, "__module__", "").startswith("hev_gym.plant."):
            return
        _Notice.shown = True
        print(notice(), file=sys.stderr, flush=True)

    def on_end(self, ev: event.Event) -> None:
        pass


event.register("numba:compile", _Notice())
