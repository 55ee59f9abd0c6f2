"""Plain tables in Parquet or CSV: one reader and one writer for every format built on them (private)."""
from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..errors import DataFileError
from ._atomic import atomic_path

PARQUET = {".parquet", ".pq"}


def _suffix(path: Path, what: str) -> str:
    suffix = path.suffix.lower()
    if suffix not in PARQUET | {".csv"}:
        raise DataFileError(f"{path}: unknown {what} format {path.suffix!r} (use .parquet or .csv)")
    return suffix


def read_table(path, what: str) -> pd.DataFrame:
    """Read ``path`` (.parquet or .csv) as a DataFrame; ``what`` names the table in errors."""
    path = Path(path)
    if not path.is_file():
        raise DataFileError(f"{path}: no such file")
    suffix = _suffix(path, what)
    try:
        return pd.read_csv(path) if suffix == ".csv" else pd.read_parquet(path)
    except Exception as exc:  # the readers raise many types for a file that is not a table
        raise DataFileError(f"{path}: not a readable {what} ({type(exc).__name__}: {exc})".splitlines()[0]) from None


def write_table(df: pd.DataFrame, path, what: str) -> Path:
    """Write ``df`` atomically to ``path`` (.parquet or .csv); returns the path."""
    path = Path(path)
    suffix = _suffix(path, what)
    with atomic_path(path) as tmp:
        if suffix == ".csv":
            df.to_csv(tmp, index=False)
        else:
            df.to_parquet(tmp, index=False)
    return path
