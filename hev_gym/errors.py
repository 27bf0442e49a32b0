"""User-facing error types.

Every error a user can cause by bad input (a name, a file, a parameter) is one of these; the
CLI prints their message without a traceback and exits with status 2.
"""

from __future__ import annotations

from typing import Any

#: the longest value an error message quotes whole (:func:`one_line`, :func:`shorten`)
MAX_QUOTED_CHARS = 200


def shorten(text: str, limit: int = MAX_QUOTED_CHARS) -> str:
    """``text`` as an error message shows it: whole up to ``limit`` characters, else its
    first ``limit`` followed by "…" and its full length, so that a huge input does not make
    a huge message."""
    return text if len(text) <= limit else f"{text[:limit]}{_cut(len(text))}"


def one_line(value: Any, limit: int = MAX_QUOTED_CHARS) -> str:
    """``value`` as an error message quotes it: its ``repr`` on one line (a 2-D array's spans
    several), :func:`shorten`-ed; a string is quoted as the ``repr`` of its first ``limit``
    characters."""
    if isinstance(value, str):
        return repr(value) if len(value) <= limit else f"{value[:limit]!r}{_cut(len(value))}"
    return shorten(" ".join(repr(value).split()), limit)


def _cut(length: int) -> str:
    return f"… ({length:,} characters)"


class HevGymError(ValueError):
    """Base class of all user errors raised by hev_gym."""


class ParameterError(HevGymError):
    """A parameter is unknown, out of range or of the wrong type."""


class ConfigError(HevGymError):
    """A powertrain specification is unknown or malformed."""


class Interrupted(HevGymError):
    """A long run stopped by the user after saving what it had (the CLI exits with 130)."""

    exit_code = 130


class MissingExtraError(HevGymError):
    """A feature needs an optional extra that is not installed."""


def said_of(where: str, exc: Exception, sep: str = ": ") -> str:
    """``exc``'s message as said of ``where`` (a file, a table): prefixed with it unless a
    check inside already named it."""
    message = str(exc)
    return message if message.startswith(where) else f"{where}{sep}{message}"


def require_extra(extra: str, *modules: str, load: bool = True) -> None:
    """Raise :class:`MissingExtraError` unless every module imports (``load=False``: is
    installed, without importing it -- for a process that only hands the work to others,
    where torch's import alone takes seconds)."""
    import importlib
    import importlib.util

    for name in modules:
        try:
            if load:
                importlib.import_module(name)
            elif importlib.util.find_spec(name) is None:
                raise ImportError(name)
        except ImportError:
            raise MissingExtraError(
                f"this needs the [{extra}] extra ({name} is not installed): "
                f"pip install 'hev-gym[{extra}]'"
            ) from None
