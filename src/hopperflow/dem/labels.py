"""Pause and clog labels of the virtual hopper's stops, by the laboratory's segmentation.

The engine takes a snapshot at every gap between grain exits (``protocol.min_stop``) and labels
it by its own exit-gap rule; what a laboratory calls a pause or a clog is instead decided by the
segmentation of the mass series (:class:`hopperflow.Segmentation`).  :func:`label_stops`
re-labels the snapshots by the segmented events of the run's M(t), so the arch statistics mean
the same stops as every other statistic of hopperflow.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from ..errors import SchemaError
from ..segmentation import Segmentation

__all__ = ["label_stops", "mass_from_truth", "engine_events"]

#: A snapshot taken this many frames before the segmented stop's start still belongs to it: the
#: five-frame slope sees the last exit up to two frames late, and the engine's snapshot lag is
#: measured from the last exit.
_EARLY_FRAMES = 6


def mass_from_truth(truth: pd.DataFrame, n_frames: pd.Series) -> pd.DataFrame:
    """M(t) per flow (``flow_id, frame, t-less``) from the engine's exits (``flow_id, frame, mass``).

    Parameters
    ----------
    truth : pandas.DataFrame
        One row per grain exit: ``flow_id``, ``frame``, ``mass`` (m_L).
    n_frames : pandas.Series
        Frames per flow, indexed by ``flow_id``.

    Returns
    -------
    pandas.DataFrame
        ``flow_id, frame, mass``: the ejected mass after each frame, m_L.

    Examples
    --------
    >>> tr = pd.DataFrame({"flow_id": [0, 0], "frame": [1, 3], "mass": [1.0, 0.5]})
    >>> mass_from_truth(tr, pd.Series({0: 5}))["mass"].tolist()
    [0.0, 1.0, 1.0, 1.5, 1.5]
    """
    parts = []
    for fid, n in n_frames.items():
        sub = truth[truth["flow_id"] == fid]
        m = np.zeros(int(n))
        np.add.at(m, np.clip(sub["frame"].to_numpy(np.int64), 0, int(n) - 1), sub["mass"].to_numpy(float))
        parts.append(pd.DataFrame({"flow_id": int(fid), "frame": np.arange(int(n)), "mass": np.cumsum(m)}))
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame({"flow_id": [], "frame": [], "mass": []})


def engine_events(mass: pd.DataFrame, segmentation: Segmentation | None = None) -> pd.DataFrame:
    """The event table of the engine's M(t), segmented as a laboratory's.

    Each record is cut at the flow's start by the pipeline's start rule (the first motion,
    :func:`hopperflow.pipeline.analyze.trim_to_starts`): the record begins at the onset of the
    starting pulse, and the wait for the first grain is not a pause.  The engine ends a record when
    its own clog rule fires (no exit for ``protocol.complete_after``); the five-frame slope then
    lacks the last two frames of the quiet time.  The grains are at rest, so each record is extended
    by its last mass for ``end_quiet`` before it is segmented.

    Parameters
    ----------
    mass : pandas.DataFrame
        ``flow_id, frame, mass`` (m_L).
    segmentation : Segmentation, optional
        The event definition (default ``Segmentation()``).

    Returns
    -------
    pandas.DataFrame
        The event table (its ``attrs`` record the segmentation), times from each flow's start, with
        ``start_frame``: the frame of the record at which the flow starts.  Flows without motion
        have no rows.

    Examples
    --------
    >>> w = np.r_[np.zeros(20), np.full(130, 60.0), np.zeros(30)]
    >>> m = pd.DataFrame({"flow_id": 0, "frame": np.arange(180), "mass": np.r_[0.0, np.cumsum(w)[:-1] / 130]})
    >>> ev = engine_events(m)
    >>> ev["kind"].tolist(), bool(ev["censored"].any()), int(ev["start_frame"].iloc[0])
    (['flow'], False, 20)
    """
    from ..events import segment, with_event_definition
    from ..pipeline.analyze import trim_to_starts
    from ..runreport import PipelineReport

    seg = Segmentation() if segmentation is None else segmentation
    m = mass[["flow_id", "frame", "mass"]].sort_values(["flow_id", "frame"], kind="stable")
    if "t" not in m.columns:
        m = m.assign(t=m["frame"] / seg.fps)
    m = trim_to_starts(m, seg.fps, w_zero=seg.w_zero, report=PipelineReport(source="mass series"))
    starts = m.groupby("flow_id", sort=True)["frame"].first()
    last = m.groupby("flow_id", sort=True).last()
    pad_n = seg.frames_end_quiet
    pad = pd.DataFrame({"flow_id": np.repeat(last.index.to_numpy(), pad_n),
                        "frame": (last["frame"].to_numpy()[:, None] + np.arange(1, pad_n + 1)[None, :]).ravel(),
                        "mass": np.repeat(last["mass"].to_numpy(float), pad_n)})
    m = pd.concat([m[["flow_id", "frame", "mass"]], pad], ignore_index=True).sort_values(["flow_id", "frame"],
                                                                                       kind="stable")
    ev = segment(m, seg, source="mass series")
    ev["start_frame"] = ev["flow_id"].map(starts).to_numpy(np.int64)
    return with_event_definition(ev, seg)


def label_stops(snapshots: pd.DataFrame, mass: pd.DataFrame, segmentation: Segmentation | None = None) -> pd.DataFrame:
    """Label stop snapshots 'pause' or 'clog' by the segmentation of the mass series.

    Parameters
    ----------
    snapshots : pandas.DataFrame
        The engine's stop snapshots (``event_id, flow_id, frame, ...``; one or more rows per event).
    mass : pandas.DataFrame
        ``flow_id, frame, mass`` (m_L) of the same flows, frames from each flow's start.
    segmentation : Segmentation, optional
        The event definition (default ``Segmentation()`` at 130 fps).

    Returns
    -------
    pandas.DataFrame
        The snapshots of the stops the segmentation sees, with ``outcome`` ('pause' or 'clog')
        and ``duration`` (the segmented pause's, s; NaN for clogs) replaced, the engine's own
        label kept as ``engine_outcome``; a stop inside a segmented flow (a gap shorter than
        ``min_pause``, or a restart passing less than ``min_flow_mass``, merged into the
        surrounding event) is dropped, and one zero-flow interval keeps only its first snapshot.
        ``attrs`` record the segmentation.  Each flow's record is taken to end at rest (the
        engine stops recording at its clog) and is extended by its last mass for ``end_quiet``.

    Raises
    ------
    SchemaError
        If a column is missing.
    """
    from ..events import with_event_definition

    seg = Segmentation() if segmentation is None else segmentation
    for col in ("event_id", "flow_id", "frame"):
        if col not in snapshots.columns:
            raise SchemaError(f"snapshots: missing column {col!r}")
    for col in ("flow_id", "frame", "mass"):
        if col not in mass.columns:
            raise SchemaError(f"mass series: missing column {col!r}")
    ev = engine_events(mass, seg)
    fps = seg.fps
    intervals: dict[int, list] = {}
    for fid, g in ev.groupby("flow_id", sort=False):
        lst = []
        f0 = float(g["start_frame"].iloc[0])  # event times count from the flow's start
        for row in g.itertuples(index=False):
            if row.kind == "pause":
                lst.append((f0 + row.start * fps, f0 + (row.start + row.duration) * fps, "pause", row.duration,
                            row.segment))
        last = g.iloc[-1]
        if not bool(last["censored"]):
            end = f0 + (last["start"] + last["duration"]) * fps
            lst.append((end, np.inf, "clog", np.nan, int(last["segment"]) + 1))
        intervals[int(fid)] = lst
    first = snapshots.groupby("event_id", sort=True).first()
    keep, outcome, duration = [], [], []
    seen = set()
    for eid, row in first.iterrows():
        f = float(row["frame"])
        for lo, hi, kind, dur, segno in intervals.get(int(row["flow_id"]), []):
            if lo - _EARLY_FRAMES <= f < hi:
                if (int(row["flow_id"]), segno) in seen:
                    break
                seen.add((int(row["flow_id"]), segno))
                keep.append(eid)
                outcome.append(kind)
                duration.append(dur)
                break
    lab = pd.DataFrame({"event_id": keep, "outcome": outcome, "duration": duration})
    out = snapshots[snapshots["event_id"].isin(keep)].copy()
    if "outcome" in out.columns:
        out = out.rename(columns={"outcome": "engine_outcome"})
    out = out.drop(columns=[c for c in ("duration",) if c in out.columns]).merge(lab, on="event_id", how="left")
    return with_event_definition(out.reset_index(drop=True), seg)
