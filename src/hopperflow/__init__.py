"""hopperflow: stochastic dynamics of granular hopper flow and clogging.

Implements Hathcock, Dillavou, Hanlan, Durian & Tu, "Stochastic dynamics of granular hopper
flows: a configurational mode controls the stability of clogs": the four-state representation,
the Langevin model with its hidden mode, the coupled Fokker-Planck theory, the experiment pipeline
from tracked grains to event statistics, the arch analysis and a virtual hopper on LAMMPS.
"""
from __future__ import annotations

__version__ = "0.1.0"

from .errors import ConvergenceError, DataFileError, HopperflowError, ParameterError, SchemaError
from .segmentation import Segmentation, Thresholds
from .events import EVENT_COLUMNS, event_definition, flow_rate, segment, summarize_events, validate_events
from .io.events import read_events, write_events
from .io.mass import read_mass, write_mass
from .io.series import open_series
from .io.tracks import read_tracks
from .model.first_passage import FirstPassageResult, first_passage
from .model.fokker_planck import OccupationResult, QSDResult, occupation_density, quasi_stationary
from .model.fourstate import FourStateModel
from .model.fourstate_fit import ClogTimeGoodnessOfFit, FourStateFit
from .model.langevin import LangevinResult, simulate
from .model.predict import Prediction, predict
from .model.params import LangevinParams
from .model.potential import barrier, effective_potential
from .model.presets import load_preset, preset_names
from .arches import ArchDensityMap, ArchFinder, ClogPredictor, Outlet, compare_features, evaluate_classifiers, find_arch, find_arches
from .dem import DEMConfig, load_dem_config, load_dem_sample, run_dem
from .io.snapshots import read_snapshots
from .pipeline import TrackMetadata, analyze_tracks, flow_statistics, synthetic_recording

__all__ = [
    "__version__",
    "HopperflowError",
    "ParameterError",
    "SchemaError",
    "DataFileError",
    "ConvergenceError",
    "Segmentation",
    "Thresholds",
    "event_definition",
    "EVENT_COLUMNS",
    "validate_events",
    "read_events",
    "write_events",
    "segment",
    "flow_rate",
    "summarize_events",
    "read_mass",
    "write_mass",
    "read_tracks",
    "open_series",
    "simulate",
    "LangevinResult",
    "predict",
    "Prediction",
    "quasi_stationary",
    "QSDResult",
    "occupation_density",
    "OccupationResult",
    "first_passage",
    "FirstPassageResult",
    "effective_potential",
    "barrier",
    "TrackMetadata",
    "analyze_tracks",
    "flow_statistics",
    "synthetic_recording",
    "Outlet",
    "ArchFinder",
    "find_arch",
    "find_arches",
    "ArchDensityMap",
    "compare_features",
    "evaluate_classifiers",
    "ClogPredictor",
    "read_snapshots",
    "DEMConfig",
    "load_dem_config",
    "load_dem_sample",
    "run_dem",
    "FourStateModel",
    "FourStateFit",
    "ClogTimeGoodnessOfFit",
    "LangevinParams",
    "load_preset",
    "preset_names",
]
