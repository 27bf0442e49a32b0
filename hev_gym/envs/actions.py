"""Checking an action's type before its values: real numbers only.

``np.asarray(action, dtype=float64)`` takes strings (``"0.5"``), drops the imaginary part of
complex numbers and raises ``TypeError`` for a dict; an action of any dtype but integer or
float is refused here with a ``ValueError`` before the env changes any state. (The check is
:func:`hev_gym.params.as_real_array`, which ``simulate`` shares.)
"""

from __future__ import annotations

from hev_gym.errors import one_line
from hev_gym.params import as_real_array

__all__ = ["as_real_array", "one_line"]
