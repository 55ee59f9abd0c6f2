"""Arch analysis: the arch over the outlet at each stop, its shape, maps, and pause/clog prediction.

See ``docs/arches.md`` for the definitions.  The main entry points:

- :class:`Outlet` (outlet position, width, y orientation, supports) and :class:`ArchFinder` /
  :func:`find_arch` for one frame, :func:`find_arches` for a snapshot table (one row per event);
- :func:`arch_features` / :func:`arch_angles` (shape statistics);
- :class:`ArchDensityMap` (averaged positional arch densities, Fig. 4b);
- :func:`compare_features`, :func:`contrast_features` (pauses vs clogs, pauses binned by duration,
  Fig. 4c-d);
- :func:`evaluate_classifiers` and :class:`ClogPredictor` (classifier, early warning; needs
  scikit-learn);
- :func:`snapshots_from_tracks` (stop snapshots from a laboratory's tracks, events and mass series);
- :func:`synthetic_snapshots` (labelled synthetic stops for tests).
"""
from __future__ import annotations

from .classify import DEFAULT_FEATURES, ClassifierReport, ClogPredictor, evaluate_classifiers
from .compare import (FIG4_FEATURES, PAPER_SIGNS, attach_pause_durations, compare_features, contrast_features,
                      duration_correlation, paper_comparison)
from .density import ArchDensityMap
from .detect import DEFINITIONS, STATUSES, Arch, ArchFinder, find_arch, find_arch_allpairs
from .features import FEATURE_NAMES, arch_angles, arch_features
from .from_tracks import snapshots_from_tracks
from .geometry import Outlet
from .synthetic import CLOG_CLASS, PAUSE_CLASS, ArchClass, synthetic_arch, synthetic_snapshots
from .table import ARCH_COLUMNS, find_arches, read_arch_table, write_arch_table

__all__ = [
    "Outlet", "Arch", "ArchFinder", "find_arch", "find_arch_allpairs", "find_arches", "DEFINITIONS", "STATUSES",
    "ARCH_COLUMNS", "read_arch_table", "write_arch_table",
    "FEATURE_NAMES", "arch_features", "arch_angles",
    "ArchDensityMap",
    "FIG4_FEATURES", "compare_features", "contrast_features", "duration_correlation", "attach_pause_durations",
    "PAPER_SIGNS", "paper_comparison",
    "DEFAULT_FEATURES", "ClassifierReport", "ClogPredictor", "evaluate_classifiers",
    "ArchClass", "CLOG_CLASS", "PAUSE_CLASS", "synthetic_arch", "synthetic_snapshots",
    "snapshots_from_tracks",
]
