"""Deprecated home of the four-state maximum-likelihood fit: it is :mod:`hopperflow.fit.fourstate` now.

``from hopperflow.model.fourstate_fit import FourStateFit`` (and ``ClogTimeGoodnessOfFit``,
``fit_fourstate``, ``clog_time_gof``) still works for one release, with a DeprecationWarning.  The
estimators moved up to :mod:`hopperflow.fit`, above the model they fit; this alias is the one
arrow from :mod:`hopperflow.model` up to :mod:`hopperflow.fit` (listed in tests/test_import_graph.py).
Remove it when nothing imports it (``hopperflow.pipeline.stats.threshold_sensitivity`` still does).
"""
from __future__ import annotations

import warnings

_MOVED = ("FourStateFit", "ClogTimeGoodnessOfFit", "fit_fourstate", "clog_time_gof")


def __getattr__(name: str):
    if name not in _MOVED:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    warnings.warn(f"hopperflow.model.fourstate_fit.{name} moved to hopperflow.fit.fourstate.{name}",
                  DeprecationWarning, stacklevel=2)
    from ..fit import fourstate

    return getattr(fourstate, name)
