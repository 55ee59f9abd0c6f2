"""From tracks to events: mass series per flow, start of each flow, segmentation.

The segmentation is :func:`hopperflow.events.segment`, the same code the simulator's output goes
through, so experiment and simulation are treated identically.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .. import events as _events
from ..errors import ParameterError
from ..io.tracks import check_outlet_in_view, iter_tracks, read_tracks, validate_tracks
from .mass import (MassAccumulator, _TrackOrderError, _assemble, _empty_mass, _py, _skip_or_raise, check_orientation,
                   ejected_mass)
from .meta import TrackMetadata
from .report import PipelineReport

__all__ = ["first_motion", "trim_to_starts", "split_recordings", "mass_to_events", "analyze_mass", "analyze_tracks",
           "Analysis"]

logger = logging.getLogger(__name__)

#: Default tolerance of the start detection, m_L: the flow starts at the last frame whose mass is
#: within this of the quiet level before the first frame with W >= w_zero.
DEFAULT_START_TOL = 0.05


@dataclass
class Analysis:
    """Result of :func:`analyze_tracks`.

    Attributes
    ----------
    events : pandas.DataFrame
        Event table (``flow_id, segment, kind, start, duration, mass, censored`` and
        ``outlet_width``, D in units of d_L).
    mass : pandas.DataFrame or None
        Mass series ``flow_id, frame, t, mass`` from each flow's start (None if not kept).
    report : PipelineReport
        What was analysed, skipped and repaired.
    meta : TrackMetadata
    settings : dict
        The event definition as applied (``event_definition``, ``auto`` values resolved) and the
        start tolerance.
    scale : FlowScale or None
        The data's own flow-rate scale (:func:`hopperflow.pipeline.scale.flow_scale`).
    """

    events: pd.DataFrame
    mass: pd.DataFrame | None
    report: PipelineReport
    meta: TrackMetadata
    settings: dict = field(default_factory=dict)
    scale: object = None


def _fit_thresholds(mass, definition, auto, report, source):
    """Measure the series' flow-rate scale; resolve the ``auto`` fields from it and warn about the
    thresholds that do not fit it.  Returns the definition as applied and the scale."""
    from .scale import auto_thresholds, flow_scale, threshold_warnings

    scale = flow_scale(mass, definition.fps, quiet_mass=definition.quiet_mass)
    if auto:
        values = auto_thresholds(scale, auto)
        definition = definition.replace(**values)
        report.note(f"{source}: thresholds from the data's {scale.describe()}: "
                    + ", ".join(f"{k} = {v:g}" for k, v in values.items()))
    for line in threshold_warnings(scale, definition, mass):
        report.note(f"{source}: {line}", warn=True)
    return definition, scale


def first_motion(mass, fps: float, *, w_zero: float = _events.DEFAULT_W_ZERO, tol: float = DEFAULT_START_TOL,
                 search_from: int = 0) -> int | None:
    """Index of the frame where a flow starts: the first motion after a quiet period.

    The first frame k with flow rate W_k >= ``w_zero`` (five-frame parabola slope) is found; the
    start is then the last frame before the mass rises more than ``tol`` above its value at
    frame k - 2 (the beginning of that window).

    Parameters
    ----------
    mass : array_like
        Mass series M, m_L, one value per frame.
    fps : float
        Frame rate, 1/s.
    w_zero : float
        Zero-flow threshold, m_L/s (the segmentation's).
    tol : float
        Mass tolerance, m_L.
    search_from : int
        Ignore frames before this index.

    Returns
    -------
    int or None
        The start index, or None if the series never flows.

    Examples
    --------
    >>> m = np.r_[np.zeros(50), 0.5 * np.arange(1, 40)]
    >>> first_motion(m, 130.0)
    49
    """
    m = np.asarray(mass, float)
    w = _events.flow_rate(m[search_from:], fps)
    hit = np.flatnonzero(w >= w_zero)
    if hit.size == 0:
        return None
    k1 = search_from + int(hit[0])
    j0 = max(search_from, k1 - 2)
    ref = m[j0]
    j = j0
    while j + 1 < m.size and m[j + 1] <= ref + tol:
        j += 1
    return j


def trim_to_starts(mass: pd.DataFrame, fps: float, *, starts: dict | None = None, w_zero: float = _events.DEFAULT_W_ZERO,
                   tol: float = DEFAULT_START_TOL, report: PipelineReport | None = None, source: str = "tracks") -> pd.DataFrame:
    """Cut each flow's mass series at its start and reset t and M to 0 there.

    Parameters
    ----------
    mass : pandas.DataFrame
        ``flow_id, frame, t, mass`` with consecutive frames per flow.
    fps : float
        Frame rate, 1/s.
    starts : dict, optional
        ``flow_id -> start frame`` (frame numbers of the file); flows not in it, or all flows if
        None, start at their first motion (:func:`first_motion`).
    w_zero, tol : float
        Start detection settings (m_L/s, m_L).
    report : PipelineReport, optional
        A flow without motion (or whose given start lies outside its frames) is skipped and
        recorded here.

    Returns
    -------
    pandas.DataFrame
        The trimmed series.
    """
    report = PipelineReport(source=source) if report is None else report
    if len(mass) == 0:
        return mass
    fid = mass["flow_id"].to_numpy()
    frames = mass["frame"].to_numpy()
    m = mass["mass"].to_numpy()
    brk = np.flatnonzero(fid[1:] != fid[:-1]) + 1
    s_all = np.r_[0, brk]
    e_all = np.r_[brk, len(fid)]
    pieces = []
    for s, e in zip(s_all, e_all):
        flow = _py(fid[s])
        if starts is not None and flow in starts:
            given = np.atleast_1d(starts[flow])
            if given.size != 1:
                raise ParameterError(f"parameter 'starts': flow {flow} has {given.size} start frames; cut "
                                     "recordings with several flows with split=True (--split)")
            k = int(given[0]) - int(frames[s])
            if not 0 <= k < e - s:
                if flow in report.flows_analysed:
                    report.flows_analysed.remove(flow)
                report.skip(flow, f"{source}: start frame {starts[flow]} of flow {flow} lies outside its frames "
                            f"{frames[s]}..{frames[e - 1]}")
                continue
        else:
            k = first_motion(m[s:e], fps, w_zero=w_zero, tol=tol)
            if k is None:
                if flow in report.flows_analysed:
                    report.flows_analysed.remove(flow)
                report.skip(flow, f"{source}: flow {flow}: no motion found (W never reaches w_zero={w_zero:g} m_L/s); "
                            "give its start frame or check the outlet position")
                continue
        fr = frames[s + k:e]
        pieces.append((flow, fr, m[s + k:e] - m[s + k]))
    return _assemble(pieces, fps)


def _zero_runs(zero: np.ndarray, min_len: int):
    """(start, end) of runs of True at least ``min_len`` long (end exclusive)."""
    d = np.diff(np.r_[0, zero.astype(np.int8), 0])
    a = np.flatnonzero(d == 1)
    b = np.flatnonzero(d == -1)
    keep = (b - a) >= min_len
    return a[keep], b[keep]


def _propose_starts(m: np.ndarray, fps: float, w_zero: float, l_end: int, tol: float) -> list[int]:
    """Starts of the flows of one recording: the first motion, then the first motion after every
    zero-flow run that lasts ``l_end`` frames (the flow is over there)."""
    k = first_motion(m, fps, w_zero=w_zero, tol=tol)
    if k is None:
        return []
    w = _events.flow_rate(m, fps)
    zero = ~(w >= w_zero)  # NaN (the last two frames) counts as no flow
    a, b = _zero_runs(zero, l_end)
    ks = [k]
    for ar in a:
        if ar <= ks[-1] + 2:
            continue
        nxt = first_motion(m, fps, w_zero=w_zero, tol=tol, search_from=int(ar) + l_end - 1)
        if nxt is None:
            break
        if nxt > ks[-1]:
            ks.append(nxt)
    return ks


def split_recordings(mass: pd.DataFrame, fps: float | None = None, *, starts: dict | None = None,
                     segmentation=None, w_zero: float | None = None, min_pause: float | None = None,
                     end_quiet: float | None = None, min_flow_mass: float | None = None,
                     tol: float = DEFAULT_START_TOL, report: PipelineReport | None = None,
                     source: str = "tracks") -> pd.DataFrame:
    """Cut recordings that hold several flows into one mass series per flow.

    A flow is over once no mass passes for ``end_quiet`` s (the segmentation's rule); the next flow
    starts at the first motion after that (:func:`first_motion`), or at the given start frames.
    Every cut is checked with :func:`hopperflow.events.segment`: a piece in which motion follows
    its flow's end is cut again there, so no flow is lost.

    Parameters
    ----------
    mass : pandas.DataFrame
        ``flow_id, frame, t, mass``; each ``flow_id`` is one recording.
    fps : float
        Frame rate, 1/s.
    starts : dict, optional
        ``recording id -> start frame or list of start frames``; a recording with given starts is
        cut exactly there (flow i runs from start i to start i+1 - 1).
    segmentation : Segmentation, optional
        The event definition (default ``Segmentation()``); ``fps``, ``w_zero``, ``min_pause``,
        ``end_quiet`` and ``min_flow_mass`` (1/s, m_L/s, s, s, m_L) replace single fields.
    tol : float
        Start-detection tolerance, m_L (see :func:`first_motion`).
    report : PipelineReport, optional
        Gets a note per recording cut into several flows, and the recordings without motion.

    Returns
    -------
    pandas.DataFrame
        Mass series with new flow ids 0, 1, 2, ... in the order of the recordings and their flows;
        t and M start at 0 at each flow's start.

    Examples
    --------
    >>> w = np.r_[np.zeros(20), np.full(100, 60.0), np.zeros(800), np.full(50, 60.0), np.zeros(700)]
    >>> m = np.r_[0.0, np.cumsum(w)[:-1] / 130]
    >>> ms = pd.DataFrame({"flow_id": 0, "frame": np.arange(m.size), "t": 0.0, "mass": m})
    >>> out = split_recordings(ms, 130.0)
    >>> out.groupby("flow_id")["frame"].first().tolist()
    [20, 920]
    """
    report = PipelineReport(source=source) if report is None else report
    definition = _events.resolve_segmentation(segmentation, fps=fps, w_zero=w_zero, min_pause=min_pause,
                                              end_quiet=end_quiet, min_flow_mass=min_flow_mass)
    fps, w_zero, l_end = definition.fps, definition.w_zero, definition.frames_end_quiet
    if len(mass) == 0:
        return mass
    fid = mass["flow_id"].to_numpy()
    frames = mass["frame"].to_numpy()
    mm = mass["mass"].to_numpy(float)
    brk = np.flatnonzero(fid[1:] != fid[:-1]) + 1
    pieces = []
    for s, e in zip(np.r_[0, brk], np.r_[brk, len(fid)]):
        rec_id = _py(fid[s])
        m = mm[s:e]
        given = None if starts is None else starts.get(rec_id)
        if given is not None:
            given = sorted(int(g) for g in np.atleast_1d(given))
            ks = [g - int(frames[s]) for g in given]
            bad = [g for g, k in zip(given, ks) if not 0 <= k < e - s]
            if bad:
                report.note(f"{source}: recording {rec_id}: start frame(s) {bad} outside its frames "
                            f"{frames[s]}..{frames[e - 1]} ignored", warn=True)
            ks = [k for k in ks if 0 <= k < e - s]
        else:
            ks = _propose_starts(m, fps, w_zero, l_end, tol)
        if not ks:
            if rec_id in report.flows_analysed:
                report.flows_analysed.remove(rec_id)
            report.skip(rec_id, f"{source}: recording {rec_id}: no motion found (W never reaches "
                        f"w_zero={w_zero:g} m_L/s); give its start frames or check the outlet position")
            continue
        if given is None:
            for _ in range(50):  # verify each cut with the segmentation itself
                bounds = ks + [e - s]
                offs = np.r_[0, np.cumsum(np.diff(bounds))].astype(np.int64)
                parts = np.concatenate([m[bounds[i]:bounds[i + 1]] - m[bounds[i]] for i in range(len(ks))])
                done = _events.over_frames(parts, definition, offsets=offs)
                extra = []
                for i in np.flatnonzero(done >= 0):
                    over = bounds[i] + int(done[i])
                    if over < bounds[i + 1] - 2:
                        k = first_motion(m[:bounds[i + 1]], fps, w_zero=w_zero, tol=tol, search_from=over - 1)
                        if k is not None and k > bounds[i]:
                            extra.append(k)
                if not extra:
                    break
                ks = sorted(set(ks) | set(extra))
        if len(ks) > 1:
            report.note(f"{source}: recording {rec_id} holds {len(ks)} flows (cut at frames "
                        f"{', '.join(str(int(frames[s + k])) for k in ks[:8])}{', ...' if len(ks) > 8 else ''})")
        bounds = ks + [e - s]
        for i in range(len(ks)):
            a, b = bounds[i], bounds[i + 1]
            pieces.append((len(pieces), frames[s + a:s + b], m[a:b] - m[a]))
    return _assemble(pieces, fps)


def mass_to_events(mass: pd.DataFrame, *, segmentation=None, fps: float | None = None, w_zero: float | None = None,
                   min_pause: float | None = None, end_quiet: float | None = None,
                   min_flow_mass: float | None = None, outlet_width: float | None = None,
                   source: str = "mass") -> pd.DataFrame:
    """Event table of mass series, by :func:`hopperflow.events.segment` (same definitions as simulations).

    Parameters
    ----------
    mass : pandas.DataFrame
        ``flow_id, frame, t, mass``, each flow starting at its start (t = 0, M = 0).
    segmentation : Segmentation, optional
        The event definition (default ``Segmentation()``).
    fps, w_zero, min_pause, end_quiet, min_flow_mass : float, optional
        Single fields of the segmentation (1/s, m_L/s, s, s, m_L); see :func:`hopperflow.events.segment`.
    outlet_width : float, optional
        D / d_L, stored as column ``outlet_width`` (for statistics per outlet size).

    Returns
    -------
    pandas.DataFrame
        The event table.

    Examples
    --------
    >>> w = np.r_[np.full(130, 90.0), np.zeros(800)]
    >>> ms = pd.DataFrame({"flow_id": 0, "frame": np.arange(931), "t": np.arange(931) / 130,
    ...                    "mass": np.r_[0.0, np.cumsum(w) / 130]})
    >>> mass_to_events(ms)[["kind", "duration"]].round(2).values.tolist()
    [['flow', 1.02]]
    """
    definition = _events.resolve_segmentation(segmentation, fps=fps, w_zero=w_zero, min_pause=min_pause,
                                              end_quiet=end_quiet, min_flow_mass=min_flow_mass)
    fid = mass["flow_id"].to_numpy()
    fr = mass["frame"].to_numpy()
    same = fid[1:] == fid[:-1]
    if fid.dtype.kind in "iu" and fr.dtype.kind in "iu" and not (fid[1:] < fid[:-1]).any() \
            and not (same & (fr[1:] != fr[:-1] + 1)).any() and len(fid):
        # already grouped by flow with consecutive frames: hand the arrays over without a sort
        starts = np.flatnonzero(np.r_[True, ~same])
        offsets = np.r_[starts, len(fid)].astype(np.int64)
        ev = _events.segment(np.ascontiguousarray(mass["mass"].to_numpy(float)), definition, offsets=offsets,
                             flow_id=fid[starts], source=source)
    else:
        ev = _events.segment(mass[["flow_id", "frame", "mass"]], definition, source=source)
    if outlet_width is not None:
        ev["outlet_width"] = float(outlet_width)
    return ev


def analyze_mass(mass: pd.DataFrame, *, segmentation=None, starts: dict | None = None, split: bool = False,
                 start_tol: float = DEFAULT_START_TOL, outlet_width: float | None = None, auto=(),
                 strict: bool = False, source: str = "mass") -> Analysis:
    """An already-reduced mass series -> start of each flow -> events (the tracks' start rule).

    A laboratory mass series may begin before the flow does (the quiet lead between the trigger
    and the first grain).  Segmented as it is, every flow would begin with a zero-mass "flow" of
    two frames (frames 0 and 1 flow by definition) and a "pause" for the rest of the lead.  So the
    series is cut at each flow's start exactly as tracks are (:func:`trim_to_starts`: the first
    motion, or the given start frame), and a flow that never moves is skipped and reported, not
    emitted as a flow segment without mass.  The rule leaves a series that already starts at its
    flow's start (``analyze --mass-out``, a simulation) as it is.

    Parameters
    ----------
    mass : pandas.DataFrame
        ``flow_id, frame, t, mass`` with consecutive frames per flow.
    segmentation : Segmentation, optional
        The event definition (default ``Segmentation()``).
    starts : dict, optional
        ``flow_id -> start frame`` (with ``split``: a list of start frames per recording).
    split : bool
        Treat each ``flow_id`` as a recording that may hold several flows (:func:`split_recordings`).
    start_tol : float
        Start-detection tolerance, m_L (:func:`first_motion`).
    outlet_width : float, optional
        D / d_L, stored as column ``outlet_width``.
    auto : sequence of str
        Fields of the segmentation (``"w_zero"``, ``"min_flow_mass"``) to derive from the data's
        flow-rate scale (:mod:`hopperflow.pipeline.scale`); the values go into the definition.
    strict : bool
        Make motion after a flow's clog (data the segmentation would leave out) an error instead
        of a warning.
    source : str
        Name of the series in messages.

    Returns
    -------
    Analysis
        ``meta`` is None; ``mass`` is the trimmed series.  ``report.truncated`` names the flows
        whose series moves again after their clog (not analysed; ``split=True`` keeps it).

    Examples
    --------
    >>> fps = 130.0
    >>> w = np.r_[np.zeros(39), np.full(130, 90.0), np.zeros(130), np.full(100, 80.0), np.zeros(700)]
    >>> ms = pd.DataFrame({"flow_id": 0, "frame": np.arange(w.size + 1), "t": np.arange(w.size + 1) / fps,
    ...                    "mass": np.r_[0.0, np.cumsum(w) / fps]})
    >>> res = analyze_mass(ms)
    >>> res.events["kind"].tolist(), res.events["mass"].round(1).tolist()
    (['flow', 'pause', 'flow'], [90.0, 0.0, 61.5])
    """
    definition = _events.resolve_segmentation(segmentation)
    report = PipelineReport(source=source)
    if len(mass):
        report.flows_analysed = sorted({_py(f) for f in pd.unique(mass["flow_id"])})
        definition, scale = _fit_thresholds(mass, definition, tuple(auto), report, source)
    else:
        scale = None
    if split:
        trimmed = split_recordings(mass, starts=starts, segmentation=definition, tol=start_tol, report=report,
                                   source=source)
        report.flows_analysed = sorted(set(trimmed["flow_id"].tolist())) if len(trimmed) else []
    else:
        trimmed = trim_to_starts(mass, definition.fps, starts=starts, w_zero=definition.w_zero, tol=start_tol,
                                 report=report, source=source)
    if len(trimmed) == 0:
        reasons = "; ".join(list(report.skipped.values())[:3])
        raise _no_flow_error(source, reasons)
    ev = mass_to_events(trimmed, segmentation=definition, outlet_width=outlet_width, source=source)
    if not split:
        _warn_motion_after_clog(trimmed, ev, definition, tol=start_tol, report=report, source=source, strict=strict)
    settings = {**definition.settings(), "start_tol": start_tol, "event_definition": definition.as_dict(),
                "outlet_width_dl": outlet_width}
    return Analysis(events=ev, mass=trimmed, report=report, meta=None, settings=settings, scale=scale)


def _check_meta(meta):
    if not isinstance(meta, TrackMetadata):
        raise ParameterError(f"parameter 'meta' must be a TrackMetadata, got {type(meta).__name__}")


def analyze_tracks(tracks, meta: TrackMetadata, *, starts: dict | None = None, columns: dict | None = None,
                   key: str | None = None, chunk_rows: int | None = None, by: str = "flow",
                   segmentation=None, w_zero: float | None = None, min_pause: float | None = None,
                   end_quiet: float | None = None, min_flow_mass: float | None = None,
                   start_tol: float = DEFAULT_START_TOL,
                   link_distance: float | None = None, link_max_gap: int = 10, max_missing_frames: int = 5,
                   keep_mass: bool = True, on_error: str = "skip", progress: bool = False,
                   split: bool | None = None, auto=()) -> Analysis:
    """The whole pipeline: tracks -> M(t) per flow -> start of each flow -> events.

    Parameters
    ----------
    tracks : str, os.PathLike or pandas.DataFrame
        A track file (CSV, Parquet, HDF5) or table (see :mod:`hopperflow.io.tracks`).
    meta : TrackMetadata
        Frame rate, length unit, outlet and grain classes.
    starts : dict, optional
        ``flow_id -> start frame``; flows without an entry start at their first motion.  With
        ``split``, a list of start frames per recording cuts it there.
    columns, key
        Column mapping and HDF5 key (see :func:`hopperflow.io.tracks.read_tracks`).
    chunk_rows : int, optional
        Read the file this many rows at a time (files larger than memory); None reads it whole.
    by : {'flow', 'frame'}
        How chunks are cut (see :func:`hopperflow.io.tracks.iter_tracks`); ``'frame'`` keeps one
        running account per flow across chunks.
    segmentation : Segmentation, optional
        The event definition (default ``Segmentation()`` at the frame rate of ``meta``; a
        segmentation with another frame rate is an error).
    w_zero, min_pause, end_quiet, min_flow_mass : float, optional
        Single fields of the segmentation, m_L/s, s, s, m_L (see :func:`hopperflow.events.segment`).
    start_tol : float
        Start detection tolerance, m_L (see :func:`first_motion`).
    link_distance, link_max_gap, max_missing_frames
        Crossing rules (see :func:`hopperflow.pipeline.mass.ejected_mass`).
    keep_mass : bool
        Keep the mass series in the result.
    on_error : {'skip', 'raise'}
        What a flow with bad rows does (see :func:`hopperflow.io.tracks.validate_tracks`).
    progress : bool
        Show a progress bar over chunks.
    split : bool, optional
        Treat each ``flow_id`` (or the whole file, without that column) as a recording that may
        hold several flows and cut it (:func:`split_recordings`); new flow ids are 0, 1, 2, ...
        Default: split when the tracks have no ``flow_id`` column.
    auto : sequence of str
        Fields of the segmentation to derive from the data's flow-rate scale (as
        :func:`analyze_mass`).  With ``on_error='raise'``, motion after a flow's clog is an error.

    Returns
    -------
    Analysis

    Examples
    --------
    >>> from hopperflow.pipeline.synthetic import synthetic_recording
    >>> rec = synthetic_recording(schedules=[[(0, 60), (100, 160)]], seed=1)
    >>> res = analyze_tracks(rec.tracks, rec.meta)
    >>> res.events["kind"].tolist(), len(res.report.skipped)
    (['flow', 'pause', 'flow'], 0)
    """
    _check_meta(meta)
    if segmentation is None:
        segmentation = _events.Segmentation(fps=meta.fps)
    definition = _events.resolve_segmentation(segmentation, w_zero=w_zero, min_pause=min_pause,
                                              end_quiet=end_quiet, min_flow_mass=min_flow_mass)
    if definition.fps != float(meta.fps):
        raise ParameterError(f"the segmentation's fps ({definition.fps:g} 1/s) is not the recording's "
                             f"({float(meta.fps):g} 1/s)")
    w_zero, end_quiet = definition.w_zero, definition.end_quiet
    source = str(tracks) if not isinstance(tracks, pd.DataFrame) else "tracks"
    report = PipelineReport(source=source)
    kw = dict(link_distance=link_distance, link_max_gap=link_max_gap)
    has_flow_id = None
    mass = None
    if isinstance(tracks, pd.DataFrame) or chunk_rows is None:
        df = tracks if isinstance(tracks, pd.DataFrame) else read_tracks(tracks, columns=columns, key=key)
        has_flow_id = "flow_id" in df.columns or (columns or {}).get("flow_id") in df.columns
        canon = validate_tracks(df, meta, source=source, on_error=on_error, report=report)
        mass = ejected_mass(canon, meta, source=source, max_missing_frames=max_missing_frames, report=report,
                            on_error=on_error, **kw)
        report.n_rows = len(df)
    else:
        head = next(iter(iter_tracks(tracks, by="frame", chunk_rows=1, columns=columns, key=key)), None)
        has_flow_id = head is not None and "flow_id" in head.columns
        if by == "flow" and not has_flow_id:
            report.note(f"{source}: no flow_id column, so the file is one recording: read by frame range")
            by = "frame"
    if mass is not None:
        pass
    elif by == "flow":
        parts = []
        first = True
        bar = _bar(progress)
        for chunk in iter_tracks(tracks, by="flow", chunk_rows=chunk_rows, columns=columns, key=key):
            canon = validate_tracks(chunk, meta, source=source, on_error=on_error, report=report, check_outlet=first)
            first = first and len(canon) == 0
            sub = PipelineReport(source=source)
            parts.append(ejected_mass(canon, meta, source=source, max_missing_frames=max_missing_frames,
                                      report=sub, on_error=on_error, **kw))
            sub.n_rows = len(chunk)
            report.merge(sub)
            bar.update(len(chunk))
        bar.close()
        mass = pd.concat(parts, ignore_index=True) if parts else _empty_mass()
    elif by == "frame":
        mass = _stream_by_frame(tracks, meta, report, source=source, columns=columns, key=key, chunk_rows=chunk_rows,
                                on_error=on_error, max_missing_frames=max_missing_frames, progress=progress, **kw)
    else:
        raise ParameterError(f"parameter 'by' must be 'flow' or 'frame', got {by!r}")
    if split is None:
        split = not has_flow_id
    scale = None
    if len(mass):
        definition, scale = _fit_thresholds(mass, definition, tuple(auto), report, source)
        w_zero, end_quiet = definition.w_zero, definition.end_quiet
    if split:
        mass = split_recordings(mass, starts=starts, segmentation=definition, tol=start_tol, report=report,
                                source=source)
        report.flows_analysed = sorted(set(mass["flow_id"].tolist())) if len(mass) else []
    else:
        mass = trim_to_starts(mass, meta.fps, starts=starts, w_zero=w_zero, tol=start_tol, report=report,
                              source=source)
    if len(mass) == 0:
        reasons = "; ".join(list(report.skipped.values())[:3])
        raise _no_flow_error(source, reasons)
    ev = mass_to_events(mass, segmentation=definition, outlet_width=round(meta.outlet_width_dl, 4), source=source)
    if not split:
        _warn_motion_after_clog(mass, ev, definition, tol=start_tol, report=report, source=source,
                                strict=on_error == "raise")
    settings = {**definition.settings(), "start_tol": start_tol, "outlet_width_dl": meta.outlet_width_dl,
                "event_definition": definition.as_dict()}
    return Analysis(events=ev, mass=mass if keep_mass else None, report=report, meta=meta, settings=settings,
                    scale=scale)


def _warn_motion_after_clog(mass, ev, definition, *, tol, report, source, strict=False):
    """Report the flows whose series moves again after the flow is over (an uncut recording): the
    segmentation leaves that part out, and nothing is dropped without a word."""
    fps, w_zero = definition.fps, definition.w_zero
    fid = mass["flow_id"].to_numpy()
    brk = np.flatnonzero(fid[1:] != fid[:-1]) + 1
    m = mass["mass"].to_numpy(float)
    starts = np.r_[0, brk]
    done = _events.over_frames(m, definition, offsets=np.r_[starts, len(fid)])
    clog_at = _events.flow_ends(ev, kind="flow") if len(ev) else pd.Series(dtype=float)
    t = mass["t"].to_numpy(float) if "t" in mass.columns else None
    for s, e, d in zip(starts, np.r_[brk, len(fid)], done):
        f = _py(fid[s])
        if d < 0:
            continue
        over = s + int(d)
        if over < e - 2:
            k = first_motion(m[s:e], fps, w_zero=w_zero, tol=tol, search_from=int(d) - 1)
            if k is not None:
                tc = float(clog_at.get(f, (over - s) / fps))
                c = min(e - 1, s + int(round(tc * fps)))
                after_t = (e - 1 - c) / fps
                after_m = float(m[e - 1] - m[c])
                t_k = float(t[s + k] - t[s]) if t is not None else k / fps
                msg = (f"{source}: flow {f}: after its clog at t = {tc:.3g} s the series goes on for {after_t:.3g} s "
                       f"and passes {after_m:.4g} m_L more (grains flow again from t = {t_k:.3g} s, frame "
                       f"{int(mass['frame'].iloc[s + k])}); that part is not analysed: --split (split=True) cuts "
                       "the recording into its flows")
                if strict:
                    from ..errors import DataFileError

                    raise DataFileError(msg)
                report.truncate(f, msg)


def _no_flow_error(source, reasons):
    from ..errors import DataFileError

    return DataFileError(f"{source}: no flow could be analysed ({reasons or 'no rows'})")


class _NoBar:
    def update(self, n):
        pass

    def close(self):
        pass


def _bar(progress: bool):
    if not progress:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(unit="rows", unit_scale=True, desc="tracks", leave=False)


def _stream_by_frame(path, meta, report, *, source, columns, key, chunk_rows, on_error, max_missing_frames,
                     progress, link_distance, link_max_gap):
    accs: dict = {}
    bad: set = set()
    bar = _bar(progress)
    checked = False
    for chunk in iter_tracks(path, by="frame", chunk_rows=chunk_rows, columns=columns, key=key):
        sub = PipelineReport(source=source)
        canon = validate_tracks(chunk, meta, source=source, on_error=on_error, report=sub, check_outlet=False)
        for f, why in sub.skipped.items():
            bad.add(f)
            report.skipped.setdefault(f, why)
        report.notes.extend(sub.notes)
        report.n_rows += len(chunk)
        bar.update(len(chunk))
        if len(canon) == 0:
            continue
        if not checked:
            check_outlet_in_view(canon["x"].to_numpy(), canon["y"].to_numpy(), meta, source=source)
            checked = True
        fid = canon["flow_id"].to_numpy()
        brk = np.flatnonzero(fid[1:] != fid[:-1]) + 1
        for s, e in zip(np.r_[0, brk], np.r_[brk, len(fid)]):
            flow = _py(fid[s])
            if flow in bad:
                continue
            acc = accs.get(flow)
            if acc is None:
                acc = accs[flow] = MassAccumulator(meta, link_distance=link_distance, link_max_gap=link_max_gap)
            part = canon.iloc[s:e]
            try:
                acc.add(frame=part["frame"].to_numpy(), particle=part["particle"].to_numpy(), x=part["x"].to_numpy(),
                        y=part["y"].to_numpy(), grain_class=part["grain_class"].to_numpy())
            except _TrackOrderError as exc:
                row = int(part["row"].iloc[exc.position])
                col = "particle" if exc.code == "duplicate" else "frame"
                bad.add(flow)
                accs.pop(flow, None)
                _skip_or_raise(report, on_error, flow, f"{source}: row {row}: column {col!r}: {exc}")
    bar.close()
    pieces = []
    for flow in sorted(accs):
        acc = accs[flow]
        run = acc.longest_missing_run()
        if run > max_missing_frames:
            _skip_or_raise(report, on_error, flow, f"{source}: column 'frame': {run} consecutive frames are missing "
                           f"in flow {flow} (more than max_missing_frames={max_missing_frames})")
            continue
        frames, mass, counters = acc.result()
        for k, v in counters.items():
            report.count(k, v)
        report.flows_analysed.append(flow)
        pieces.append((flow, frames, mass))
    check_orientation(report)
    return _assemble(pieces, meta.fps)

