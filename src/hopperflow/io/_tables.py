"""Plain tables in Parquet or CSV: one reader and one writer for every format built on them (private)."""
from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from ..errors import DataFileError
from ..segmentation import METADATA_KEY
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
        if suffix == ".csv":
            return pd.read_csv(path)
        import pyarrow.parquet as pq

        table = pq.read_table(path)
        df = table.to_pandas()
    except Exception as exc:  # the readers raise many types for a file that is not a table
        raise DataFileError(f"{path}: not a readable {what} ({type(exc).__name__}: {exc})".splitlines()[0]) from None
    meta = table.schema.metadata or {}
    raw = meta.get(METADATA_KEY.encode())
    if raw is not None:
        try:
            df.attrs[METADATA_KEY] = json.loads(raw)
        except ValueError:
            raise DataFileError(f"{path}: its {METADATA_KEY} metadata is not JSON") from None
    return df


def write_table(df: pd.DataFrame, path, what: str) -> Path:
    """Write ``df`` atomically to ``path`` (.parquet or .csv); returns the path."""
    path = Path(path)
    suffix = _suffix(path, what)
    with atomic_path(path) as tmp:
        if suffix == ".csv":
            df.to_csv(tmp, index=False)
        else:
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = pa.Table.from_pandas(df, preserve_index=False)
            if METADATA_KEY in df.attrs:
                # explicit key-value metadata, readable by any Parquet tool (not only pandas' attrs)
                meta = dict(table.schema.metadata or {})
                meta[METADATA_KEY.encode()] = json.dumps(df.attrs[METADATA_KEY]).encode()
                table = table.replace_schema_metadata(meta)
            pq.write_table(table, tmp)
    return path
