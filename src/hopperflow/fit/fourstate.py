"""Estimators of the four-state model from an event table: the maximum-likelihood fit and its goodness of fit.

Likelihood (derivation in ``docs/fourstate.md``): every flow segment that ended is a Bernoulli
trial (clog with probability p, pause otherwise); flow and pause durations and flow masses are
exponential, and a right-censored segment contributes its survival function.  The estimators are
therefore closed-form: p = n_clog / (n_clog + n_pause), and each mean is total exposure over the
number of complete segments.

The four-state estimators live in :mod:`hopperflow.fit`, above the model they fit:

* this module: the plain MLE (:func:`fit_fourstate`, :class:`FourStateFit`), the clogging-time
  goodness of fit (:func:`clog_time_gof`) and the one delta method of both fits
  (:func:`delta_method`, :func:`summary_table`);
* :mod:`hopperflow.fit.detection`: the fit corrected for the segmentation's detection limits,
  built on the observed process of :mod:`hopperflow.model.observed`, and :func:`fit_events`, the
  implementation of :meth:`hopperflow.FourStateModel.fit`.

``FourStateModel.fit`` stays a classmethod of the model for convenience, but the model does not
import this package, neither at module level nor inside the method: the package's root
(``hopperflow/__init__.py``) binds the method to :func:`hopperflow.fit.detection.fit_events` by
name (:func:`hopperflow._lazy.bind`), the one place where a lower layer reaches a higher one, at
run time and listed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats

from ..errors import ParameterError, SchemaError
from ..events import validate_events
from ..model.fourstate import FourStateModel

__all__ = ["FourStateFit", "ClogTimeGoodnessOfFit", "fit_fourstate", "clog_time_gof", "delta_method", "summary_table",
           "PARAMETERS", "DERIVED"]

#: The four parameters of :class:`FourStateModel`, in the order of a covariance matrix.
PARAMETERS = ("p", "tau_f", "tau_p", "m_f")
#: The derived numbers that :func:`summary_table` reports with delta-method errors.
DERIVED = ("mean_pauses", "mean_mass", "tau_plus", "tau_minus", "c", "mean_clog_time")


@dataclass(frozen=True)
class ClogTimeGoodnessOfFit:
    """The four-state (double-exponential) prediction of the clogging time against a single exponential.

    The double exponential uses the fitted (p, tau_f, tau_p) with no further fitting; the single
    exponential is fitted to the clogging times themselves (its MLE).  Log-likelihoods include
    censored flows through the survival function; the Kolmogorov-Smirnov statistics use complete
    flows only (their p-values are approximate because the parameters come from the same data).

    Attributes
    ----------
    n_flows : int
        Flows used (complete and censored).
    loglik_double, loglik_single : float
        Log-likelihoods of the clogging times (log 1/s units).
    aic_double, aic_single : float
        Akaike information criteria (3 and 1 parameters).
    ks_double, ks_single : float
        Kolmogorov-Smirnov distances on complete flows.
    ks_pvalue_double, ks_pvalue_single : float
        Their (approximate) p-values.
    exponential_mean : float
        The fitted single-exponential mean, s.
    preferred : str
        ``'double-exponential'`` or ``'exponential'``, by AIC.
    """

    n_flows: int
    loglik_double: float
    loglik_single: float
    aic_double: float
    aic_single: float
    ks_double: float
    ks_single: float
    ks_pvalue_double: float
    ks_pvalue_single: float
    exponential_mean: float
    preferred: str


@dataclass(frozen=True)
class FourStateFit:
    """Result of :meth:`FourStateModel.fit`.

    Attributes
    ----------
    p, tau_f, tau_p, m_f : float
        Maximum-likelihood estimates (-, s, s, m_L).  ``tau_p`` is NaN when the table has no
        complete pause.
    stderr : dict
        Standard errors of the four estimates (asymptotic: sqrt(p(1-p)/n), mean/sqrt(n)).
    n_flows : int
        Number of flows.
    n_censored_flows : int
        Flows whose last segment is censored.
    n_flow_segments, n_complete_flow_segments : int
        Flow segments, and those that ended by themselves.
    n_pauses, n_complete_pauses : int
        Pause segments, and those that ended by themselves.
    n_clogs : int
        Permanent clogs (complete flows).
    gof : ClogTimeGoodnessOfFit
        The clogging-time comparison of Fig. 2(d).
    """

    p: float
    tau_f: float
    tau_p: float
    m_f: float
    stderr: dict
    n_flows: int
    n_censored_flows: int
    n_flow_segments: int
    n_complete_flow_segments: int
    n_pauses: int
    n_complete_pauses: int
    n_clogs: int
    gof: ClogTimeGoodnessOfFit | None = field(default=None, repr=False)

    @property
    def model(self) -> FourStateModel:
        """The fitted :class:`FourStateModel`.

        When no pause was observed and p = 1, tau_p enters no prediction; it is then set to tau_f.
        """
        tau_p = self.tau_p
        if not math.isfinite(tau_p):
            if self.p < 1.0:
                raise ParameterError("tau_p cannot be estimated: the events contain no complete pause")
            tau_p = self.tau_f
        return FourStateModel(self.p, self.tau_f, tau_p, self.m_f)

    def ci(self, level: float = 0.95) -> dict[str, tuple[float, float]]:
        """Confidence intervals of the four estimates.

        p: Wilson score interval; tau_f, tau_p, m_f: the chi-square interval of an exponential
        mean, 2 S / chi2_{2d}, with S the total exposure and d the number of complete segments.
        """
        if not 0 < level < 1:
            raise ParameterError(f"parameter 'level' must be in (0, 1), got {level!r}")
        z = stats.norm.isf((1 - level) / 2)
        n = self.n_clogs + self.n_pauses  # Bernoulli trials: flow segments that ended
        out = {}
        from ..summary import wilson_interval

        out["p"] = wilson_interval(self.p * n, n, z)
        for name, d in (("tau_f", self.n_complete_flow_segments), ("tau_p", self.n_complete_pauses),
                        ("m_f", self.n_complete_flow_segments)):
            est = getattr(self, name)
            if d > 0 and math.isfinite(est) and est > 0:
                total = est * d
                lo = 2 * total / stats.chi2.isf((1 - level) / 2, 2 * d)
                hi = 2 * total / stats.chi2.ppf((1 - level) / 2, 2 * d)
                out[name] = (lo, hi)
            else:
                out[name] = (math.nan, math.nan)
        return out

    def summary(self, level: float = 0.95) -> pd.DataFrame:
        """Estimates, standard errors and intervals of the four parameters and the derived numbers.

        Derived quantities (mean_pauses, mean_mass, tau_plus, tau_minus, c, mean_clog_time) get
        delta-method standard errors (the four estimators are independent) and normal intervals.

        Returns
        -------
        pandas.DataFrame
            Indexed by quantity, columns ``estimate, stderr, ci_lo, ci_hi``.
        """
        return summary_table(self, np.diag([self.stderr[k] ** 2 for k in PARAMETERS]), level)


def delta_method(model: FourStateModel, name: str, cov) -> tuple[float, float]:
    """A derived number of the model and its delta-method standard error.

    Parameters
    ----------
    model : FourStateModel
        The fitted model.
    name : str
        One of :data:`DERIVED` (any numeric property of :class:`FourStateModel`).
    cov : array_like, shape (4, 4)
        Covariance of the estimates of (p, tau_f, tau_p, m_f) (-, s, s, m_L); a parameter whose
        variance is zero or not finite is held fixed.

    Returns
    -------
    (value, stderr)
        The gradient is a central difference with the relative step 1e-6 (p's upper point at most 1).

    Examples
    --------
    >>> m = FourStateModel(0.5, 1.0, 1.0, 10.0)
    >>> value, se = delta_method(m, "mean_mass", np.diag([0.01 ** 2, 0, 0, 0.5 ** 2]))
    >>> round(value, 6), round(se, 4)  # <M> = m_f / p: se^2 = (m_f/p^2 0.01)^2 + (0.5/p)^2
    (20.0, 1.077)
    """
    cov = np.asarray(cov, dtype=float)
    x = np.array([getattr(model, k) for k in PARAMETERS])
    var = np.diag(cov)
    free = np.flatnonzero(np.isfinite(var) & (var != 0))
    grad = np.zeros(free.size)
    for j, i in enumerate(free):
        h = 1e-6 * max(abs(x[i]), 1e-12)
        lo, hi = x.copy(), x.copy()
        lo[i] -= h
        hi[i] = min(hi[i] + h, 1.0) if i == 0 else hi[i] + h
        grad[j] = (getattr(FourStateModel(*hi), name) - getattr(FourStateModel(*lo), name)) / (hi[i] - lo[i])
    return getattr(model, name), float(math.sqrt(max(grad @ cov[np.ix_(free, free)] @ grad, 0.0)))


def summary_table(fit, cov, level: float = 0.95) -> pd.DataFrame:
    """The summary of a four-state fit: its parameters, and the derived numbers by :func:`delta_method`.

    Parameters
    ----------
    fit : FourStateFit or CorrectedFourStateFit
        A fit with ``p, tau_f, tau_p, m_f``, ``stderr``, ``ci(level)`` and ``model``.
    cov : array_like, shape (4, 4)
        Covariance of its four estimates.
    level : float
        Confidence level of the intervals (normal intervals for the derived numbers).

    Returns
    -------
    pandas.DataFrame
        Indexed by quantity, columns ``estimate, stderr, ci_lo, ci_hi``; the derived numbers are NaN
        when the fit has no model (no complete pause and p < 1).
    """
    ci = fit.ci(level)
    z = stats.norm.isf((1 - level) / 2)
    rows = {name: (getattr(fit, name), fit.stderr[name], *ci[name]) for name in PARAMETERS}
    try:
        model = fit.model
    except ParameterError:
        model = None
    for name in DERIVED:
        if model is None:
            rows[name] = (math.nan,) * 4
            continue
        value, se = delta_method(model, name, cov)
        rows[name] = (value, se, value - z * se, value + z * se)
    return pd.DataFrame.from_dict(rows, orient="index", columns=["estimate", "stderr", "ci_lo", "ci_hi"])


def fit_fourstate(events: pd.DataFrame, *, source: str = "events") -> FourStateFit:
    """Fit (p, tau_f, tau_p, m_f) by maximum likelihood; see :meth:`FourStateModel.fit`."""
    df = validate_events(events, source=source)
    if len(df) == 0:
        raise SchemaError(f"{source}: the event table is empty; nothing to fit")
    fid = df["flow_id"].to_numpy()
    is_flow = (df["kind"] == "flow").to_numpy()
    cens = df["censored"].to_numpy()
    dur = df["duration"].to_numpy()
    mass = df["mass"].to_numpy()
    last = np.ones(len(df), bool)
    last[:-1] = fid[1:] != fid[:-1]

    n_flow_seg = int(is_flow.sum())
    complete_flow = is_flow & ~cens
    d_f = int(complete_flow.sum())
    n_clog = int((complete_flow & last).sum())
    is_pause = ~is_flow
    n_pause = int(is_pause.sum())  # every pause row means the flow segment before it ended in a pause
    d_p = int((is_pause & ~cens).sum())
    trials = n_clog + n_pause
    if trials == 0:
        raise SchemaError(f"{source}: no flow segment ends (every flow is censored); p cannot be estimated")
    if d_f == 0:
        raise SchemaError(f"{source}: no complete flow segment; tau_f and m_f cannot be estimated")
    p = n_clog / trials
    if p == 0.0:
        raise SchemaError(f"{source}: no flow ends in a clog (p would be 0); the four-state model needs p > 0")
    tau_f = dur[is_flow].sum() / d_f
    m_f = mass[is_flow].sum() / d_f
    if not m_f > 0:
        raise SchemaError(f"{source}: the mean flow-segment mass is not positive ({m_f!r} m_L)")
    if not tau_f > 0:
        raise SchemaError(f"{source}: the mean flow-segment duration is not positive")
    tau_p = dur[is_pause].sum() / d_p if d_p > 0 else math.nan
    stderr = {
        "p": float(math.sqrt(p * (1 - p) / trials)),
        "tau_f": float(tau_f / math.sqrt(d_f)),
        "tau_p": float(tau_p / math.sqrt(d_p)) if d_p > 0 else math.nan,
        "m_f": float(m_f / math.sqrt(d_f)),
    }
    n_flows = int(len(np.unique(fid)))
    n_cens_flows = int((cens & last).sum())
    fit = FourStateFit(p=p, tau_f=float(tau_f), tau_p=float(tau_p), m_f=float(m_f), stderr=stderr,
                       n_flows=n_flows, n_censored_flows=n_cens_flows, n_flow_segments=n_flow_seg,
                       n_complete_flow_segments=d_f, n_pauses=n_pause, n_complete_pauses=d_p,
                       n_clogs=n_clog)
    try:
        model = fit.model
    except ParameterError:
        return fit
    starts = np.flatnonzero(np.r_[True, fid[1:] != fid[:-1]])
    totals = np.add.reduceat(dur, starts)
    flow_cens = cens[last]
    gof = clog_time_gof(model, totals[~flow_cens], totals[flow_cens])
    return FourStateFit(**{**fit.__dict__, "gof": gof})


def clog_time_gof(model: FourStateModel, complete: np.ndarray, censored: np.ndarray | None = None) -> ClogTimeGoodnessOfFit:
    """Compare the model's clogging-time law with a fitted single exponential.

    Parameters
    ----------
    model : FourStateModel
        The prediction (not refitted).
    complete : array_like
        Clogging times of flows that clogged, s.
    censored : array_like, optional
        Observation times of flows cut off before clogging, s.
    """
    complete = np.asarray(complete, float)
    censored = np.zeros(0) if censored is None else np.asarray(censored, float)
    n = complete.size
    if n == 0:
        raise SchemaError("no complete flow: the clogging-time distribution cannot be tested")
    with np.errstate(divide="ignore"):
        ll_d = float(np.sum(np.log(model.clog_time_pdf(complete))) + np.sum(np.log(model.clog_time_sf(censored))))
    mean_e = (complete.sum() + censored.sum()) / n
    ll_s = float(-n * math.log(mean_e) - (complete.sum() + censored.sum()) / mean_e)
    ks_d = stats.kstest(complete, model.clog_time_cdf)
    ks_s = stats.kstest(complete, stats.expon(scale=mean_e).cdf)
    aic_d, aic_s = 2 * 3 - 2 * ll_d, 2 * 1 - 2 * ll_s
    return ClogTimeGoodnessOfFit(
        n_flows=int(n + censored.size), loglik_double=ll_d, loglik_single=ll_s, aic_double=aic_d,
        aic_single=aic_s, ks_double=float(ks_d.statistic), ks_single=float(ks_s.statistic),
        ks_pvalue_double=float(ks_d.pvalue), ks_pvalue_single=float(ks_s.pvalue),
        exponential_mean=float(mean_e), preferred="double-exponential" if aic_d < aic_s else "exponential",
    )
