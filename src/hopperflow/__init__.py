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
from .io.events import read_events, write_events
from .model.fourstate import FourStateModel
from .model.fourstate_fit import ClogTimeGoodnessOfFit, FourStateFit
from .model.params import LangevinParams
from .model.presets import load_preset, preset_names

__all__ = [
    "__version__",
    "HopperflowError",
    "ParameterError",
    "SchemaError",
    "DataFileError",
    "ConvergenceError",
    "EVENT_COLUMNS",
    "validate_events",
    "read_events",
    "write_events",
    "FourStateModel",
    "FourStateFit",
    "ClogTimeGoodnessOfFit",
    "LangevinParams",
    "load_preset",
    "preset_names",
]
