"""Imports on first use (private): a package's submodules (``hf.model.langevin``), and implementations bound by name.

:func:`bind` and :func:`bound` let a lower layer offer a convenience that a higher layer implements
without importing it: :meth:`hopperflow.FourStateModel.fit` (a model) runs the estimators of
:mod:`hopperflow.fit`, which the model does not import; the package root names the implementation
(``hopperflow/__init__.py``), and it is imported when the method is first called.
"""
from __future__ import annotations

import importlib
import importlib.util

# role -> "package.module:attribute", filled by the package root
_BOUND: dict[str, str] = {}


def submodules(package: str):
    """A module ``__getattr__`` that imports ``package.<name>`` when ``name`` is a submodule."""

    def __getattr__(name: str):
        if not name.startswith("_") and importlib.util.find_spec(f"{package}.{name}") is not None:
            return importlib.import_module(f"{package}.{name}")
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__


def bind(role: str, target: str) -> None:
    """Name the implementation of ``role``: ``"package.module:attribute"``, imported by :func:`bound`."""
    module, sep, attribute = target.partition(":")
    if not (module and sep and attribute):
        raise ValueError(f"target {target!r} is not 'package.module:attribute'")
    _BOUND[role] = target


def bound(role: str):
    """The implementation bound to ``role`` (its module is imported on the first call)."""
    try:
        target = _BOUND[role]
    except KeyError:
        raise LookupError(f"no implementation is bound to {role!r}") from None
    module, _, attribute = target.partition(":")
    return getattr(importlib.import_module(module), attribute)


def bindings() -> dict[str, str]:
    """Every role and its target (a copy), for the tests of the import graph."""
    return dict(_BOUND)
