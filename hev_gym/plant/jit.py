"""How the plant's functions are compiled (numba): the options every one of them takes, the
check that numba can cache them on disk, and the one-line notice shown while they compile.

A first use compiles the plant step for about a minute with nothing else on screen; numba
then caches it on disk, and later processes load it in about a second. So when numba starts
compiling one of the plant's functions (numba's ``numba:compile`` event, which a load from the
disk cache does not raise), one line goes to stderr, once per process::

    hev-gym: compiling the plant step for first use (about a minute; cached in DIR)...

A process forked after it was shown does not show it again (the flag is inherited); the
environment variable :data:`QUIET_VARIABLE` set to ``1`` silences it.

numba builds what a compiled function calls into its compiled code, but checks only the
function's own source file to tell whether its cached code is still current. hev-gym's
compiled functions call the plant step's (``kernel.py``, ``commands.py``) from other files
(``dp_loops.py``), so their cached code is checked against those files too
(:func:`source_stamp`): after an upgrade or an edit of the plant step, nothing compiled
against the old one is loaded.
"""

from __future__ import annotations

import functools
import hashlib
import os
import sys

from numba.core import caching, event

#: set to "1" to silence the notice
QUIET_VARIABLE = "HEV_GYM_QUIET_COMPILE"


#: the plant step's source files, which every compiled function of hev-gym is cached against
PLANT_SOURCES = tuple(os.path.join(os.path.dirname(os.path.abspath(__file__)), name)
                      for name in ("commands.py", "kernel.py"))


@functools.cache
def _file_digest(path: str, mtime_ns: int, size: int) -> bytes:
    with open(path, "rb") as f:  # (keyed by mtime and size: a changed file is read again)
        return hashlib.sha256(f.read()).digest()


def source_stamp(py_file: str) -> bytes:
    """What a compiled function of ``py_file`` is cached against: the contents of that file
    and of :data:`PLANT_SOURCES`."""
    h = hashlib.sha256()
    for path in dict.fromkeys((*PLANT_SOURCES, os.path.abspath(py_file))):
        st = os.stat(path)
        h.update(_file_digest(path, st.st_mtime_ns, st.st_size))
    return h.digest()


def _stamped(base: type) -> type:
    """numba's cache locator ``base``, for hev-gym's functions only, with :func:`source_stamp`."""

    class Locator(base):
        def get_source_stamp(self):
            return source_stamp(self._py_file)

        @classmethod
        def from_function(cls, py_func, py_file):
            if not getattr(py_func, "__module__", "").startswith("hev_gym."):
                return None  # (any other package's functions: numba's own locators)
            return super().from_function(py_func, py_file)

    Locator.__name__ = Locator.__qualname__ = "HevGym" + base.__name__.lstrip("_")
    return Locator


def _install_locators() -> bool:
    """Put :func:`_stamped` versions of numba's file-backed locators first in numba's list
    (its cache directory in ``NUMBA_CACHE_DIR``, beside the source, or the user's); False
    where this numba's caching has other names (its own check then applies)."""
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    names = ("UserProvidedCacheLocator", "InTreeCacheLocator", "UserWideCacheLocator")
    bases = [getattr(caching, n, None) or getattr(caching, "_" + n, None) for n in names]
    classes = getattr(impl, "_locator_classes", None)
    if not isinstance(classes, list) or None in bases:
        return False
    if not any(c.__name__.startswith("HevGym") for c in classes):
        classes[:0] = [_stamped(b) for b in bases]
    return True


LOCATORS_INSTALLED = _install_locators()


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
