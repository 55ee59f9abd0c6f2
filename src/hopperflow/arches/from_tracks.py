"""Stop snapshots from a laboratory's tracks and the pipeline's events.

A laboratory has tracks (``frame, particle, x, y, diameter`` and maybe ``flow_id``), and the
experiment pipeline turns them into an event table and mass series (``hopperflow analyze TRACKS
--out events.parquet --mass-out mass.parquet``).  The zero-flow events are then the pauses (the
``pause`` segments) and the permanent clog after each flow's last ``flow`` segment; this module
picks, for each, the tracked frame at its start (``lag`` seconds in, to let the grains come to
rest) and writes a snapshot table for :func:`hopperflow.arches.find_arches`.

Times in the event table are seconds from each flow's start; the mass series (``flow_id, frame, t,
mass``) maps them back to frame numbers: the snapshot of a stop starting at time ``s`` is the
first frame of that flow with ``t >= s + lag`` (for a pause, ``lag`` is capped at half its
duration).  A censored flow (cut by the end of the recording) has no clog; a censored pause has an
unknown outcome.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from .._validate import real
from ..errors import SchemaError

__all__ = ["snapshots_from_tracks"]


def snapshots_from_tracks(tracks: pd.DataFrame, events: pd.DataFrame, mass: pd.DataFrame, *,
                          lag: float = 0.05):
    """Snapshot table of every stop, from tracks, events and mass series.

    Parameters
    ----------
    tracks : pandas.DataFrame
        ``frame, particle, x, y, diameter`` (length unit of the data) and optionally ``flow_id``
        (when absent, frame numbers are those of one recording, as in the mass series).
    events : pandas.DataFrame
        The event table (:mod:`hopperflow.events`).
    mass : pandas.DataFrame
        Mass series ``flow_id, frame, t`` (``t`` in s from the flow's start).
    lag : float
        s, >= 0: how long after the start of a stop its snapshot is taken.

    Returns
    -------
    snapshots : pandas.DataFrame
        ``event_id, flow_id, segment, frame, particle, x, y, diameter, outcome, pause_duration``;
        ``segment`` is the pause's segment, or for a clog the number after the flow's last segment.
    missing : pandas.DataFrame
        ``flow_id, segment, outcome, frame`` of the stops for which the tracks have no grain in the
        chosen frame (they are not in ``snapshots``; report them).

    Examples
    --------
    >>> ev = pd.DataFrame({"flow_id": 0, "segment": [0, 1, 2], "kind": ["flow", "pause", "flow"],
    ...                    "start": [0.0, 1.0, 2.0], "duration": [1.0, 1.0, 0.5], "mass": [5.0, 0.0, 2.0]})
    >>> ms = pd.DataFrame({"flow_id": 0, "frame": np.arange(10, 41), "t": np.arange(31) / 10.0})
    >>> tr = pd.DataFrame({"frame": np.repeat(np.arange(10, 41), 2), "particle": np.tile([1, 2], 31),
    ...                    "x": 0.0, "y": 0.0, "diameter": 1.0})
    >>> snaps, missing = snapshots_from_tracks(tr, ev, ms, lag=0.1)
    >>> snaps.groupby("event_id")[["frame", "outcome"]].first().values.tolist()
    [[21, 'pause'], [36, 'clog']]
    """
    from ..events import validate_events

    lag = real("lag", lag, nonnegative=True)
    for c in ("frame", "particle", "x", "y", "diameter"):
        if c not in tracks.columns:
            raise SchemaError(f"tracks: missing column {c!r} (diameters are needed; map size classes to "
                              "diameters first)")
    for c in ("flow_id", "frame", "t"):
        if c not in mass.columns:
            raise SchemaError(f"mass series: missing column {c!r}")
    ev = validate_events(events, source="events")
    per_flow = {int(f): (g["t"].to_numpy(float), g["frame"].to_numpy(np.int64))
                for f, g in mass.sort_values(["flow_id", "t"]).groupby("flow_id")}
    stops = []  # (flow_id, segment, outcome, pause_duration, t)
    for fid, g in ev.groupby("flow_id", sort=True):
        for row in g.itertuples(index=False):
            if row.kind == "pause":
                outcome = None if row.censored else "pause"
                stops.append((int(fid), int(row.segment), outcome, float(row.duration) if not row.censored else np.nan,
                              row.start + min(lag, 0.5 * row.duration)))
        last = g.iloc[-1]
        if last["kind"] == "flow" and not last["censored"]:
            stops.append((int(fid), int(last["segment"]) + 1, "clog", np.nan, last["start"] + last["duration"] + lag))
    has_flow = "flow_id" in tracks.columns
    tr = tracks.set_index(["flow_id", "frame"] if has_flow else ["frame"]).sort_index()
    pieces = []
    missing = []
    eid = 0
    for fid, seg, outcome, pdur, t in stops:
        if fid not in per_flow:
            missing.append((fid, seg, outcome, -1))
            continue
        ts, frs = per_flow[fid]
        k = min(int(np.searchsorted(ts, t - 1e-9)), ts.size - 1)
        frame = int(frs[k])
        key = (fid, frame) if has_flow else frame
        try:
            rows = tr.loc[[key]]
        except KeyError:
            rows = tr.iloc[0:0]
        if len(rows) == 0:
            missing.append((fid, seg, outcome, frame))
            continue
        rows = rows.reset_index()
        pieces.append(pd.DataFrame({
            "event_id": eid, "flow_id": fid, "segment": seg, "frame": frame,
            "particle": rows["particle"].to_numpy(), "x": rows["x"].to_numpy(float), "y": rows["y"].to_numpy(float),
            "diameter": rows["diameter"].to_numpy(float), "outcome": outcome, "pause_duration": pdur,
        }))
        eid += 1
    cols = ["event_id", "flow_id", "segment", "frame", "particle", "x", "y", "diameter", "outcome", "pause_duration"]
    snaps = pd.concat(pieces, ignore_index=True) if pieces else pd.DataFrame({c: [] for c in cols})
    return snaps[cols], pd.DataFrame(missing, columns=["flow_id", "segment", "outcome", "frame"])
