"""Arch features of pauses against clogs, and of pauses binned by their duration (Fig. 4c-d).

Only rows with ``status == 'ok'`` and a known outcome enter; a feature that is NaN for an arch
(the angles of an arch of fewer than three grains) leaves that arch out of that feature's numbers
only, and ``n`` says how many arches each number rests on.  Uncertainties are standard errors of
the mean, ``std (ddof=1) / sqrt(n)``.
"""
from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats

from ..errors import ParameterError, SchemaError

__all__ = ["compare_features", "contrast_features", "duration_correlation", "attach_pause_durations", "FIG4_FEATURES",
           "paper_comparison", "PAPER_SIGNS"]

#: The four features of Fig. 4(c)-(d).
FIG4_FEATURES: tuple[str, ...] = ("angle_min", "angle_std", "width", "height")


def _usable(arches: pd.DataFrame, features) -> pd.DataFrame:
    missing = [c for c in ("status", "outcome", *features) if c not in arches.columns]
    if missing:
        raise SchemaError(f"arch table: missing column(s) {', '.join(missing)}")
    return arches[(arches["status"] == "ok") & arches["outcome"].isin(["pause", "clog"])]


def _stats(x: np.ndarray):
    x = x[np.isfinite(x)]
    n = x.size
    mean = float(x.mean()) if n else float("nan")
    sem = float(x.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
    return n, mean, sem


def compare_features(arches: pd.DataFrame, *, features=FIG4_FEATURES, pause_bins=4) -> pd.DataFrame:
    """Population means of arch features for pauses and clogs, and for pauses by duration.

    Parameters
    ----------
    arches : pandas.DataFrame
        An arch table with ``status``, ``outcome``, the features and, for the binning,
        ``pause_duration`` (s; see :func:`attach_pause_durations`).
    features : sequence of str
        Feature columns to compare.
    pause_bins : int or sequence of float
        Number of equal-count (quantile) bins of pause duration, or their edges in s.  Pauses with
        no duration are in the pause population but in no bin.

    Returns
    -------
    pandas.DataFrame
        Long form, one row per group and feature: ``group`` ('pause', 'clog' or 'pause_bin'),
        ``bin`` (0, 1, ... for bins, -1 otherwise), ``duration_lo``, ``duration_hi``,
        ``duration_mean`` (s, NaN for the populations), ``feature``, ``n``, ``mean``, ``sem``.

    Examples
    --------
    >>> a = pd.DataFrame({"status": "ok", "outcome": ["pause", "pause", "clog", "clog"],
    ...                   "width": [3.0, 5.0, 2.0, 2.0], "pause_duration": [0.5, 2.0, np.nan, np.nan]})
    >>> t = compare_features(a, features=["width"], pause_bins=2)
    >>> t[["group", "bin", "n", "mean"]].values.tolist()
    [['pause', -1, 2, 4.0], ['clog', -1, 2, 2.0], ['pause_bin', 0, 1, 3.0], ['pause_bin', 1, 1, 5.0]]
    """
    features = list(features)
    a = _usable(arches, features)
    rows = []
    for group in ("pause", "clog"):
        sub = a[a["outcome"] == group]
        for f in features:
            n, mean, sem = _stats(sub[f].to_numpy(float))
            rows.append((group, -1, np.nan, np.nan, np.nan, f, n, mean, sem))
    pauses = a[a["outcome"] == "pause"]
    if "pause_duration" in a.columns:
        dur = pauses["pause_duration"].to_numpy(float)
        known = np.isfinite(dur)
        if np.ndim(pause_bins) == 0:
            k = int(pause_bins)
            if k < 1:
                raise ParameterError(f"parameter 'pause_bins' must be >= 1 or a list of edges, got {pause_bins!r}")
            edges = np.quantile(dur[known], np.linspace(0, 1, k + 1)) if known.any() else np.zeros(0)
        else:
            edges = np.asarray(pause_bins, float)
            if edges.size < 2 or (np.diff(edges) <= 0).any():
                raise ParameterError(f"parameter 'pause_bins' must be increasing edges, got {pause_bins!r}")
        if edges.size >= 2:
            which = np.clip(np.searchsorted(edges, dur, side="right") - 1, 0, edges.size - 2)
            inside = known & (dur >= edges[0]) & (dur <= edges[-1])
            for b in range(edges.size - 1):
                m = inside & (which == b)
                sub = pauses[m]
                dmean = float(dur[m].mean()) if m.any() else float("nan")
                for f in features:
                    n, mean, sem = _stats(sub[f].to_numpy(float))
                    rows.append(("pause_bin", b, float(edges[b]), float(edges[b + 1]), dmean, f, n, mean, sem))
    out = pd.DataFrame(rows, columns=["group", "bin", "duration_lo", "duration_hi", "duration_mean", "feature",
                                      "n", "mean", "sem"])
    out["bin"] = out["bin"].astype(np.int64)
    out["n"] = out["n"].astype(np.int64)
    return out


def contrast_features(arches: pd.DataFrame, *, features=FIG4_FEATURES) -> pd.DataFrame:
    """Clog minus pause difference of each feature's mean, with its standard error and Welch's test.

    Returns
    -------
    pandas.DataFrame
        One row per feature: ``feature, n_pause, n_clog, mean_pause, mean_clog, difference`` (clog
        minus pause), ``se`` (sqrt of the summed squared standard errors), ``t``, ``p_value``
        (Welch's two-sided t test), ``effect_size`` (difference over the pooled std).
    """
    features = list(features)
    a = _usable(arches, features)
    rows = []
    for f in features:
        xp = a.loc[a["outcome"] == "pause", f].to_numpy(float)
        xc = a.loc[a["outcome"] == "clog", f].to_numpy(float)
        xp = xp[np.isfinite(xp)]
        xc = xc[np.isfinite(xc)]
        if xp.size > 1 and xc.size > 1:
            diff = float(xc.mean() - xp.mean())
            se = float(np.sqrt(xp.var(ddof=1) / xp.size + xc.var(ddof=1) / xc.size))
            pooled = float(np.sqrt(0.5 * (xp.var(ddof=1) + xc.var(ddof=1))))
            if se > 0:
                res = stats.ttest_ind(xc, xp, equal_var=False)
                t, p = float(res.statistic), float(res.pvalue)
            else:
                t, p = float("nan"), float("nan")
            eff = diff / pooled if pooled > 0 else float("nan")
        else:
            diff = se = t = p = eff = float("nan")
        rows.append((f, xp.size, xc.size, float(xp.mean()) if xp.size else np.nan,
                     float(xc.mean()) if xc.size else np.nan, diff, se, t, p, eff))
    return pd.DataFrame(rows, columns=["feature", "n_pause", "n_clog", "mean_pause", "mean_clog", "difference", "se",
                                       "t", "p_value", "effect_size"])


def duration_correlation(arches: pd.DataFrame, *, features=FIG4_FEATURES) -> pd.DataFrame:
    """Spearman rank correlation of each feature with pause duration, over the pauses.

    The paper finds the features of pause arches independent of how long the pause lasts (they do
    not drift towards those of clogs); a correlation near zero says so quantitatively.

    Returns
    -------
    pandas.DataFrame
        One row per feature: ``feature, n`` (pauses with a finite feature and duration), ``rho``,
        ``p_value`` (two-sided; NaN for fewer than 3 pauses).

    Examples
    --------
    >>> a = pd.DataFrame({"status": "ok", "outcome": "pause", "width": [1.0, 2.0, 3.0, 4.0],
    ...                   "pause_duration": [0.1, 0.4, 0.2, 0.9]})
    >>> round(float(duration_correlation(a, features=["width"])["rho"].iloc[0]), 6)
    0.8
    """
    features = list(features)
    a = _usable(arches, features)
    if "pause_duration" not in a.columns:
        raise SchemaError("arch table: column 'pause_duration' is needed (see attach_pause_durations)")
    p = a[a["outcome"] == "pause"]
    rows = []
    for f in features:
        x = p[f].to_numpy(float)
        t = p["pause_duration"].to_numpy(float)
        m = np.isfinite(x) & np.isfinite(t)
        if m.sum() >= 3 and np.ptp(x[m]) > 0 and np.ptp(t[m]) > 0:
            res = stats.spearmanr(x[m], t[m])
            rows.append((f, int(m.sum()), float(res.statistic), float(res.pvalue)))
        else:
            rows.append((f, int(m.sum()), float("nan"), float("nan")))
    return pd.DataFrame(rows, columns=["feature", "n", "rho", "p_value"])


def attach_pause_durations(arches: pd.DataFrame, events: pd.DataFrame) -> pd.DataFrame:
    """Fill ``pause_duration`` of an arch table from an event table.

    The arch table must carry ``flow_id`` and ``segment`` (carried over from the snapshots): a
    pause's row gets the ``duration`` (s) of the event-table row with the same ``flow_id`` and
    ``segment`` whose ``kind`` is 'pause'.  Durations already present are kept.

    Returns
    -------
    pandas.DataFrame
        A copy with ``pause_duration`` filled where known.
    """
    for c in ("flow_id", "segment"):
        if c not in arches.columns:
            raise SchemaError(f"arch table: column {c!r} is needed to join pause durations from events "
                              "(carry flow_id and segment in the snapshot table)")
    from ..events import validate_events

    ev = validate_events(events, source="events")
    ev = ev.loc[ev["kind"] == "pause", ["flow_id", "segment", "duration"]]
    out = arches.copy()
    merged = out[["flow_id", "segment"]].merge(ev, on=["flow_id", "segment"], how="left")
    have = out["pause_duration"].to_numpy(float) if "pause_duration" in out.columns else np.full(len(out), np.nan)
    fill = merged["duration"].to_numpy(float)
    out["pause_duration"] = np.where(np.isfinite(have), have, np.where(out["outcome"] == "pause", fill, np.nan))
    return out


#: The paper's sign of clog minus pause for each measure of Fig. 4, and what the text says.  The
#: text gives no sign for the minimum angle; an irregular arch (the paper's pauses) has a lower one.
PAPER_SIGNS: dict[str, tuple[int, str]] = {
    "width": (-1, "pause arches are wider"),
    "height": (-1, "pause arches are taller"),
    "angle_min": (+1, "pause arches are more irregular (a lower minimum angle; the text gives no sign)"),
    "angle_std": (-1, "pause arches have a more variable shape (a larger angle spread)"),
    "size": (-1, "pause arches are larger on average (Fig. 4b, the clog-minus-pause density)"),
}


def paper_comparison(arches: pd.DataFrame, *, level: float = 0.95, density=None) -> pd.DataFrame:
    """One row per measure of Fig. 4: the paper's sign, this data's clog-minus-pause difference and
    its interval, and whether they agree.

    Parameters
    ----------
    arches : pandas.DataFrame
        An arch table with outcomes (:func:`hopperflow.arches.find_arches`).
    level : float
        Confidence level of the intervals (normal approximation of the Welch difference).
    density : ArchDensityMap, optional
        The map whose grid defines the arch size (default ``ArchDensityMap()``).

    Returns
    -------
    pandas.DataFrame
        ``measure, paper_sign`` (-1: clog below pause), ``paper``, ``difference`` (clog minus
        pause; mm or degrees for the features, D^2 for the size), ``ci_lo, ci_hi``, ``n_pause,
        n_clog``, ``verdict``: 'agree' (the interval excludes 0 on the paper's side),
        'disagree' (it excludes 0 on the other side) or 'unresolved'.
    """
    from scipy.stats import norm

    from .density import ArchDensityMap

    z = float(norm.ppf(0.5 + 0.5 * level))
    con = contrast_features(arches, features=FIG4_FEATURES).set_index("feature")
    dm = ArchDensityMap() if density is None else density
    a = arches.copy()
    rows = []
    have_map = all(c in a.columns for c in ("arch_u", "arch_v", "arch_diameter", "outlet_width"))
    if have_map:
        a["size"] = dm.arch_sizes(a)
        size = contrast_features(a, features=("size",)).set_index("feature")
        con = pd.concat([con, size])
    for measure, (sign, text) in PAPER_SIGNS.items():
        if measure not in con.index:
            continue
        r = con.loc[measure]
        d, se = float(r["difference"]), float(r["se"])
        lo, hi = d - z * se, d + z * se
        if not (np.isfinite(lo) and np.isfinite(hi)):
            verdict = "unresolved"
        elif (lo > 0 and sign > 0) or (hi < 0 and sign < 0):
            verdict = "agree"
        elif (lo > 0 and sign < 0) or (hi < 0 and sign > 0):
            verdict = "disagree"
        else:
            verdict = "unresolved"
        rows.append((measure, sign, text, d, lo, hi, int(r["n_pause"]), int(r["n_clog"]), verdict))
    return pd.DataFrame(rows, columns=["measure", "paper_sign", "paper", "difference", "ci_lo", "ci_hi", "n_pause",
                                       "n_clog", "verdict"])
