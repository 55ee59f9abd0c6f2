"""Attribute access to a package's submodules on first use (private): ``hf.model.langevin``."""
from __future__ import annotations

import importlib
import importlib.util


def submodules(package: str):
    """A module ``__getattr__`` that imports ``package.<name>`` when ``name`` is a submodule."""

    def __getattr__(name: str):
        if not name.startswith("_") and importlib.util.find_spec(f"{package}.{name}") is not None:
            return importlib.import_module(f"{package}.{name}")
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
