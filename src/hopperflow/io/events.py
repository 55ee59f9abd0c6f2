"""Read and write event tables (Parquet or CSV), validated on the way in and out."""
from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..errors import DataFileError
from ..events import validate_events
from ._atomic import atomic_path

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
    path = Path(path)
    if not path.is_file():
        raise DataFileError(f"{path}: no such file")
    try:
        if path.suffix.lower() in {".parquet", ".pq"}:
            df = pd.read_parquet(path)
        elif path.suffix.lower() == ".csv":
            df = pd.read_csv(path)
        else:
            raise DataFileError(f"{path}: unknown event-table format {path.suffix!r} (use .parquet or .csv)")
    except DataFileError:
        raise
    except Exception as exc:  # pyarrow/pandas raise many types for a file that is not a table
        raise DataFileError(f"{path}: not a readable event table ({type(exc).__name__}: {exc})".splitlines()[0]) from None
    return validate_events(df, source=str(path))


def write_events(events: pd.DataFrame, path) -> Path:
    """Validate ``events`` and write it atomically to ``.parquet`` or ``.csv``.

    Returns
    -------
    pathlib.Path
        The path written.
    """
    path = Path(path)
    df = validate_events(events, source="events")
    suffix = path.suffix.lower()
    if suffix not in {".parquet", ".pq", ".csv"}:
        raise DataFileError(f"{path}: unknown event-table format {path.suffix!r} (use .parquet or .csv)")
    with atomic_path(path) as tmp:
        if suffix == ".csv":
            df.to_csv(tmp, index=False)
        else:
            df.to_parquet(tmp, index=False)
    return path
