"""The event table: hopperflow's common currency between simulation and experiment.

One row per segment of a flow, in order::

    flow_id   int      which flow (a flow runs from a start pulse to its permanent clog)
    segment   int      0, 1, 2, ... within the flow; even segments flow, odd segments pause
    kind      str      'flow' or 'pause'
    start     float    s, time of the segment's start since the flow's start
    duration  float    s, >= 0
    mass      float    m_L, mass ejected during the segment (large-grain masses)

and, optionally,

    censored  bool     the segment was cut off (end of a recording, a simulation's time limit)
                       before it ended by itself; a missing column means no segment is censored.

A flow alternates ``flow, pause, flow, ..., flow``; the permanent clog follows the last flow
segment and has no row (it lasts indefinitely).  Only the last segment of a flow can be censored,
and a censored flow may end on a pause.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from .errors import SchemaError

__all__ = ["EVENT_COLUMNS", "KINDS", "validate_events", "empty_events"]

#: The required columns of an event table, in order.
EVENT_COLUMNS: tuple[str, ...] = ("flow_id", "segment", "kind", "start", "duration", "mass")
#: The allowed values of ``kind``.
KINDS: tuple[str, ...] = ("flow", "pause")


def empty_events(*, censored: bool = False) -> pd.DataFrame:
    """An event table with no rows and the right dtypes.

    Parameters
    ----------
    censored : bool
        Include the optional ``censored`` column.

    Examples
    --------
    >>> list(empty_events().columns)
    ['flow_id', 'segment', 'kind', 'start', 'duration', 'mass']
    """
    df = pd.DataFrame(
        {
            "flow_id": np.zeros(0, np.int64),
            "segment": np.zeros(0, np.int64),
            "kind": pd.Series([], dtype=object),
            "start": np.zeros(0),
            "duration": np.zeros(0),
            "mass": np.zeros(0),
        }
    )
    if censored:
        df["censored"] = np.zeros(0, bool)
    return df


def _row_label(df: pd.DataFrame, pos: int) -> str:
    row = df.iloc[pos]
    ident = []
    for key in ("flow_id", "segment"):
        if key in df.columns:
            ident.append(f"{key}={row[key]}")
    return f"row {pos}" + (f" ({', '.join(ident)})" if ident else "")


def validate_events(events: pd.DataFrame, *, source: str = "events") -> pd.DataFrame:
    """Check an event table and return it in canonical form.

    The canonical form has the required columns first with integer ids, float times and masses,
    ``kind`` as strings, and a boolean ``censored`` column (all False if the input had none);
    rows are sorted by ``flow_id, segment``.

    Parameters
    ----------
    events : pandas.DataFrame
        The table to check (see the module docstring for the schema).
    source : str
        How to call the table in error messages (a file name, say).

    Returns
    -------
    pandas.DataFrame
        A validated copy.

    Raises
    ------
    SchemaError
        Naming the missing column, or the first offending row and what is wrong with it.

    Examples
    --------
    >>> import pandas as pd
    >>> ev = pd.DataFrame({"flow_id": [0, 0, 0], "segment": [0, 1, 2],
    ...                    "kind": ["flow", "pause", "flow"], "start": [0.0, 0.5, 1.5],
    ...                    "duration": [0.5, 1.0, 0.2], "mass": [40.0, 0.0, 15.0]})
    >>> validate_events(ev)["censored"].any()
    False
    """
    if not isinstance(events, pd.DataFrame):
        raise SchemaError(f"{source}: expected a pandas DataFrame, got {type(events).__name__}")
    missing = [c for c in EVENT_COLUMNS if c not in events.columns]
    if missing:
        raise SchemaError(
            f"{source}: missing column(s) {', '.join(missing)}; an event table needs "
            f"{', '.join(EVENT_COLUMNS)}"
        )
    df = events.reset_index(drop=True).copy()
    for col in ("flow_id", "segment"):
        vals = pd.to_numeric(df[col], errors="coerce")
        bad = ~np.isfinite(vals.to_numpy(float)) | (vals.to_numpy(float) != np.round(vals.to_numpy(float)))
        if bad.any():
            pos = int(np.flatnonzero(bad)[0])
            raise SchemaError(f"{source}: {_row_label(df, pos)}: column {col!r} must be an integer, got {df[col].iloc[pos]!r}")
        df[col] = vals.astype(np.int64)
    if (df["segment"] < 0).any():
        pos = int(np.flatnonzero(df["segment"].to_numpy() < 0)[0])
        raise SchemaError(f"{source}: {_row_label(df, pos)}: column 'segment' must be >= 0")
    kind = df["kind"].astype(str)
    bad = ~kind.isin(KINDS).to_numpy()
    if bad.any():
        pos = int(np.flatnonzero(bad)[0])
        raise SchemaError(
            f"{source}: {_row_label(df, pos)}: unknown kind {df['kind'].iloc[pos]!r} (expected 'flow' or 'pause')"
        )
    df["kind"] = kind.to_numpy(dtype=object)
    for col in ("start", "duration", "mass"):
        vals = pd.to_numeric(df[col], errors="coerce").to_numpy(float)
        bad = ~np.isfinite(vals)
        if bad.any():
            pos = int(np.flatnonzero(bad)[0])
            raise SchemaError(f"{source}: {_row_label(df, pos)}: column {col!r} is NaN or not a finite number")
        df[col] = vals
    if (df["duration"] < 0).any():
        pos = int(np.flatnonzero(df["duration"].to_numpy() < 0)[0])
        raise SchemaError(
            f"{source}: {_row_label(df, pos)}: column 'duration' is negative ({df['duration'].iloc[pos]!r})"
        )
    if "censored" in df.columns:
        cens = df["censored"]
        if cens.dtype != bool:
            if cens.isna().any() or not cens.isin([0, 1, True, False]).all():
                pos = int(np.flatnonzero(~cens.isin([0, 1, True, False]).to_numpy() | cens.isna().to_numpy())[0])
                raise SchemaError(f"{source}: {_row_label(df, pos)}: column 'censored' must be boolean")
            cens = cens.astype(bool)
        df["censored"] = cens.to_numpy(bool)
    else:
        df["censored"] = np.zeros(len(df), bool)

    df = df.sort_values(["flow_id", "segment"], kind="stable").reset_index(drop=True)
    fid = df["flow_id"].to_numpy()
    seg = df["segment"].to_numpy()
    first = np.ones(len(df), bool)
    first[1:] = fid[1:] != fid[:-1]
    last = np.ones(len(df), bool)
    last[:-1] = fid[1:] != fid[:-1]
    # segments are numbered 0, 1, 2, ... within each flow
    expected = np.arange(len(df)) - np.maximum.accumulate(np.where(first, np.arange(len(df)), 0))
    bad = seg != expected
    if bad.any():
        pos = int(np.flatnonzero(bad)[0])
        raise SchemaError(
            f"{source}: {_row_label(df, pos)}: segments of a flow must be numbered 0, 1, 2, ... "
            f"without gaps or duplicates (expected segment {expected[pos]})"
        )
    want = np.where(seg % 2 == 0, "flow", "pause")
    bad = df["kind"].to_numpy() != want
    if bad.any():
        pos = int(np.flatnonzero(bad)[0])
        raise SchemaError(
            f"{source}: {_row_label(df, pos)}: kind must alternate flow, pause, flow, ... "
            f"(segment {seg[pos]} should be {want[pos]!r})"
        )
    cens = df["censored"].to_numpy()
    bad = cens & ~last
    if bad.any():
        pos = int(np.flatnonzero(bad)[0])
        raise SchemaError(f"{source}: {_row_label(df, pos)}: only the last segment of a flow can be censored")
    bad = last & ~cens & (df["kind"].to_numpy() == "pause")
    if bad.any():
        pos = int(np.flatnonzero(bad)[0])
        raise SchemaError(
            f"{source}: {_row_label(df, pos)}: a flow that is not censored must end with a 'flow' segment "
            "(its permanent clog follows it)"
        )
    cols = list(EVENT_COLUMNS) + ["censored"] + [c for c in df.columns if c not in EVENT_COLUMNS and c != "censored"]
    return df[cols]
