"""Mass series tables: ``flow_id, frame, t, mass`` (Parquet or CSV; read also from HDF5), validated in and out.

::

    flow_id  int    the flow
    frame    int    frame number of the recording; consecutive within a flow
    t        float  s since the flow's start (t = 0 at its first row)
    mass     float  m_L, ejected mass since the start (M = 0 at the first row; may decrease)
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import DataFileError, SchemaError
from ._tables import read_table, write_table
from .._validate import plain, reject_rows

__all__ = ["MASS_COLUMNS", "validate_mass", "read_mass", "write_mass"]

#: Columns of a mass series table, in order.
MASS_COLUMNS: tuple[str, ...] = ("flow_id", "frame", "t", "mass")


def validate_mass(mass: pd.DataFrame, *, source: str = "mass") -> pd.DataFrame:
    """Check a mass series table; returns it sorted by ``flow_id, frame`` with canonical dtypes.

    Raises
    ------
    SchemaError
        Naming the missing column, or the first row with a NaN, a non-integer id or frame, or a
        frame that does not follow the previous one of its flow.

    Examples
    --------
    >>> ms = pd.DataFrame({"flow_id": [0, 0], "frame": [5, 6], "t": [0.0, 1 / 130], "mass": [0.0, 0.4]})
    >>> validate_mass(ms)["frame"].tolist()
    [5, 6]
    """
    if not isinstance(mass, pd.DataFrame):
        raise SchemaError(f"{source}: expected a pandas DataFrame, got {type(mass).__name__}")
    missing = [c for c in MASS_COLUMNS if c not in mass.columns]
    if missing:
        raise SchemaError(f"{source}: missing column(s) {', '.join(missing)}; a mass series needs "
                          f"{', '.join(MASS_COLUMNS)}")
    df = mass[list(MASS_COLUMNS)].reset_index(drop=True)
    out = {}
    for col in MASS_COLUMNS:
        v = pd.to_numeric(df[col], errors="coerce").to_numpy(float)
        bad = ~np.isfinite(v)
        if col in ("flow_id", "frame"):
            bad |= v != np.round(v)
        what = "an integer" if col in ("flow_id", "frame") else "a finite number"
        reject_rows(bad, lambda pos: f"{source}: row {pos}: column {col!r} must be {what}, "
                                     f"got {plain(df[col].iloc[pos])!r}")
        out[col] = v.astype(np.int64) if col in ("flow_id", "frame") else v
    df = pd.DataFrame(out)
    df = df.sort_values(["flow_id", "frame"], kind="stable")
    rows = df.index.to_numpy()  # row numbers in the input, for messages
    df = df.reset_index(drop=True)
    fid, fr = df["flow_id"].to_numpy(), df["frame"].to_numpy()
    same = np.r_[False, fid[1:] == fid[:-1]][: len(fid)]
    step = np.r_[0, np.diff(fr)][: len(fr)]
    bad = same & (step != 1)
    if bad.any():
        pos = int(np.flatnonzero(bad)[0])
        if step[pos] == 0:
            raise SchemaError(f"{source}: row {rows[pos]} (flow_id={fid[pos]}): columns (flow_id, frame): duplicate "
                              f"row, frame {fr[pos]} of flow {fid[pos]} appears twice (first in row {rows[pos - 1]})")
        raise SchemaError(f"{source}: row {rows[pos]} (flow_id={fid[pos]}): column 'frame': frames of a flow must be "
                          f"consecutive ({fr[pos - 1]} is followed by {fr[pos]})")
    return df


def read_mass(path, *, key: str | None = None) -> pd.DataFrame:
    """Read a mass series table from ``.parquet``, ``.csv`` or ``.h5``/``.hdf5`` and validate it.

    HDF5 (a pandas store, a compound dataset or one dataset per column; ``key`` names the node) is
    read with h5py only: nothing stored in the file is unpickled, and a pickled column or
    attribute is refused, naming file, node and column.
    """
    from ._hdf5 import HDF5_SUFFIXES, read_hdf_table

    path = Path(path)
    if path.suffix.lower() in HDF5_SUFFIXES:
        df = read_hdf_table(path, key, what="mass series")
    else:
        if path.suffix.lower() == ".csv" and path.is_file():
            _check_csv_complete(path)
        df = read_table(path, "mass series")
    out = validate_mass(df, source=str(path))
    if not len(out):
        raise DataFileError(f"{path}: the mass series has no rows (only a header)")
    return out


def _check_csv_complete(path: Path) -> None:
    """A CSV file whose last line lacks fields was cut short (the tracks reader's rule)."""
    size = path.stat().st_size
    if size == 0:
        raise DataFileError(f"{path}: empty file, not a mass series")
    with open(path, "rb") as fh:
        header = fh.readline()
        fh.seek(max(0, size - 65536))
        tail = fh.read()
    if tail.endswith(b"\n"):
        return
    last = tail.rsplit(b"\n", 1)[-1]
    if last.count(b",") < header.count(b","):
        with open(path, "rb") as fh:
            n = sum(1 for _ in fh) - 2  # data rows before the incomplete one
        raise DataFileError(f"{path}: row {max(n, 0)}: the file is cut short (its last line is incomplete; "
                            "truncated copy?)")


def write_mass(mass: pd.DataFrame, path) -> Path:
    """Validate ``mass`` and write it atomically to ``.parquet`` or ``.csv``; returns the path."""
    return write_table(validate_mass(mass), path, "mass-series")
