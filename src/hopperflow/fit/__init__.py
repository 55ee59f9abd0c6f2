"""hopperflow.fit: see the modules of this package; ``hopperflow.fit.<module>`` imports one on first use.

The estimators: of the four-state model (``fourstate``: the maximum-likelihood fit and the delta
method; ``detection``: the fit corrected for the segmentation's detection limits) and of the
Langevin model (``calibrate``, ``simulation``, ``histograms``, ``outlet``).  They import the models
of :mod:`hopperflow.model`, never the other way round.
"""
from .._lazy import submodules

__getattr__ = submodules(__name__)
