"""hopperflow: stochastic dynamics of granular hopper flow and clogging.

Implements Hathcock, Dillavou, Hanlan, Durian & Tu, "Stochastic dynamics of granular hopper
flows: a configurational mode controls the stability of clogs": the four-state representation,
the Langevin model with its hidden mode, the coupled Fokker-Planck theory, the experiment pipeline
from tracked grains to event statistics, the arch analysis and a virtual hopper on LAMMPS.
"""
from __future__ import annotations

__version__ = "0.1.0"

from .errors import ConvergenceError, DataFileError, HopperflowError, ParameterError, SchemaError
from .events import EVENT_COLUMNS, validate_events

__all__ = [
    "__version__",
    "HopperflowError",
    "ParameterError",
    "SchemaError",
    "DataFileError",
    "ConvergenceError",
    "EVENT_COLUMNS",
    "validate_events",
]
