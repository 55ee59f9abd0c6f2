"""hopperflow.model: see the modules of this package; ``hopperflow.model.<module>`` imports one on first use.

The models and what an observation makes of them (four-state: ``fourstate``, ``observed``; the
Langevin model, the Fokker-Planck theory).  They sit below the estimators of :mod:`hopperflow.fit`
and import nothing from that package (tests/test_import_graph.py).
"""
from .._lazy import submodules

__getattr__ = submodules(__name__)
