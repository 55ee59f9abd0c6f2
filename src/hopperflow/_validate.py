"""Small checks shared by the parameter classes (private)."""
from __future__ import annotations

import math
from numbers import Real

from .errors import ParameterError


def real(name: str, value, *, positive: bool = False, nonnegative: bool = False) -> float:
    """Return ``value`` as a finite float or raise :class:`ParameterError` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, Real):
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise ParameterError(f"parameter {name!r} must be a real number, got {value!r}") from None
    value = float(value)
    if not math.isfinite(value):
        raise ParameterError(f"parameter {name!r} must be finite, got {value!r}")
    if positive and not value > 0:
        raise ParameterError(f"parameter {name!r} must be > 0, got {value!r}")
    if nonnegative and not value >= 0:
        raise ParameterError(f"parameter {name!r} must be >= 0, got {value!r}")
    return value


def count(name: str, value, *, minimum: int = 0) -> int:
    """Return ``value`` as an int >= ``minimum`` or raise :class:`ParameterError`."""
    if isinstance(value, bool):
        raise ParameterError(f"parameter {name!r} must be an integer, got {value!r}")
    try:
        ivalue = int(value)
    except (TypeError, ValueError, OverflowError):
        raise ParameterError(f"parameter {name!r} must be an integer, got {value!r}") from None
    if ivalue != value:
        raise ParameterError(f"parameter {name!r} must be an integer, got {value!r}")
    if ivalue < minimum:
        raise ParameterError(f"parameter {name!r} must be >= {minimum}, got {ivalue}")
    return ivalue


def plain(value):
    """A numpy scalar as the Python number it holds (for messages: ``3``, not ``np.int64(3)``)."""
    return value.item() if hasattr(value, "item") and getattr(value, "ndim", 1) == 0 else value


def reject_rows(bad, message, error=None) -> None:
    """Raise for the first row where ``bad`` is True: ``error(message(position))`` (SchemaError by
    default); nothing when no row is bad.  The one form of "find the first bad row, name it"."""
    import numpy as np

    bad = np.asarray(bad, bool)
    if bad.any():
        from .errors import SchemaError

        raise (error or SchemaError)(message(int(np.flatnonzero(bad)[0])))
