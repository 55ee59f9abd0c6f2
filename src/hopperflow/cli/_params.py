"""The ``--params PARAMS.toml`` / ``--preset NAME`` pair shared by every command that needs a model."""
from __future__ import annotations

import functools

import click


def params_options(func):
    """Add ``--params`` and ``--preset`` to a command; the wrapped function gets ``params``
    (a :class:`hopperflow.LangevinParams`) instead of the two raw options."""

    @click.option("--params", "params_path", type=click.Path(dir_okay=False), default=None,
                  help="Langevin parameters, a TOML file (keys x0, tau0, delta, eps, r0, r1, r10, psi).")
    @click.option("--preset", default=None, help="A shipped parameter preset instead of --params, e.g. paper-D3.86.")
    @functools.wraps(func)
    def wrapper(*args, params_path=None, preset=None, **kwargs):
        from ..model.presets import load_params

        return func(*args, params=load_params(params_path, preset), **kwargs)

    return wrapper
