"""One validator for the numbers parameters are made of: finite, and positive (or >= 0).

The frozen parameter dataclasses of every floor call it from their ``__post_init__``, each
with its own error class, so a bad value is refused where it is made, with a message that
names the parameter.
"""

from __future__ import annotations

import math
from numbers import Real


def check_positive(
    name: str, value: object, error: type[Exception] = ValueError, *, allow_zero: bool = False
) -> float:
    """``value`` as a float if it is a finite real number > 0 (>= 0 with ``allow_zero``).

    Parameters
    ----------
    name
        What the value is, as the user knows it (a field, a TOML key, a CLI option).
    value
        The value to check; booleans are refused, though Python counts them as numbers.
    error
        The exception class to raise (the caller's own, e.g. ``LawError``).
    allow_zero
        Accept 0 as well.

    Raises
    ------
    error
        With ``"<name> must be a finite number > 0, got <value>"`` (or ``>= 0``).
    """
    ok = isinstance(value, Real) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        raise error(
            f"{name} must be a finite number {'>= 0' if allow_zero else '> 0'}, got {value!r}"
        )
    return float(value)
