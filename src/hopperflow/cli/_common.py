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


def _deprecated(old: str, new: str) -> None:
    click.echo(f"warning: {old} is deprecated and will go in the next release; use {new}", err=True)


def progress_option(default=True, help_text: str = "Progress bars."):
    """``--progress/--no-progress``, the one spelling on every command; the command gets
    ``progress`` (bool, or None for the command's own default).  ``--quiet``, the old spelling of
    ``--no-progress``, still works for one release with a warning."""
    def deco(func):
        import functools

        @functools.wraps(func)
        def wrapper(*args, progress=None, quiet=False, **kwargs):
            if quiet:
                _deprecated("--quiet", "--no-progress")
                progress = False
            return func(*args, progress=default if progress is None else progress, **kwargs)

        wrapper = click.option("--quiet", "quiet", is_flag=True, hidden=True)(wrapper)
        return click.option("--progress/--no-progress", "progress", default=None,
                            help=f"{help_text} [default: {'on' if default is True else 'off' if default is False else default}]")(wrapper)
    return deco


def workers_option(old: str | None = None, default=None, help_text: str = "Workers"):
    """``--workers N``, the one spelling of parallelism on every command; ``old`` (``--threads``,
    ``--processes``) still works for one release with a warning.  The command gets ``workers``."""
    def deco(func):
        import functools

        @functools.wraps(func)
        def wrapper(*args, workers=None, old_workers=None, **kwargs):
            if old_workers is not None:
                _deprecated(old, "--workers")
                workers = old_workers if workers is None else workers
            return func(*args, workers=default if workers is None else workers, **kwargs)

        if old:
            wrapper = click.option(old, "old_workers", type=int, default=None, hidden=True)(wrapper)
        return click.option("--workers", "workers", type=int, default=None, help=help_text)(wrapper)
    return deco
