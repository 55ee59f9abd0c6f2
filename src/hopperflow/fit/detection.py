"""The four-state fit that knows the segmentation's detection limits.

A laboratory does not see the four-state process itself but its segmentation
(:class:`hopperflow.Segmentation`): a pause shorter than ``min_pause`` is merged into the flows on
either side, a restart that passes less than ``min_flow_mass`` is merged into the pause, a
zero-flow interval of ``end_quiet`` is the clog, and the five-frame flow rate W moves every
boundary by a couple of frames.  The segmented process is a renewal process whose laws follow from
the four-state parameters; this module writes them down (:func:`observed_process`) and fits
(p, tau_F, tau_P, m_F) to a segmented event table with them (:func:`fit_corrected`).  The
derivation, its approximations and the check against simulation are in ``docs/fourstate.md``
("Detection limits").

The observed process, in brief (h = 1 - exp(-m_min / m_F) is the chance that a restart is too
small to count, u = (1 - p) h):

* every stop of a counted flow starts a zero-flow *run*: K = k pauses separated by k - 1 small
  restarts, with probability u^(k-1) (1 - p)(1 - h) of ending in a counted restart, and
  p / (1 - u) of ending in the clog; its true length is L = Gamma(k, tau_P) + (k - 1) s_bar
  (s_bar: mean duration of a small restart);
* the window shortens a run by 2 b (b: shift of one boundary, :func:`window_shift`); a run with
  L < l_H = (frames_min_pause - 1/2)/fps + 2 b is *hidden* (the flow goes on), one with
  L >= l_E = (frames_end_quiet - 1/2)/fps is seen as the clog (the end rule's clock runs on M,
  not on W, so the window does not shorten it), the rest are pauses of duration L - 2 b;
* an observed flow is a counted flow followed by a geometric number J of (hidden run, counted
  flow) pairs, P(J = j) = pi_H^j (1 - pi_H); it ends in a clog with probability
  pi_C / (1 - pi_H), independently of its length.

The fit maximises the likelihood of the observed stops (clog / pause with its duration's exact
density / censored pause with its survival) times exponential working laws for the observed flow
durations and masses whose means are the exact means of the observed process; the standard errors
are the sandwich (Godambe) errors from the numerical Hessian, clustered by flow.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import optimize, special, stats

from ..errors import ConvergenceError, ParameterError, SchemaError
from ..segmentation import Segmentation, event_definition_from_dict

__all__ = ["window_shift", "ObservedProcess", "observed_process", "CorrectedFourStateFit", "fit_corrected",
           "resolve_fit_segmentation", "fourstate_mass_series"]

_BASE = ("p", "tau_f", "tau_p", "m_f")
_DERIVED = ("mean_pauses", "mean_mass", "tau_plus", "tau_minus", "c", "mean_clog_time")
# Runs with more pauses than this (chained by small restarts) are left out when their weight is
# below _K_TAIL of the first term.
_K_MAX = 60
_K_TAIL = 1e-14


# ============================================================================================
# the observed process
# ============================================================================================
def _eps_star(rate: float, w_zero: float) -> float:
    """Fraction of a frame (0..4) of flow in the five-frame window at which W reaches w_zero.

    For a flow at the constant rate w that stops at t_e, the window of frame k = t_e + 2 - e holds
    e frames of flow in its outer pair and max(0, e - 1) (at most 2) in its inner pair, so
    W = w (2 min(e, 4) + clip(e - 1, 0, 2)) / 10; this inverts it at W = w_zero.
    """
    r = w_zero / rate if rate > 0 else math.inf
    if r <= 0.2:
        return 5.0 * r
    if r <= 0.8:
        return (10.0 * r + 1.0) / 3.0
    if r < 1.0:
        return 5.0 * r - 1.0
    return 4.0


def window_shift(segmentation: Segmentation, flow_rate: float) -> float:
    """Shift b of one flow/zero-flow boundary by the five-frame window, s.

    A flow at the constant rate ``flow_rate`` (m_L/s) that stops at t_e has its first zero-flow
    frame at t_e + (2 - e*) frames, e* = :func:`_eps_star`; a restart at t_s has its first flowing
    frame at t_s - (2 - e*) frames.  So every observed flow is longer than the true one by b at
    each end that borders a zero-flow run, and every run shorter by 2 b:
    b = (2 - e*) / fps (1.78 frames = 13.7 ms for w = 90 m_L/s, w_zero = 4 m_L/s at 130 fps).
    A flow that slows down before it stops (the Langevin model, the experiment) has a smaller b.

    Examples
    --------
    >>> round(window_shift(Segmentation(), 90.0) * 130, 3)
    1.778
    """
    return (2.0 - _eps_star(float(flow_rate), segmentation.w_zero)) / segmentation.fps


@dataclass(frozen=True)
class ObservedProcess:
    """What the segmentation makes of a four-state process (see :func:`observed_process`).

    Attributes
    ----------
    p, tau_f, tau_p, m_f : float
        The statistics the uncorrected fit (:meth:`FourStateModel.fit` without ``segmentation``)
        converges to on the segmented events: observed clogs / observed stops, mean observed flow
        duration (s), mean observed pause (s), mean observed flow mass (m_L).
    hidden_pause : float
        pi_H: probability that the stop of a counted flow is followed by a zero-flow run too short
        to be a pause (the flow goes on).
    small_restart : float
        h: probability that a restart passes less than ``min_flow_mass`` (merged into the pause).
    clog : float
        pi_C: probability that such a stop is seen as the clog (true clog, possibly after hidden
        restarts, or a run of ``end_quiet``).
    long_pause_clog : float
        The part of ``clog`` that is a run of ``end_quiet`` ending in a restart (not a clog).
    window_shift : float
        b, s (:func:`window_shift`).
    mean_flow_first, mean_flow_after : float
        Mean observed duration of a flow's first segment and of a segment after a pause, s.
    mean_mass_first, mean_mass_after : float
        The same for masses, m_L.
    """

    p: float
    tau_f: float
    tau_p: float
    m_f: float
    hidden_pause: float
    small_restart: float
    clog: float
    long_pause_clog: float
    window_shift: float
    mean_flow_first: float
    mean_flow_after: float
    mean_mass_first: float
    mean_mass_after: float


class _Process:
    """The observed-process quantities at one parameter point (private; vectorised pieces)."""

    def __init__(self, p, tau_f, tau_p, m_f, seg: Segmentation, b_override=None):
        self.p, self.tau_f, self.tau_p, self.m_f = p, tau_f, tau_p, m_f
        fps = seg.fps
        w = m_f / tau_f
        self.b = window_shift(seg, w) if b_override is None else float(b_override)
        m_min = seg.min_flow_mass
        h = -math.expm1(-m_min / m_f)
        self.h = h
        if h > 0:
            mbar_s = m_f - m_min * math.exp(-m_min / m_f) / h  # mean mass of a small restart
        else:
            mbar_s = 0.0
        self.mbar_s = max(mbar_s, 0.0)
        self.sbar = self.mbar_s / w  # its mean duration
        self.s_min = m_min / w  # the duration of the mass threshold
        u = (1.0 - p) * h
        self.u = u
        if u > 0:
            kmax = int(min(_K_MAX, max(1, math.ceil(math.log(_K_TAIL) / math.log(u)) + 1)))
        else:
            kmax = 1
        k = np.arange(1, kmax + 1, dtype=float)
        self.k = k
        self.wk = (1.0 - p) * (1.0 - h) * u ** (k - 1)  # run of k pauses ending in a counted restart
        self.shift_k = (k - 1) * self.sbar
        self.p_chain = p / (1.0 - u)  # run ending in the true clog
        self.l_h = (seg.frames_min_pause - 0.5) / fps + 2 * self.b
        self.l_e = (seg.frames_end_quiet - 0.5) / fps  # the end rule's clock runs on M: no window shift
        self.half = 0.5 / fps
        G_h = self._G(self.k, self.l_h)
        G_e = self._G(self.k, self.l_e)
        self.pi_h = float(self.wk @ G_h)
        self.pi_e = float(self.wk @ (1.0 - G_e))
        self.pi_c = self.p_chain + self.pi_e
        self.pi_p = max(float(self.wk @ (G_e - G_h)), 0.0)
        # hidden runs: mean length and mean mass
        if self.pi_h > 0:
            x = self._x(self.l_h)
            part_mean = self.k * tau_p * special.gammainc(self.k + 1, x / tau_p) + self.shift_k * G_h
            self.l_hidden = float(self.wk @ part_mean) / self.pi_h
            self.m_hidden = float(self.wk @ ((self.k - 1) * G_h)) * self.mbar_s / self.pi_h
        else:
            self.l_hidden = 0.0
            self.m_hidden = 0.0
        self.ej = self.pi_h / (1.0 - self.pi_h)
        add_d = self.ej * (self.l_hidden + self.s_min + tau_f)
        add_m = self.ej * (self.m_hidden + m_min + m_f)
        self.mu_d_first = tau_f + self.b + self.half + add_d
        self.mu_d_after = self.s_min + tau_f + 2 * self.b + add_d
        self.mu_m_first = m_f + add_m
        self.mu_m_after = m_min + m_f + add_m

    def _x(self, limit):
        return np.maximum(limit - self.shift_k, 0.0)

    def _G(self, k, limit):
        return special.gammainc(k, self._x(limit) / self.tau_p)

    def log_pause_density(self, z):
        """log density of an observed (complete) pause of duration z, joint with 'not hidden'."""
        lz = z[:, None] + 2 * self.b - self.shift_k[None, :]
        k = self.k[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            log_terms = ((k - 1) * np.log(np.maximum(lz, 1e-300)) - lz / self.tau_p
                         + (np.log(self.wk) - self.k * math.log(self.tau_p) - special.gammaln(self.k))[None, :])
        dens = np.where(lz > 0, np.exp(log_terms), 0.0).sum(axis=1)
        with np.errstate(divide="ignore"):
            return np.log(dens)

    def log_run_survival(self, z):
        """log P(the run after a stop is seen for at least z), z >= min_pause (censored pauses)."""
        lz = z[:, None] + 2 * self.b - self.shift_k[None, :]
        sf = special.gammaincc(self.k[None, :], np.maximum(lz, 0.0) / self.tau_p)
        return np.log(self.p_chain + sf @ self.wk)

    def mean_observed_pause(self):
        if self.pi_p <= 0:
            return math.nan
        xh, xe = self._x(self.l_h), self._x(self.l_e)
        k, tp = self.k, self.tau_p
        first = k * tp * (special.gammainc(k + 1, xe / tp) - special.gammainc(k + 1, xh / tp))
        mass = special.gammainc(k, xe / tp) - special.gammainc(k, xh / tp)
        return float(self.wk @ (first + (self.shift_k - 2 * self.b) * mass)) / self.pi_p


def observed_process(model, segmentation: Segmentation, *, window: float | None = None) -> ObservedProcess:
    """What a segmentation makes of a four-state process: the statistics it reports, and why.

    Parameters
    ----------
    model : FourStateModel
        The true process (p, tau_f s, tau_p s, m_f m_L; mass ejected at the rate m_f / tau_f).
    segmentation : Segmentation
        The event definition.
    window : float, optional
        The boundary shift b, s (default :func:`window_shift` at the model's flow rate).

    Returns
    -------
    ObservedProcess
        Its ``p, tau_f, tau_p, m_f`` are what the uncorrected fit of the segmented events
        converges to.

    Examples
    --------
    >>> from hopperflow import FourStateModel
    >>> o = observed_process(FourStateModel(0.595, 0.77, 1.26, 69.4), Segmentation())
    >>> round(o.p, 3), round(o.tau_f, 3), round(o.m_f, 1)
    (0.636, 0.836, 73.2)
    """
    seg = _as_segmentation(segmentation)
    pr = _Process(model.p, model.tau_f, model.tau_p, model.m_f, seg, window)
    q = pr.pi_c / (1.0 - pr.pi_h)
    n_after = (1.0 - q) / q  # observed pauses (flows after a pause) per flow
    return ObservedProcess(
        p=q, tau_f=(pr.mu_d_first + n_after * pr.mu_d_after) / (1 + n_after), tau_p=pr.mean_observed_pause(),
        m_f=(pr.mu_m_first + n_after * pr.mu_m_after) / (1 + n_after), hidden_pause=pr.pi_h,
        small_restart=pr.h, clog=pr.pi_c, long_pause_clog=pr.pi_e, window_shift=pr.b,
        mean_flow_first=pr.mu_d_first, mean_flow_after=pr.mu_d_after, mean_mass_first=pr.mu_m_first,
        mean_mass_after=pr.mu_m_after)


# ============================================================================================
# the fit
# ============================================================================================
def _as_segmentation(segmentation) -> Segmentation:
    if isinstance(segmentation, dict):
        segmentation = event_definition_from_dict(segmentation)
    if not isinstance(segmentation, Segmentation):
        raise ParameterError("parameter 'segmentation' must be a Segmentation (the laboratory's event definition; "
                             f"the detection-limit correction does not apply to {type(segmentation).__name__})")
    return segmentation


def resolve_fit_segmentation(events: pd.DataFrame, segmentation) -> Segmentation:
    """The Segmentation a corrected fit uses: the given one, or the table's with ``'recorded'``."""
    if isinstance(segmentation, str):
        if segmentation != "recorded":
            raise ParameterError(f"parameter 'segmentation' must be a Segmentation or 'recorded', got {segmentation!r}")
        from ..events import event_definition

        d = event_definition(events)
        if d is None:
            raise ParameterError("segmentation='recorded': the event table records no event definition; give the "
                                 "Segmentation it was made with")
        segmentation = d
    return _as_segmentation(segmentation)


@dataclass
class _Data:
    flow_index: np.ndarray  # per flow row
    first: np.ndarray  # bool per flow row
    cens: np.ndarray
    dur: np.ndarray
    mass: np.ndarray
    clog_idx: np.ndarray  # flow index of each observed clog
    pause_idx: np.ndarray
    pause_z: np.ndarray
    cpause_idx: np.ndarray
    cpause_z: np.ndarray
    n_flows: int


def _data(df: pd.DataFrame, seg: Segmentation, source: str) -> _Data:
    fid = df["flow_id"].to_numpy()
    _, index = np.unique(fid, return_inverse=True)
    is_flow = (df["kind"] == "flow").to_numpy()
    cens = df["censored"].to_numpy(bool)
    dur = df["duration"].to_numpy(float)
    mass = df["mass"].to_numpy(float)
    seg_no = df["segment"].to_numpy()
    last = np.ones(len(df), bool)
    last[:-1] = fid[1:] != fid[:-1]
    pause = ~is_flow
    cp = pause & cens
    z = dur[pause & ~cens]
    tol = 0.5 / seg.fps
    if z.size and z.min() < seg.frames_min_pause / seg.fps - tol:
        raise SchemaError(f"{source}: a pause of {z.min():.4g} s is shorter than min_pause ({seg.min_pause:g} s): "
                          f"the table was not made with {seg.name}")
    if z.size and z.max() >= seg.frames_end_quiet / seg.fps - tol:
        raise SchemaError(f"{source}: a pause of {z.max():.4g} s lasts end_quiet ({seg.end_quiet:g} s) or longer: "
                          f"the table was not made with {seg.name}")
    return _Data(flow_index=index[is_flow], first=(seg_no == 0)[is_flow], cens=cens[is_flow], dur=dur[is_flow],
                 mass=mass[is_flow], clog_idx=index[is_flow & last & ~cens], pause_idx=index[pause & ~cens],
                 pause_z=z, cpause_idx=index[cp], cpause_z=dur[cp], n_flows=int(index.max()) + 1 if len(df) else 0)


def _unpack(eta):
    return special.expit(eta[0]), math.exp(eta[1]), math.exp(eta[2]), math.exp(eta[3])


def _per_flow_loglik(eta, data: _Data, seg: Segmentation, window) -> np.ndarray:
    p, tau_f, tau_p, m_f = _unpack(eta)
    if not (0 < p < 1):
        return np.full(data.n_flows, -np.inf)
    pr = _Process(p, tau_f, tau_p, m_f, seg, window)
    if not (pr.pi_h < 1 and pr.pi_c > 0):
        return np.full(data.n_flows, -np.inf)
    n = data.n_flows
    out = np.zeros(n)
    # flows: exponential working laws with the exact observed means
    mu_d = np.where(data.first, pr.mu_d_first, pr.mu_d_after)
    mu_m = np.where(data.first, pr.mu_m_first, pr.mu_m_after)
    complete = ~data.cens
    lf = -data.dur / mu_d - data.mass / mu_m - complete * (np.log(mu_d) + np.log(mu_m))
    out += np.bincount(data.flow_index, lf, minlength=n)
    # stops of observed flows: clog, pause of duration z, censored pause
    log_norm = math.log1p(-pr.pi_h)
    if data.clog_idx.size:
        out += np.bincount(data.clog_idx, minlength=n) * (math.log(pr.pi_c) - log_norm)
    if data.pause_idx.size:
        out += np.bincount(data.pause_idx, pr.log_pause_density(data.pause_z) - log_norm, minlength=n)
    if data.cpause_idx.size:
        out += np.bincount(data.cpause_idx, pr.log_run_survival(data.cpause_z) - log_norm, minlength=n)
    return out


@dataclass(frozen=True)
class CorrectedFourStateFit:
    """Result of :meth:`FourStateModel.fit` with a ``segmentation``: the detection-limit corrected MLE.

    Attributes
    ----------
    p, tau_f, tau_p, m_f : float
        Estimates of the four-state parameters of the process behind the segmented events
        (-, s, s, m_L).
    stderr : dict
        Standard errors (sandwich: the numerical Hessian of the log-likelihood with the spread of
        the per-flow scores; the working likelihood treats durations and masses as independent).
    stderr_information : dict
        The errors from the observed information alone (H^-1), for comparison.
    cov : numpy.ndarray
        Covariance of (p, tau_f, tau_p, m_f) (sandwich).
    segmentation : Segmentation
        The event definition the correction used.
    segmented : FourStateFit
        The uncorrected fit of the same table.
    observed : ObservedProcess
        The segmented process the estimates imply (its p, tau_f, tau_p, m_f should be close to
        ``segmented``'s).
    loglik : float
        The maximised log-likelihood.
    n_flows, n_censored_flows, n_flow_segments, n_pauses, n_clogs : int
        Counts of the table.
    """

    p: float
    tau_f: float
    tau_p: float
    m_f: float
    stderr: dict
    stderr_information: dict
    cov: np.ndarray = field(repr=False)
    segmentation: Segmentation = field(repr=False)
    segmented: object = field(repr=False)
    observed: ObservedProcess = field(repr=False)
    loglik: float = math.nan
    n_flows: int = 0
    n_censored_flows: int = 0
    n_flow_segments: int = 0
    n_pauses: int = 0
    n_clogs: int = 0
    window: float | None = field(default=None, repr=False)
    gof: object = field(default=None, repr=False)

    #: This fit corrects for the segmentation's detection limits.
    corrected = True

    @property
    def model(self):
        """The fitted :class:`FourStateModel`."""
        from ..model.fourstate import FourStateModel

        return FourStateModel(self.p, self.tau_f, self.tau_p, self.m_f)

    def _eta_se(self) -> dict:
        return {"p": self.stderr["p"] / (self.p * (1 - self.p)),
                **{k: self.stderr[k] / getattr(self, k) for k in ("tau_f", "tau_p", "m_f")}}

    def ci(self, level: float = 0.95) -> dict[str, tuple[float, float]]:
        """Confidence intervals: normal on the logit (p) and log (tau_f, tau_p, m_f) scales.

        These are the delta-method intervals of the scale on which the fit is done; like the
        Wilson and chi-square intervals of the uncorrected fit they stay inside (0, 1) and (0, inf).
        """
        if not 0 < level < 1:
            raise ParameterError(f"parameter 'level' must be in (0, 1), got {level!r}")
        z = stats.norm.isf((1 - level) / 2)
        se = self._eta_se()
        lo_p = special.expit(special.logit(self.p) - z * se["p"])
        hi_p = special.expit(special.logit(self.p) + z * se["p"])
        out = {"p": (float(lo_p), float(hi_p))}
        for k in ("tau_f", "tau_p", "m_f"):
            v = getattr(self, k)
            out[k] = (float(v * math.exp(-z * se[k])), float(v * math.exp(z * se[k])))
        return out

    def summary(self, level: float = 0.95) -> pd.DataFrame:
        """Estimates, standard errors and intervals of the four parameters and the derived numbers.

        Derived quantities get delta-method errors with the full covariance ``cov`` and normal
        intervals.
        """
        from ..model.fourstate import FourStateModel

        ci = self.ci(level)
        z = stats.norm.isf((1 - level) / 2)
        rows = {name: (getattr(self, name), self.stderr[name], *ci[name]) for name in _BASE}
        x = np.array([getattr(self, k) for k in _BASE])
        for name in _DERIVED:
            value = getattr(self.model, name)
            grad = np.zeros(4)
            for i in range(4):
                h = 1e-6 * abs(x[i])
                lo, hi = x.copy(), x.copy()
                lo[i] -= h
                hi[i] = min(hi[i] + h, 1.0) if i == 0 else hi[i] + h
                grad[i] = (getattr(FourStateModel(*hi), name) - getattr(FourStateModel(*lo), name)) / (hi[i] - lo[i])
            se = float(math.sqrt(max(grad @ self.cov @ grad, 0.0)))
            rows[name] = (value, se, value - z * se, value + z * se)
        return pd.DataFrame.from_dict(rows, orient="index", columns=["estimate", "stderr", "ci_lo", "ci_hi"])

    def as_dict(self, level: float = 0.95) -> dict:
        """JSON-ready: each parameter with ``estimate, stderr, ci``, plus what the segmentation hides."""
        ci = self.ci(level)
        out = {name: {"estimate": float(getattr(self, name)), "stderr": float(self.stderr[name]),
                      "ci": [float(v) for v in ci[name]]} for name in _BASE}
        o = self.observed
        out["detection"] = {
            "segmentation": self.segmentation.name,
            "hidden_short_pauses": o.hidden_pause, "hidden_small_restarts": o.small_restart,
            "long_pauses_seen_as_clogs": o.long_pause_clog, "window_shift_s": o.window_shift,
            "stderr_kind": "sandwich (numerical Hessian, per-flow scores)",
        }
        return out


def _numeric_hessian(f, x, h):
    n = x.size
    H = np.zeros((n, n))
    f0 = f(x)
    for i in range(n):
        ei = np.zeros(n)
        ei[i] = h
        H[i, i] = (f(x + ei) - 2 * f0 + f(x - ei)) / h**2
        for j in range(i):
            ej = np.zeros(n)
            ej[j] = h
            H[i, j] = H[j, i] = (f(x + ei + ej) - f(x + ei - ej) - f(x - ei + ej) + f(x - ei - ej)) / (4 * h * h)
    return H


def _numeric_gradient(f, x, h):
    g = np.zeros(x.size)
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = h
        g[i] = (f(x + e) - f(x - e)) / (2 * h)
    return g


def fit_corrected(events: pd.DataFrame, segmentation, *, source: str = "events",
                  window: float | None = None) -> CorrectedFourStateFit:
    """MLE of (p, tau_f, tau_p, m_f) from a segmented event table, with the detection limits.

    Parameters
    ----------
    events : pandas.DataFrame
        An event table made with ``segmentation`` (pauses must lie in [min_pause, end_quiet)).
    segmentation : Segmentation, dict or 'recorded'
        The event definition (``'recorded'``: the table's own, :func:`hopperflow.event_definition`).
    source : str
        Name of the table in error messages.
    window : float, optional
        Boundary shift b of the five-frame window, s (default :func:`window_shift` at the fitted
        flow rate m_f / tau_f, exact for a constant flow rate).

    Returns
    -------
    CorrectedFourStateFit

    Examples
    --------
    >>> from hopperflow import FourStateModel, segment
    >>> truth = FourStateModel(0.595, 0.77, 1.26, 69.4)
    >>> mass, offsets = fourstate_mass_series(truth, 3000, seed=5)
    >>> fit = FourStateModel.fit(segment(mass, offsets=offsets), segmentation="recorded")
    >>> abs(fit.p - 0.595) < 4 * fit.stderr["p"], abs(fit.segmented.p - 0.595) > 4 * fit.stderr["p"]
    (True, True)
    """
    from ..events import validate_events
    from ..model.fourstate_fit import fit_fourstate

    seg = resolve_fit_segmentation(events, segmentation)
    df = validate_events(events, source=source)
    segmented = fit_fourstate(df, source=source)
    data = _data(df, seg, source)
    if data.pause_z.size == 0:
        raise SchemaError(f"{source}: no complete pause: tau_p, and with it the hidden short pauses, cannot be estimated")
    if data.clog_idx.size == 0:
        raise SchemaError(f"{source}: no flow ends in a clog: p cannot be estimated")

    def nll(eta):
        v = _per_flow_loglik(eta, data, seg, window).sum()
        return -v if np.isfinite(v) else 1e300

    p0 = min(max(segmented.p, 1e-3), 1 - 1e-3)
    x0 = np.array([special.logit(p0), math.log(segmented.tau_f), math.log(segmented.tau_p), math.log(segmented.m_f)])
    scale = max(1.0, abs(nll(x0)))
    res = optimize.minimize(lambda e: nll(e) / scale, x0, method="BFGS", options={"gtol": 1e-7, "maxiter": 400})
    eta = res.x
    # Newton polish with central differences (BFGS on a forward-difference gradient stops a
    # little early); the Hessian is needed for the errors anyway
    for _ in range(3):
        H = _numeric_hessian(nll, eta, 1e-3)
        g = _numeric_gradient(nll, eta, 1e-4)
        try:
            step = np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            break
        if not np.all(np.isfinite(step)) or nll(eta - step) > nll(eta):
            break
        eta = eta - step
        if np.max(np.abs(step)) < 1e-6:
            break
    H = _numeric_hessian(nll, eta, 1e-3)
    try:
        Hinv = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        raise ConvergenceError(f"{source}: the corrected four-state likelihood is flat at its maximum "
                               "(information matrix singular)") from None
    if not np.all(np.isfinite(Hinv)) or np.any(np.diag(Hinv) <= 0):
        raise ConvergenceError(f"{source}: the corrected four-state fit did not reach a maximum "
                               f"(Hessian not positive definite; {res.message})")
    step = 1e-5
    scores = np.empty((data.n_flows, 4))
    for i in range(4):
        e = np.zeros(4)
        e[i] = step
        scores[:, i] = (_per_flow_loglik(eta + e, data, seg, window) - _per_flow_loglik(eta - e, data, seg, window)) / (2 * step)
    J = scores.T @ scores
    cov_eta = Hinv @ J @ Hinv
    p, tau_f, tau_p, m_f = _unpack(eta)
    jac = np.diag([p * (1 - p), tau_f, tau_p, m_f])
    cov = jac @ cov_eta @ jac
    cov_info = jac @ Hinv @ jac
    se = {k: float(math.sqrt(cov[i, i])) for i, k in enumerate(_BASE)}
    se_info = {k: float(math.sqrt(cov_info[i, i])) for i, k in enumerate(_BASE)}
    from ..model.fourstate import FourStateModel

    obs = observed_process(FourStateModel(p, tau_f, tau_p, m_f), seg, window=window)
    return CorrectedFourStateFit(
        p=float(p), tau_f=float(tau_f), tau_p=float(tau_p), m_f=float(m_f), stderr=se, stderr_information=se_info,
        cov=cov, segmentation=seg, segmented=segmented, observed=obs, loglik=float(-nll(eta)),
        n_flows=segmented.n_flows, n_censored_flows=segmented.n_censored_flows,
        n_flow_segments=segmented.n_flow_segments, n_pauses=segmented.n_pauses, n_clogs=segmented.n_clogs,
        window=window)


# ============================================================================================
# four-state mass series (for checks and tests)
# ============================================================================================
def fourstate_mass_series(model, n_flows: int, *, seed, fps: float = 130.0, tail: float = 5.1,
                          noise: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Sampled mass series of the four-state chain: constant rate m_f/tau_f while flowing.

    Each flow is sampled from its start (frame 0, t = 0) to its true clog plus ``tail`` s of
    quiet; M is interpolated exactly between the chain's jump times (so events fall between
    frames) and Gaussian noise of ``noise`` m_L is added per frame.

    Returns
    -------
    (mass, offsets)
        Concatenated series (m_L) and the offsets of the flows, for
        ``hopperflow.segment(mass, offsets=offsets)``.

    Examples
    --------
    >>> from hopperflow import FourStateModel
    >>> m, off = fourstate_mass_series(FourStateModel(0.6, 0.8, 1.3, 70.0), 3, seed=1)
    >>> off.size, bool(np.all(np.diff(off) > 5.1 * 130))
    (4, True)
    """
    ev = model.sample(n_flows, seed=seed)
    rng = np.random.default_rng(np.random.SeedSequence([int(np.random.default_rng(seed).integers(2**62)), 1]))
    fid = ev["flow_id"].to_numpy()
    dur = ev["duration"].to_numpy()
    mass = ev["mass"].to_numpy()
    starts = np.flatnonzero(np.r_[True, fid[1:] != fid[:-1]])
    nseg = np.diff(np.r_[starts, len(fid)])
    T = np.add.reduceat(dur, starts)
    nf = np.ceil((T + tail) * fps).astype(np.int64)
    off = np.r_[0.0, np.cumsum(T + tail + 1.0)[:-1]]  # flows laid end to end on one time axis
    seg_end = np.cumsum(dur) - np.repeat(np.r_[0.0, np.cumsum(T)[:-1]], nseg) + np.repeat(off, nseg)
    cm = np.cumsum(mass)
    base = np.r_[0.0, cm][starts]
    total = np.add.reduceat(mass, starts)
    kt = np.concatenate([off, seg_end, off + T + tail + 0.5])
    km = np.concatenate([base, cm, base + total])
    order = np.argsort(kt, kind="stable")
    offsets = np.r_[0, np.cumsum(nf)].astype(np.int64)
    frame = np.arange(offsets[-1]) - np.repeat(offsets[:-1], nf)
    t = np.repeat(off, nf) + frame / fps
    m = np.interp(t, kt[order], km[order]) - np.repeat(base, nf)
    if noise:
        m += rng.normal(0.0, noise, m.size)
    return m, offsets
