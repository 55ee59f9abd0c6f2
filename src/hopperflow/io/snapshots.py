"""Read, validate and write zero-flow snapshot tables (the input of the arch analysis).

A snapshot table holds, for each zero-flow event (a pause or a clog), the grain positions of one
or more frames, one row per grain and frame::

    event_id        int    which stop
    frame           int    camera frame (the first frame of an event is the frame at its start)
    particle        int    grain id (trackpy's ``particle``)
    x, y            float  grain centre, length unit of the data (image coordinates, y down,
                           unless the analysis is told ``y_up``); NaN allowed (a lost track:
                           the arch analysis reports the frame with status 'nan_position')
    diameter        float  length unit, > 0 (NaN allowed as for x, y)

and, optionally, constant within an event,

    outcome         str    'pause' (the flow restarted by itself) or 'clog' (permanent); empty or
                           missing = unknown
    pause_duration  float  s, >= 0, how long a pause lasted (NaN for clogs or unknown); a column
                           named ``duration`` (the virtual hopper's name) is taken instead when
                           there is no ``pause_duration``

Any further column is kept.  Files: CSV, Parquet, or HDF5 (a pandas/PyTables store, including
trackpy's stores with one node per frame, or a plain HDF5 file with one dataset per column), read
with h5py only: nothing stored in a file is unpickled (docs/formats.md, "What is refused and why").
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import DataFileError, SchemaError
from ._tables import write_table
from .._validate import plain, reject_rows

__all__ = ["SNAPSHOT_COLUMNS", "OUTCOMES", "read_snapshots", "validate_snapshots", "write_snapshots"]

#: Required columns of a snapshot table, in order.
SNAPSHOT_COLUMNS: tuple[str, ...] = ("event_id", "frame", "particle", "x", "y", "diameter")
#: Allowed values of the optional ``outcome`` column.
OUTCOMES: tuple[str, ...] = ("pause", "clog")

_PARQUET = {".parquet", ".pq"}
_CSV = {".csv", ".txt"}
_HDF = {".h5", ".hdf5", ".hdf"}


def _row(df: pd.DataFrame, pos: int) -> str:
    parts = [f"{k}={df[k].iloc[pos]}" for k in ("event_id", "frame", "particle") if k in df.columns]
    return f"row {pos}" + (f" ({', '.join(parts)})" if parts else "")


def validate_snapshots(snapshots: pd.DataFrame, *, source: str = "snapshots") -> pd.DataFrame:
    """Check a snapshot table and return it in canonical form.

    Canonical form: the required columns first (integer ids, float positions), ``outcome`` as a
    categorical of 'pause' / 'clog' (missing = unknown, all missing when the column is absent),
    ``pause_duration`` as float (all NaN when absent), then any other column; rows sorted by
    ``event_id, frame, particle``.

    Parameters
    ----------
    snapshots : pandas.DataFrame
        The table (module docstring for the schema).
    source : str
        Name used in error messages (a file name).

    Returns
    -------
    pandas.DataFrame
        A validated copy.

    Raises
    ------
    SchemaError
        Naming the source, the column and the first offending row.

    Examples
    --------
    >>> df = pd.DataFrame({"event_id": [0, 0], "frame": [5, 5], "particle": [1, 2],
    ...                    "x": [0.0, 1.0], "y": [0.0, 0.0], "diameter": [1.0, 1.0],
    ...                    "outcome": ["clog", "clog"]})
    >>> validate_snapshots(df)["outcome"].tolist()
    ['clog', 'clog']
    """
    if not isinstance(snapshots, pd.DataFrame):
        raise SchemaError(f"{source}: expected a pandas DataFrame, got {type(snapshots).__name__}")
    df = snapshots
    # trackpy often keeps 'frame' as an index level as well: lift a level that is not also a column
    lift = [name for name in df.index.names if name in SNAPSHOT_COLUMNS and name not in df.columns]
    if lift:
        df = df.reset_index(level=lift)
    missing = [c for c in SNAPSHOT_COLUMNS if c not in df.columns]
    if missing:
        raise SchemaError(f"{source}: missing column(s) {', '.join(missing)}; a snapshot table needs "
                          f"{', '.join(SNAPSHOT_COLUMNS)}")
    df = df.reset_index(drop=True)  # a view of the same data, positions as row numbers
    n = len(df)
    cols: dict[str, np.ndarray] = {}
    for col in ("event_id", "frame", "particle"):
        raw = df[col]
        vals = pd.to_numeric(raw, errors="coerce").to_numpy(float)
        reject_rows(~np.isfinite(vals) | (vals != np.round(vals)),
                    lambda pos: f"{source}: {_row(df, pos)}: column {col!r} must be an integer, got {plain(raw.iloc[pos])!r}")
        cols[col] = vals.astype(np.int64)
    for col in ("x", "y", "diameter"):
        raw = df[col]
        vals = pd.to_numeric(raw, errors="coerce").to_numpy(float)
        nan = np.isnan(vals)
        if nan.any():
            reject_rows(nan & raw.notna().to_numpy(),
                        lambda pos: f"{source}: {_row(df, pos)}: column {col!r} must be a number, got {plain(raw.iloc[pos])!r}")
        cols[col] = vals
    reject_rows(cols["diameter"] <= 0, lambda pos: f"{source}: {_row(df, pos)}: column 'diameter' must be > 0, "
                                                   f"got {plain(cols['diameter'][pos])!r}")

    # outcome as codes: 0 pause, 1 clog, -1 unknown
    if "outcome" in df.columns:
        raw = df["outcome"]
        codes, uniques = pd.factorize(raw, use_na_sentinel=True)  # missing -> -1
        table = []
        for k, value in enumerate(uniques):
            text = str(value).strip().lower() if value is not None else ""
            if text in ("", "nan", "none"):
                table.append(-1)
            elif text in OUTCOMES:
                table.append(OUTCOMES.index(text))
            else:
                pos = int(np.flatnonzero(codes == k)[0])
                raise SchemaError(f"{source}: {_row(df, pos)}: column 'outcome' must be 'pause' or 'clog' (or empty "
                                  f"for unknown), got {plain(raw.iloc[pos])!r}")
        outcome = np.array(table + [-1], np.int64)[codes]
    else:
        outcome = np.full(n, -1, np.int64)
    dur_col = "pause_duration" if "pause_duration" in df.columns else ("duration" if "duration" in df.columns else None)
    if dur_col is not None:
        raw = df[dur_col]
        vals = pd.to_numeric(raw, errors="coerce").to_numpy(float)
        reject_rows((np.isnan(vals) & raw.notna().to_numpy()) | (vals < 0) | np.isinf(vals),
                    lambda pos: f"{source}: {_row(df, pos)}: column {dur_col!r} must be a finite number "
                                f">= 0 s or empty, got {plain(raw.iloc[pos])!r}")
        pdur = vals
    else:
        pdur = np.full(n, np.nan)

    key = np.column_stack([cols["event_id"], cols["frame"], cols["particle"]])
    order = None
    if n > 1:
        e0, e1 = key[:-1, 0], key[1:, 0]
        f0, f1 = key[:-1, 1], key[1:, 1]
        ordered = (e1 > e0) | ((e1 == e0) & ((f1 > f0) | ((f1 == f0) & (key[1:, 2] >= key[:-1, 2]))))
        if not ordered.all():  # sort only if needed (a large table usually comes sorted)
            order = np.lexsort(key.T[::-1])
            key = key[order]
    pick = (lambda a: a) if order is None else (lambda a: a[order])
    dup = np.zeros(n, bool)
    if n > 1:
        dup[1:] = (key[1:] == key[:-1]).all(axis=1)
    if dup.any():
        pos = int(np.flatnonzero(dup)[0])
        orig = pos if order is None else int(order[pos])
        raise SchemaError(f"{source}: {_row(df, orig)}: duplicate (event_id, frame, particle); each grain "
                          "appears once per frame")
    outcome = pick(outcome)
    pdur = pick(pdur)
    ev = key[:, 0]
    first = np.ones(n, bool)
    if n > 1:
        first[1:] = ev[1:] != ev[:-1]
    start = np.maximum.accumulate(np.where(first, np.arange(n), 0)) if n else np.zeros(0, np.int64)
    for col, vals in (("outcome", outcome), (dur_col or "pause_duration", pdur)):
        ref = vals[start]
        differ = ~((vals == ref) | (np.isnan(vals) & np.isnan(ref))) if vals.dtype.kind == "f" else vals != ref
        if differ.any():
            pos = int(np.flatnonzero(differ)[0])
            orig = pos if order is None else int(order[pos])
            orig_first = int(start[pos]) if order is None else int(order[start[pos]])
            raise SchemaError(f"{source}: {_row(df, orig)}: column {col!r} must be the same for every row of an "
                              f"event (got {plain(df[col].iloc[orig])!r}, the event's first row has "
                              f"{plain(df[col].iloc[orig_first])!r})")
    out = {c: pick(cols[c]) for c in SNAPSHOT_COLUMNS}
    out["outcome"] = pd.Categorical.from_codes(outcome, categories=list(OUTCOMES))
    out["pause_duration"] = pdur
    result = pd.DataFrame(out)
    extra = [c for c in df.columns if c not in out and c != dur_col]
    if extra:
        rest = df[extra] if order is None else df[extra].take(order)
        result = pd.concat([result, rest.reset_index(drop=True)], axis=1)
    return result


def _read_h5(path: Path, key: str | None) -> pd.DataFrame:
    """The snapshot table of an HDF5 file, read with h5py only (nothing in the file is unpickled;
    a pickled column or attribute is refused, naming file, node and column)."""
    from ._hdf5 import read_hdf_table

    return read_hdf_table(path, key, what="snapshot table")


def read_snapshots(path, *, key: str | None = None) -> pd.DataFrame:
    """Read a snapshot table from CSV, Parquet or HDF5 and validate it.

    Parameters
    ----------
    path : str or os.PathLike
        The file; its suffix picks the format (``.csv``, ``.parquet``/``.pq``, ``.h5``/``.hdf5``).
    key : str, optional
        HDF5 only: the node (pandas store) or group (plain HDF5) holding the table.

    Returns
    -------
    pandas.DataFrame
        The validated table (:func:`validate_snapshots`).

    Raises
    ------
    DataFileError
        The file is missing, of an unknown kind, or unreadable (named).
    SchemaError
        A column is missing or a row is invalid (file, column and row named).
    """
    path = Path(path)
    if not path.is_file():
        raise DataFileError(f"{path}: no such file")
    suffix = path.suffix.lower()
    try:
        if suffix in _PARQUET:
            df = pd.read_parquet(path)
        elif suffix in _CSV:
            df = pd.read_csv(path)
        elif suffix in _HDF:
            df = _read_h5(path, key)
        else:
            raise DataFileError(f"{path}: unknown snapshot format {path.suffix!r} (use .csv, .parquet or .h5)")
    except (DataFileError, SchemaError):
        raise
    except pd.errors.EmptyDataError:
        raise DataFileError(f"{path}: empty file, not a snapshot table") from None
    except Exception as exc:  # the readers raise many types for a file that is not a table
        raise DataFileError(f"{path}: not a readable snapshot table ({type(exc).__name__}: {exc})".splitlines()[0]) from None
    out = validate_snapshots(df, source=str(path))
    if not len(out):
        raise DataFileError(f"{path}: the snapshot table has no rows (only a header)")
    return out


def write_snapshots(snapshots: pd.DataFrame, path) -> Path:
    """Validate a snapshot table and write it atomically (``.parquet`` or ``.csv``).

    Returns
    -------
    pathlib.Path
        The path written.
    """
    return write_table(validate_snapshots(snapshots, source="snapshots"), path, "snapshot")
