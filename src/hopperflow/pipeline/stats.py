"""Statistics of an event table per outlet size, and their comparison with the four-state model.

The four parameters p, tau_F, tau_P, m_F come from :meth:`hopperflow.model.fourstate.FourStateModel.fit`
(maximum likelihood with right-censored segments entering through their survival function, Wilson
and chi-square confidence intervals).  Distributions of whole flows (pause count, clogging time,
total mass, the shares of flows with >= 1 and exactly 1 pause) use complete flows only: a censored
flow's count and totals are lower bounds, and are reported separately.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats as _st

from ..errors import SchemaError
from ..events import flow_rate, validate_events

__all__ = ["OutletStatistics", "flow_statistics", "flow_totals", "flow_rate_samples", "flow_rate_histogram",
           "flow_rate_histograms", "fokker_planck_fit"]


def flow_totals(events: pd.DataFrame) -> pd.DataFrame:
    """One row per flow: ``flow_id, n_pauses, clog_time, mass, censored`` (s, m_L).

    ``clog_time`` is the sum of the flow's segment durations (the time from the start to the
    permanent clog), ``mass`` the sum of its segment masses.

    Examples
    --------
    >>> ev = pd.DataFrame({"flow_id": [0, 0, 0, 1], "segment": [0, 1, 2, 0],
    ...                    "kind": ["flow", "pause", "flow", "flow"], "start": [0.0, 1.0, 2.0, 0.0],
    ...                    "duration": [1.0, 1.0, 0.5, 2.0], "mass": [90.0, 0.0, 45.0, 180.0]})
    >>> flow_totals(ev)[["n_pauses", "clog_time", "mass"]].values.tolist()
    [[1.0, 2.5, 135.0], [0.0, 2.0, 180.0]]
    """
    ev = validate_events(events)
    fid = ev["flow_id"].to_numpy()
    if len(fid) == 0:
        return pd.DataFrame({"flow_id": np.zeros(0, np.int64), "n_pauses": np.zeros(0, np.int64),
                             "clog_time": np.zeros(0), "mass": np.zeros(0), "censored": np.zeros(0, bool)})
    starts = np.flatnonzero(np.r_[True, fid[1:] != fid[:-1]])  # validate_events sorts by flow, segment
    pause = (ev["kind"].to_numpy() == "pause").astype(np.int64)
    return pd.DataFrame({
        "flow_id": fid[starts],
        "n_pauses": np.add.reduceat(pause, starts),
        "clog_time": np.add.reduceat(ev["duration"].to_numpy(float), starts),
        "mass": np.add.reduceat(ev["mass"].to_numpy(float), starts),
        "censored": np.maximum.reduceat(ev["censored"].to_numpy(bool).astype(np.int8), starts).astype(bool),
    })


def _share(k: int, n: int, level: float) -> dict:
    if n == 0:
        return {"value": math.nan, "ci": (math.nan, math.nan), "n": 0}
    p = k / n
    z = _st.norm.isf((1 - level) / 2)
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return {"value": p, "ci": (max(0.0, centre - half), min(1.0, centre + half)), "n": n}


@dataclass
class OutletStatistics:
    """Statistics of the flows of one outlet size.

    Attributes
    ----------
    outlet_width : float or None
        D / d_L (None when the table has no ``outlet_width`` column).
    fit : FourStateFit
        The lead's four-state fit (estimates, ``stderr``, ``ci(level)``).
    n_flows, n_complete, n_censored : int
        Flows, complete flows (ending in a clog) and right-censored flows.
    share_paused, share_one_pause : dict
        Share of complete flows with >= 1 and exactly 1 pause (``value``, Wilson ``ci``, ``n``).
    pause_counts : pandas.DataFrame
        ``n, count, observed, predicted`` (pmf of N over complete flows, and (1-p)^N p).
    totals : pandas.DataFrame
        Per flow: n_pauses, clog_time (s), mass (m_L), censored.
    comparison : dict
        Kolmogorov-Smirnov distance and approximate p-value of the complete flows' clogging
        times (whole ensemble, and N = 0..3) and masses against the four-state predictions, and
        the chi-square test of the pause counts.
    """

    outlet_width: float | None
    fit: object
    n_flows: int
    n_complete: int
    n_censored: int
    share_paused: dict
    share_one_pause: dict
    pause_counts: pd.DataFrame
    totals: pd.DataFrame
    comparison: dict = field(default_factory=dict)
    level: float = 0.95

    @property
    def model(self):
        """The fitted :class:`FourStateModel`."""
        return self.fit.model

    def as_dict(self) -> dict:
        """JSON-ready summary (estimates with standard errors and confidence intervals)."""
        ci = self.fit.ci(self.level)
        params = {name: {"estimate": getattr(self.fit, name), "stderr": self.fit.stderr[name],
                         "ci": list(ci[name])} for name in ("p", "tau_f", "tau_p", "m_f")}
        units = {"p": "", "tau_f": "s", "tau_p": "s", "m_f": "m_L"}
        complete = self.totals[~self.totals["censored"]]
        return {
            "outlet_width_dl": self.outlet_width,
            "n_flows": self.n_flows,
            "n_complete": self.n_complete,
            "n_censored": self.n_censored,
            "confidence_level": self.level,
            "parameters": params,
            "units": units,
            "share_at_least_one_pause": {**self.share_paused, "ci": list(self.share_paused["ci"])},
            "share_exactly_one_pause": {**self.share_one_pause, "ci": list(self.share_one_pause["ci"])},
            "mean_clog_time_s": float(complete["clog_time"].mean()) if len(complete) else math.nan,
            "mean_mass_mL": float(complete["mass"].mean()) if len(complete) else math.nan,
            "mean_pauses": float(complete["n_pauses"].mean()) if len(complete) else math.nan,
            "pause_count_pmf": self.pause_counts.to_dict(orient="list"),
            "comparison": self.comparison,
        }


def _ks(sample, cdf) -> dict:
    sample = np.asarray(sample, float)
    if sample.size < 2:
        return {"n": int(sample.size), "ks": math.nan, "pvalue": math.nan}
    res = _st.kstest(sample, cdf)
    return {"n": int(sample.size), "ks": float(res.statistic), "pvalue": float(res.pvalue)}


def _compare(model, complete: pd.DataFrame, pmf: pd.DataFrame) -> dict:
    out = {"clog_time": _ks(complete["clog_time"], model.clog_time_cdf),
           "mass": _ks(complete["mass"], model.mass_cdf)}
    for n in range(4):
        sel = complete.loc[complete["n_pauses"] == n, "clog_time"]
        out[f"clog_time_N{n}"] = _ks(sel, lambda t, n=n: model.clog_time_cdf(t, n_pauses=n))
    # chi-square of pause counts, pooling the tail so that each expected count is >= 5
    counts = pmf["count"].to_numpy(float)
    total = counts.sum()
    if total >= 5:
        ns = pmf["n"].to_numpy()
        expected = total * model.pause_count_pmf(ns)
        k = len(ns)
        while k > 1 and total * float(model.pause_count_sf(ns[k - 1] - 1)) < 5:
            k -= 1
        obs = np.r_[counts[: k - 1], counts[k - 1:].sum()]
        exp = np.r_[expected[: k - 1], total * float(model.pause_count_sf(ns[k - 1] - 1))]
        if len(obs) >= 2:
            chi2 = float(((obs - exp) ** 2 / exp).sum())
            dof = len(obs) - 2  # one parameter (p) fitted
            out["pause_count"] = {"chi2": chi2, "dof": dof,
                                  "pvalue": float(_st.chi2.sf(chi2, dof)) if dof > 0 else math.nan}
    return out


def flow_statistics(events: pd.DataFrame, *, by: str | None = "outlet_width", level: float = 0.95,
                    source: str = "events") -> list[OutletStatistics]:
    """Statistics of an event table, one entry per outlet size.

    Parameters
    ----------
    events : pandas.DataFrame
        Event table; with a column ``by`` (default ``outlet_width``, D / d_L) the flows are grouped
        by it, otherwise all flows form one group.
    by : str or None
        Grouping column.
    level : float
        Confidence level of the intervals.
    source : str
        Name of the table in messages.

    Returns
    -------
    list of OutletStatistics
        Sorted by outlet size.

    Examples
    --------
    >>> from hopperflow.model.fourstate import FourStateModel
    >>> ev = FourStateModel(0.6, 0.8, 1.3, 70.0).sample(3000, seed=1)
    >>> st = flow_statistics(ev)[0]
    >>> abs(st.fit.p - 0.6) < 4 * st.fit.stderr["p"], round(st.share_paused["value"], 1)
    (True, 0.4)
    """
    from ..model.fourstate import FourStateModel

    ev = validate_events(events, source=source)
    if len(ev) == 0:
        raise SchemaError(f"{source}: the event table is empty")
    groups = [(None, ev)]
    if by is not None and by in ev.columns:
        groups = [(float(k), g) for k, g in ev.groupby(by, sort=True)]
    out = []
    for key, g in groups:
        label = source if key is None else f"{source} ({by}={key:g})"
        fit = FourStateModel.fit(g, source=label)
        totals = flow_totals(g)
        complete = totals[~totals["censored"]]
        nmax = int(complete["n_pauses"].max()) if len(complete) else 0
        cnt = np.bincount(complete["n_pauses"].to_numpy(), minlength=nmax + 1)
        ns = np.arange(nmax + 1)
        try:
            model = fit.model
        except Exception:  # no complete pause and p < 1: no prediction
            model = None
        pmf = pd.DataFrame({"n": ns, "count": cnt, "observed": cnt / max(1, cnt.sum()),
                            "predicted": model.pause_count_pmf(ns) if model is not None else np.nan})
        nc = len(complete)
        st = OutletStatistics(
            outlet_width=key, fit=fit, n_flows=len(totals), n_complete=nc, n_censored=int(totals["censored"].sum()),
            share_paused=_share(int((complete["n_pauses"] >= 1).sum()), nc, level),
            share_one_pause=_share(int((complete["n_pauses"] == 1).sum()), nc, level),
            pause_counts=pmf, totals=totals,
            comparison=_compare(model, complete, pmf) if model is not None and nc else {}, level=level)
        out.append(st)
    return out


def flow_rate_samples(mass: pd.DataFrame, fps: float, *, events: pd.DataFrame | None = None) -> np.ndarray:
    """Flow rates W/m_L (m_L/s) of every frame of every flow up to its clog (Fig. 1b).

    Parameters
    ----------
    mass : pandas.DataFrame
        Mass series ``flow_id, frame, t, mass`` (each flow from its start).
    fps : float
        Frame rate, 1/s.
    events : pandas.DataFrame, optional
        When given, frames after each flow's last flow segment (the clog and its quiet tail) are
        left out.

    Returns
    -------
    numpy.ndarray
        W at each frame with a full five-frame window, m_L/s.
    """
    fid = mass["flow_id"].to_numpy()
    m = mass["mass"].to_numpy(float)
    t = mass["t"].to_numpy(float)
    brk = np.flatnonzero(fid[1:] != fid[:-1]) + 1
    s_all, e_all = np.r_[0, brk], np.r_[brk, len(fid)]
    ends = None
    if events is not None:
        ev = validate_events(events)
        last = ev[ev["kind"] == "flow"].groupby("flow_id").last()
        ends = (last["start"] + last["duration"]).to_dict()
    parts = []
    for s, e in zip(s_all, e_all):
        w = flow_rate(m[s:e], fps)
        keep = np.isfinite(w)
        if ends is not None:
            end = ends.get(fid[s])
            if end is None:
                continue
            keep &= t[s:e] <= end + 0.5 / fps
        parts.append(w[keep])
    return np.concatenate(parts) if parts else np.zeros(0)


def flow_rate_histogram(mass: pd.DataFrame, fps: float, *, events: pd.DataFrame | None = None, bins=80,
                        density: bool = True):
    """Histogram of the flow rate W/m_L over all flows (Fig. 1b): ``(counts, edges)``, edges in m_L/s.

    Examples
    --------
    >>> ms = pd.DataFrame({"flow_id": 0, "frame": np.arange(100), "t": np.arange(100) / 100.0,
    ...                    "mass": np.arange(100) * 0.5})
    >>> h, e = flow_rate_histogram(ms, 100.0, bins=[0, 40, 60, 100], density=False)
    >>> h.tolist()
    [0, 96, 0]
    """
    w = flow_rate_samples(mass, fps, events=events)
    return np.histogram(w, bins=bins, density=density)


def flow_rate_histograms(mass: pd.DataFrame, events: pd.DataFrame, fps: float, *, by: str = "outlet_width",
                         bins: int = 60, w_range: tuple[float, float] | None = None):
    """Flow-rate histograms (counts) per outlet size, for the Fokker-Planck fit (Fig. 3a).

    Returns
    -------
    (outlets, histograms)
        Outlet sizes D/d_L (None for an ungrouped table) and ``(edges, counts)`` per outlet,
        edges in m_L/s, from every frame of every flow up to its clog.
    """
    ev = validate_events(events)
    groups = [(None, ev)]
    if by in ev.columns:
        groups = [(float(k), g) for k, g in ev.groupby(by, sort=True)]
    outlets, hists = [], []
    for key, g in groups:
        sub = mass[mass["flow_id"].isin(g["flow_id"].unique())]
        w = flow_rate_samples(sub, fps, events=g)
        if w.size == 0:
            continue
        lo, hi = w_range if w_range is not None else (float(np.quantile(w, 0.0005)), float(np.quantile(w, 0.9995)))
        counts, edges = np.histogram(w, bins=bins, range=(lo, hi))
        outlets.append(key)
        hists.append((edges, counts.astype(float)))
    return outlets, hists


def fokker_planck_fit(mass: pd.DataFrame, events: pd.DataFrame, fps: float, *, bins: int = 60, n: int = 600,
                      max_nfev: int = 60, kind: str = "qsd", r1_over_r0: float | None = None):
    """Fit the flow-rate histograms per outlet by the Fokker-Planck density of the Langevin model.

    Uses :func:`hopperflow.fit.histograms.fit_flow_rate_histograms` (``kind='qsd'``: the
    quasi-stationary eigenfunction, as in the paper; ``'occupation'``: the occupation density of
    trajectories until the clog).  ``r1_over_r0`` defaults to p/(1 - p) with p from the
    four-state fit (the fast-switching relation p = r1/(r0 + r1)).

    Returns
    -------
    hopperflow.fit.histograms.HistogramFit
        Draw it with :func:`hopperflow.plots.fig3.fig3a`.
    """
    from ..fit.histograms import fit_flow_rate_histograms
    from ..model.fourstate import FourStateModel

    outlets, hists = flow_rate_histograms(mass, events, fps, bins=bins)
    if not hists:
        raise SchemaError("mass series: no flow-rate samples to fit")
    if r1_over_r0 is None:
        p = FourStateModel.fit(events).p
        r1_over_r0 = p / (1 - p) if p < 1 else 1e3
    labels = [0.0 if o is None else o for o in outlets]
    return fit_flow_rate_histograms(hists, outlets=labels, r1_over_r0=r1_over_r0, shared=(), n=n,
                                    max_nfev=max_nfev, kind=kind)
