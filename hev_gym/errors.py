"""User-facing error types.

Every error a user can cause by bad input (a name, a file, a parameter) is one of these; the
CLI prints their message without a traceback and exits with status 2.
"""

from __future__ import annotations


class HevGymError(ValueError):
    """Base class of all user errors raised by hev_gym."""


class ParameterError(HevGymError):
    """A parameter is unknown, out of range or of the wrong type."""


class ConfigError(HevGymError):
    """A powertrain specification is unknown or malformed."""
