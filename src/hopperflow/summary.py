"""Summaries of an event table: the one place where its statistics are computed.

:func:`summarize_events` gives the measured statistics of complete flows with standard errors
that treat flows as the independent units; :func:`wilson_interval` is the interval of a share.
This layer sits above the event table (:mod:`hopperflow.events`) and below the fits and the
pipeline's statistics, which use it.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

__all__ = ["summarize_events", "wilson_interval", "STATISTICS"]

#: The statistics of :func:`summarize_events` (besides the counts), with their units.
STATISTICS = {"p": "", "tau_f": "s", "tau_p": "s", "m_f": "m_L", "mean_clog_time": "s", "mean_pauses": "",
              "mean_mass": "m_L", "frac_paused": "", "frac_one_pause": ""}


def wilson_interval(k: float, n: float, z: float) -> tuple[float, float]:
    """Wilson score interval of a share k / n at ``z`` standard normal quantiles.

    Examples
    --------
    >>> lo, hi = wilson_interval(3, 10, 1.959963984540054)
    >>> round(lo, 4), round(hi, 4)
    (0.1078, 0.6032)
    """
    if n <= 0:
        return math.nan, math.nan
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def _ratio(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """sum(a) / sum(b) over independent flows and its delta-method (cluster) standard error."""
    sb = float(b.sum())
    if sb <= 0:
        return math.nan, math.nan
    r = float(a.sum()) / sb
    if a.size < 2:
        return r, math.nan
    resid = a - r * b
    return r, float(math.sqrt(float(resid @ resid) * a.size / (a.size - 1)) / sb)


def _mean(v: np.ndarray) -> tuple[float, float]:
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), (float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else math.nan)


def summarize_events(events: pd.DataFrame) -> dict:
    """The measured statistics of an event table over its complete (uncensored) flows.

    Parameters
    ----------
    events : pandas.DataFrame
        An event table (:data:`hopperflow.EVENT_COLUMNS`, optionally ``censored``).

    Returns
    -------
    dict
        For each name of :data:`STATISTICS` (p; tau_f and tau_p in s; m_f and mean_mass in m_L;
        mean_clog_time in s; mean_pauses; frac_paused, the share of flows with at least one
        pause; frac_one_pause, with exactly one) the estimate and ``<name>_se``, its standard
        error with flows as the independent units (ratio estimators for p, tau_f, tau_p, m_f:
        no assumption on the shape of the duration laws); ``n_flows``, ``n_censored``.

    Notes
    -----
    Over complete flows the ratio estimators equal the four-state maximum-likelihood estimates
    of :meth:`hopperflow.FourStateModel.fit` (which also use the censored flows).

    Examples
    --------
    >>> ev = pd.DataFrame({"flow_id": [0, 0, 0, 1], "segment": [0, 1, 2, 0],
    ...                    "kind": ["flow", "pause", "flow", "flow"], "start": [0.0, 1.0, 2.0, 0.0],
    ...                    "duration": [1.0, 1.0, 0.5, 2.0], "mass": [90.0, 0.0, 45.0, 180.0]})
    >>> s = summarize_events(ev)
    >>> round(s["p"], 4), round(s["tau_f"], 4), s["mean_clog_time"], s["frac_one_pause"]
    (0.6667, 1.1667, 2.25, 0.5)
    """
    fid = events["flow_id"].to_numpy(np.int64)
    seg = events["segment"].to_numpy(np.int64)
    dur = events["duration"].to_numpy(float)
    mass = events["mass"].to_numpy(float)
    cens = events["censored"].to_numpy(bool) if "censored" in events.columns else np.zeros(fid.size, bool)
    ids, inv = np.unique(fid, return_inverse=True)
    n_all = ids.size
    bad = np.bincount(inv, weights=cens, minlength=n_all) > 0
    keep = ~bad[inv]
    inv, seg, dur, mass = inv[keep], seg[keep], dur[keep], mass[keep]
    n = n_all
    is_flow = (seg % 2) == 0
    nseg = np.bincount(inv, minlength=n)[~bad]
    n_stop = (nseg + 1) / 2.0          # flow segments = zero-flow events (pauses + the clog)
    n_pause = n_stop - 1.0
    f_dur = np.bincount(inv, weights=np.where(is_flow, dur, 0.0), minlength=n)[~bad]
    p_dur = np.bincount(inv, weights=np.where(is_flow, 0.0, dur), minlength=n)[~bad]
    f_mass = np.bincount(inv, weights=np.where(is_flow, mass, 0.0), minlength=n)[~bad]
    t_mass = np.bincount(inv, weights=mass, minlength=n)[~bad]
    out: dict = {"n_flows": int(n_all), "n_censored": int(bad.sum()), "n_pauses": int(n_pause.sum())}
    vals = {
        "p": _ratio(np.ones(n_stop.size), n_stop),
        "tau_f": _ratio(f_dur, n_stop),
        "tau_p": _ratio(p_dur, n_pause),
        "m_f": _ratio(f_mass, n_stop),
        "mean_clog_time": _mean(f_dur + p_dur),
        "mean_pauses": _mean(n_pause),
        "mean_mass": _mean(t_mass),
        "frac_paused": _mean((n_pause >= 1).astype(float)),
        "frac_one_pause": _mean((n_pause == 1).astype(float)),
    }
    for k, (v, se) in vals.items():
        out[k], out[f"{k}_se"] = v, se
    return out
