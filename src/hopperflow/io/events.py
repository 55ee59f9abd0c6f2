"""Read and write event tables (Parquet or CSV), validated on the way in and out."""
from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..events import validate_events
from ._tables import read_table, write_table

__all__ = ["read_events", "write_events"]


def read_events(path) -> pd.DataFrame:
    """Read an event table from ``.parquet`` or ``.csv`` and validate it.

    Parameters
    ----------
    path : str or os.PathLike
        The file; its suffix picks the format.

    Returns
    -------
    pandas.DataFrame
        The validated table (see :func:`hopperflow.validate_events`).
    """
    df = read_table(path, "event table")
    return validate_events(df, source=str(path))


def write_events(events: pd.DataFrame, path) -> Path:
    """Validate ``events`` and write it atomically to ``.parquet`` or ``.csv``.

    Returns
    -------
    pathlib.Path
        The path written.
    """
    return write_table(validate_events(events, source="events"), path, "event-table")
