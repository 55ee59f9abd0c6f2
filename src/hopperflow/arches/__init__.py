"""Arch analysis: the arch over the outlet at each stop, its shape, maps, and pause/clog prediction.

See ``docs/arches.md`` for the definitions.  The main entry points:

- :class:`Outlet` (outlet position, width, y orientation, supports) and :class:`ArchFinder` /
  :func:`find_arch` for one frame, :func:`find_arches` for a snapshot table (one row per event);
- :func:`arch_features` / :func:`arch_angles` (shape statistics);
- :class:`ArchDensityMap` (averaged positional arch densities, Fig. 4b);
- :func:`compare_features` (pauses vs clogs, pauses binned by duration, Fig. 4c-d);
- :func:`evaluate_classifiers` and :class:`ClogPredictor` (classifier, early warning);
- :func:`synthetic_snapshots` (labelled synthetic stops for tests).
"""
from __future__ import annotations

from .detect import DEFINITIONS, STATUSES, Arch, ArchFinder, find_arch, find_arch_allpairs
from .features import FEATURE_NAMES, arch_angles, arch_features
from .geometry import Outlet
from .synthetic import ArchClass, synthetic_arch, synthetic_snapshots
from .table import ARCH_COLUMNS, find_arches

__all__ = [
    "Outlet", "Arch", "ArchFinder", "find_arch", "find_arch_allpairs", "find_arches", "DEFINITIONS", "STATUSES",
    "ARCH_COLUMNS", "FEATURE_NAMES", "arch_features", "arch_angles",
    "ArchClass", "synthetic_arch", "synthetic_snapshots",
]
