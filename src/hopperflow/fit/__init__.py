"""hopperflow.fit: see the modules of this package; ``hopperflow.fit.<module>`` imports one on first use."""
from .._lazy import submodules

__getattr__ = submodules(__name__)
