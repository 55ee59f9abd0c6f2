"""Helpers shared by the command modules (private)."""
from __future__ import annotations

import json
import math

import click


def _jsonable(obj):
    import numpy as np  # not at import time: the command line starts without numpy

    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        value = float(obj)
        return value if math.isfinite(value) else None
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def echo_json(obj) -> None:
    """Print ``obj`` as one JSON object (NaN and inf become null, numpy scalars plain numbers)."""
    click.echo(json.dumps(_jsonable(obj), indent=2, allow_nan=False))


def _is_float(value) -> bool:
    # a Python float or a numpy floating scalar, without importing numpy
    return isinstance(value, float) or (type(value).__module__ == "numpy" and "float" in type(value).__name__)


def echo_table(rows: list[tuple[str, object, str]]) -> None:
    """Print ``(name, value, unit)`` rows as an aligned two-column table."""
    width = max(len(r[0]) for r in rows)
    for name, value, unit in rows:
        text = f"{value:.6g}" if _is_float(value) else str(value)
        click.echo(f"{name:<{width}}  {text} {unit}".rstrip())
