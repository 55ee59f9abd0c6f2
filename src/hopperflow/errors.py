"""Exceptions raised by hopperflow.

Every error that bad input can cause is a :class:`HopperflowError`; its message is one line that
names the parameter, file, column or row at fault.  The command line turns these into
``error: <message>`` on stderr and exit status 2, without a traceback.
"""
from __future__ import annotations

__all__ = ["HopperflowError", "ParameterError", "SchemaError", "DataFileError", "ConvergenceError"]


class HopperflowError(ValueError):
    """Base class of every input error hopperflow raises on purpose."""


class ParameterError(HopperflowError):
    """A model or method parameter is outside its domain."""


class SchemaError(HopperflowError):
    """A table lacks a column, has a value of the wrong kind, or violates a row constraint."""


class DataFileError(HopperflowError):
    """A file cannot be read as the format it claims to be (not ours, truncated, unreadable)."""


class ConvergenceError(HopperflowError):
    """A numerical method (eigen-solve, fit, root find) did not converge; says which and why."""
