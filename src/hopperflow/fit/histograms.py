"""Joint fit of measured flow-rate histograms by the quasi-stationary density (paper Fig. 3a).

The quasi-stationary (slowest-mode) density depends on time only through products with tau0:
rescaling t -> t/tau0 turns the operator into (1/tau0) L' with L' a function of x0, Delta tau0,
eps tau0, r0 tau0, r1 tau0 and Psi alone.  So the shape of P(x) fixes at most these five
combinations, never tau0 itself; that is why the paper tunes the noise Delta tau0 rather than
Delta and tau0.  Fitted per outlet: x0 (sets the scale) and Delta tau0 (the width, through
delta_tilde = Delta tau0 / x0^2).  The two further parameters chosen here are eps tau0 (how far
and how long a pause wanders around x = 0: the width of the zero-flow peak) and r0 tau0 (how often
flows enter the pausing mode: the weight of that peak), shared by all outlets by default because
the hidden mode and the additive (vibration) noise belong to the grains and the apparatus rather
than to the outlet.  The split r1/r0 is held fixed (from the event calibration: the measured clog
probability), since the histogram hardly distinguishes it from r0 tau0.

Bins are compared with Poisson deviance residuals; the covariance is (J^T J)^-1, scaled by the
deviance per degree of freedom when it exceeds 1 (frame samples are correlated in time, so
histogram counts are over-dispersed relative to Poisson).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy import optimize

from .._validate import real
from ..errors import ConvergenceError, ParameterError
from ..model.fokker_planck import FPGrid, assemble, make_grid, occupation_density, quasi_stationary
from ..model.params import LangevinParams
from .calibrate import _check_histogram, _deviance_residuals

__all__ = ["HistogramFit", "fit_flow_rate_histograms", "shape_params", "synthetic_histograms", "FIT_KEYS"]

#: The four fitted combinations of each outlet (units: m_L/s, (m_L/s)^2, (m_L/s)^2, 1).
FIT_KEYS = ("x0", "delta_tau0", "eps_tau0", "r0_tau0")


def shape_params(x0: float, delta_tau0: float, eps_tau0: float, r0_tau0: float, r1_over_r0: float,
                 psi="constant", psi_params=None) -> LangevinParams:
    """Langevin parameters with tau0 = 1 s carrying the shape combinations (for QSD shapes only).

    Examples
    --------
    >>> p = shape_params(100.0, 700.0, 1.7, 0.05, 5.0)
    >>> p.tau0, round(p.delta_tilde, 3)
    (1.0, 0.07)
    """
    return LangevinParams(x0=x0, tau0=1.0, delta=delta_tau0, eps=eps_tau0, r0=r0_tau0, r1=r0_tau0 * r1_over_r0,
                          psi=psi, psi_params=dict(psi_params or {}))


@dataclass(frozen=True)
class HistogramFit:
    """Result of a joint flow-rate histogram fit.

    Attributes
    ----------
    outlets : ndarray
        Outlet sizes D/d_L (or labels) of the histograms.
    values, std : dict of ndarray
        Fitted x0, delta_tau0, eps_tau0, r0_tau0 per outlet and their one-sigma errors.
    delta_tilde, delta_tilde_std : ndarray
        delta_tilde = delta_tau0 / x0^2 per outlet and its propagated error.
    deviance : float
        Total Poisson deviance; ``dof`` its degrees of freedom.
    dispersion : float
        max(1, deviance/dof), the factor applied to the covariance.
    edges, counts : list of ndarray
        The data.
    """

    outlets: np.ndarray
    values: dict
    std: dict
    delta_tilde: np.ndarray
    delta_tilde_std: np.ndarray
    deviance: float
    dof: int
    dispersion: float
    r1_over_r0: float
    edges: list = field(repr=False)
    counts: list = field(repr=False)
    shared: tuple = ()
    nfev: int = 0
    psi: object = "constant"
    psi_params: dict = field(default_factory=dict)
    kind: str = "qsd"

    def params(self, k: int) -> LangevinParams:
        """Shape parameters (tau0 = 1 s) of histogram ``k``."""
        return shape_params(*(float(self.values[key][k]) for key in FIT_KEYS), self.r1_over_r0,
                            psi=self.psi, psi_params=self.psi_params)

    def density(self, k: int, n: int = 1500):
        """The fitted model density of histogram ``k`` (QSDResult or OccupationResult)."""
        if self.kind == "occupation":
            return occupation_density(self.params(k), n=n)
        return quasi_stationary(self.params(k), n=n)


def _unit_grid(ref: LangevinParams, n: int) -> FPGrid:
    """The grid of ``ref`` in units of its x0; scaled by each trial x0 during the fit, so that the
    nodes move smoothly with the parameters (no re-meshing noise in finite-difference Jacobians)."""
    g = make_grid(ref, n, points=[ref.x0])
    return FPGrid(x=g.x / ref.x0, w=g.w / ref.x0, i0=g.i0)


def _scaled(unit: FPGrid, x0: float) -> FPGrid:
    return FPGrid(x=unit.x * x0, w=unit.w * x0, i0=unit.i0)


def fit_flow_rate_histograms(histograms, *, outlets=None, guess=None, r1_over_r0: float = 5.0,
                             shared=("eps_tau0", "r0_tau0"), psi="constant", psi_params=None, n: int = 800,
                             max_nfev: int = 60, kind: str = "qsd") -> HistogramFit:
    """Fit several flow-rate histograms jointly by the quasi-stationary density of the Langevin model.

    Parameters
    ----------
    histograms : sequence of (edges, counts)
        One histogram per outlet: bin edges in m_L/s and counts.
    outlets : sequence of float, optional
        Outlet sizes D/d_L (labels), default 0, 1, 2, ...
    guess : sequence of dict, optional
        Starting values per histogram with keys of :data:`FIT_KEYS`; default from the histogram's
        moments.
    r1_over_r0 : float
        Fixed ratio r1/r0 (e.g. from :func:`hopperflow.fit.calibrate.calibrate`).
    shared : tuple of str
        Which of eps_tau0, r0_tau0 are common to all outlets (the rest are per outlet).
    psi, psi_params
        Fixed nonlinearity.
    n : int
        Grid nodes per QSD solve.
    max_nfev : int
        Budget of residual evaluations.
    kind : {"qsd", "occupation"}
        Model density: the quasi-stationary eigenfunction (the paper's choice) or the occupation
        density of trajectories from x0 until the clog (what a histogram of every frame of every
        flow measures; see :func:`hopperflow.model.fokker_planck.occupation_density`).

    Returns
    -------
    HistogramFit

    Raises
    ------
    ParameterError
        For empty or malformed histograms, or bad options.
    ConvergenceError
        When the fit does not converge.

    Examples
    --------
    >>> true = shape_params(100.0, 700.0, 1.7, 0.05, 5.0)
    >>> edges = np.linspace(-10.0, 250.0, 40)
    >>> counts = np.round(quasi_stationary(true, n=600).histogram(edges) * 1e5)
    >>> fit = fit_flow_rate_histograms([(edges, counts)], shared=(), n=600)
    >>> round(float(fit.values["x0"][0]), 1), round(float(fit.delta_tilde[0]), 3)
    (100.0, 0.07)
    """
    hists = [_check_histogram(h) for h in histograms]
    if not hists:
        raise ParameterError("argument 'histograms' is empty: nothing to fit")
    K = len(hists)
    outlets = np.arange(K, dtype=float) if outlets is None else np.asarray(outlets, float)
    if outlets.shape != (K,):
        raise ParameterError("argument 'outlets' must have one entry per histogram")
    r1_over_r0 = real("r1_over_r0", r1_over_r0, positive=True)
    shared = tuple(shared)
    bad = set(shared) - {"eps_tau0", "r0_tau0"}
    if bad:
        raise ParameterError(f"parameter 'shared': only eps_tau0 and r0_tau0 can be shared, got {sorted(bad)}")
    psi_params = dict(psi_params or {})
    if kind not in ("qsd", "occupation"):
        raise ParameterError(f"parameter 'kind' must be 'qsd' or 'occupation', got {kind!r}")
    # --- starting values from moments: mean ~ x0 (the zero peak pulls it down), variance ~ delta_tau0
    if guess is None:
        guess = []
        for edges, counts in hists:
            mids = 0.5 * (edges[1:] + edges[:-1])
            w = counts / counts.sum()
            flowing = mids > 0.25 * (mids * w).sum()
            wf = w * flowing
            mean = float((mids * wf).sum() / wf.sum())
            var = float(((mids - mean) ** 2 * wf).sum() / wf.sum())
            guess.append({"x0": 1.05 * mean, "delta_tau0": var, "eps_tau0": 0.02 * var ** 0.5 * 10, "r0_tau0": 0.05})
    if len(guess) != K:
        raise ParameterError("argument 'guess' must have one entry per histogram")
    # --- layout of the parameter vector (log values)
    layout = []  # (key, outlet index or None for shared)
    for key in FIT_KEYS:
        if key in shared:
            layout.append((key, None))
        else:
            layout += [(key, k) for k in range(K)]
    th0 = np.array([math.log(real(f"guess.{key}", (np.mean([g[key] for g in guess]) if k is None else guess[k][key]),
                                  positive=True)) for key, k in layout])
    refs = [shape_params(*(guess[k][key] for key in FIT_KEYS), r1_over_r0, psi=psi, psi_params=psi_params)
            for k in range(K)]
    units = [_unit_grid(r, n) for r in refs]
    nbins = [h[1].size for h in hists]
    offs = np.concatenate([[0], np.cumsum(nbins)])

    def values_of(th):
        vals = {key: np.empty(K) for key in FIT_KEYS}
        for (key, k), t in zip(layout, th):
            if k is None:
                vals[key][:] = math.exp(t)
            else:
                vals[key][k] = math.exp(t)
        return vals

    def residuals(th):
        vals = values_of(th)
        out = np.empty(offs[-1])
        for k, (edges, counts) in enumerate(hists):
            try:
                par = shape_params(*(vals[key][k] for key in FIT_KEYS), r1_over_r0, psi=psi, psi_params=psi_params)
                grid = _scaled(units[k], par.x0)
                if kind == "qsd":
                    q = quasi_stationary(par, grid=grid)
                else:
                    q = occupation_density(par, operator=assemble(par, grid))
                prob = q.histogram(edges)
            except (ParameterError, ConvergenceError):
                out[offs[k]:offs[k + 1]] = 1e3
                continue
            mu = prob / max(prob.sum(), 1e-300) * counts.sum()
            out[offs[k]:offs[k + 1]] = _deviance_residuals(counts, mu)
        return out

    # sparsity: the bins of outlet k depend on its own parameters and the shared ones
    S = sp.lil_matrix((offs[-1], len(layout)), dtype=int)
    for j, (key, k) in enumerate(layout):
        rows = range(offs[-1]) if k is None else range(offs[k], offs[k + 1])
        for r in rows:
            S[r, j] = 1
    with np.errstate(over="ignore"):
        sol = optimize.least_squares(residuals, th0, jac_sparsity=S, method="trf", diff_step=1e-4,
                                     x_scale=1.0, max_nfev=max_nfev, ftol=1e-10, xtol=1e-10)
    if sol.status <= 0 and sol.status != 0:
        raise ConvergenceError(f"histogram fit: least squares failed ({sol.message})")
    if sol.status == 0 and np.linalg.norm(sol.grad) > 1e-3 * max(1.0, 2 * sol.cost):
        raise ConvergenceError(f"histogram fit: no convergence within {max_nfev} evaluations ({sol.message})")
    J = sol.jac.toarray() if sp.issparse(sol.jac) else sol.jac
    deviance = float(2 * sol.cost)
    dof = max(int(offs[-1] - K - len(layout)), 1)
    dispersion = max(1.0, deviance / dof)
    try:
        cov = np.linalg.inv(J.T @ J) * dispersion
    except np.linalg.LinAlgError:
        raise ConvergenceError("histogram fit: singular Jacobian; the parameters are not identifiable "
                               "from these histograms (share more parameters)") from None
    vals = values_of(sol.x)
    std = {key: np.empty(K) for key in FIT_KEYS}
    for j, (key, k) in enumerate(layout):
        sd = math.exp(sol.x[j]) * math.sqrt(max(cov[j, j], 0.0))
        if k is None:
            std[key][:] = sd
        else:
            std[key][k] = sd
    # delta_tilde = exp(l_d - 2 l_x): error from the log covariance
    dt = vals["delta_tau0"] / vals["x0"] ** 2
    dts = np.empty(K)
    for k in range(K):
        jd = layout.index(("delta_tau0", k)) if ("delta_tau0", k) in layout else layout.index(("delta_tau0", None))
        jx = layout.index(("x0", k)) if ("x0", k) in layout else layout.index(("x0", None))
        var = cov[jd, jd] + 4 * cov[jx, jx] - 4 * cov[jd, jx]
        dts[k] = dt[k] * math.sqrt(max(var, 0.0))
    return HistogramFit(outlets=outlets, values=vals, std=std, delta_tilde=dt, delta_tilde_std=dts,
                        deviance=deviance, dof=dof, dispersion=dispersion, r1_over_r0=r1_over_r0,
                        edges=[h[0] for h in hists], counts=[h[1] for h in hists], shared=shared,
                        nfev=int(sol.nfev), psi=psi, psi_params=psi_params, kind=kind)


def synthetic_histograms(base: LangevinParams, outlets, *, n_samples: int = 20000, seed=None,
                         a: float = 0.89, beverloo_k: float = 1.5, reference_outlet: float = 3.86,
                         bins: int = 60, n: int = 800):
    """Flow-rate histograms drawn from the model's quasi-stationary density at several outlets.

    Along the outlet: delta_tilde = 1/(a D^2); x0 follows the 2D Beverloo law
    x0 ∝ (D - k)^(3/2) through ``base.x0`` at ``reference_outlet``; eps tau0 and r tau0 stay those
    of ``base``.  Counts are multinomial with ``n_samples`` per outlet (independent samples; real
    frame samples are correlated).

    Returns
    -------
    list of (edges, counts), list of dict
        The histograms and the true shape parameters (keys of :data:`FIT_KEYS`).

    Examples
    --------
    >>> base = LangevinParams.from_delta_tilde(x0=100.0, tau0=0.03, delta_tilde=0.075, eps=70.0, r0=2.0, r1=10.0)
    >>> hists, truth = synthetic_histograms(base, [3.5, 4.0], n_samples=1000, seed=1)
    >>> [int(c.sum()) for _, c in hists], round(float(truth[1]["delta_tau0"] / truth[1]["x0"] ** 2), 4)
    ([1000, 1000], 0.0702)
    """
    from .outlet import delta_tilde_from_outlet

    rng = np.random.default_rng(seed)
    D = np.atleast_1d(np.asarray(outlets, float))
    hists, truth = [], []
    for Dk in D:
        x0 = base.x0 * ((Dk - beverloo_k) / (reference_outlet - beverloo_k)) ** 1.5
        dt = delta_tilde_from_outlet(Dk, a)
        t = {"x0": x0, "delta_tau0": dt * x0**2, "eps_tau0": base.eps * base.tau0, "r0_tau0": base.r0 * base.tau0}
        par = shape_params(*(t[k] for k in FIT_KEYS), base.r1 / base.r0, psi=base.psi, psi_params=base.psi_params)
        q = quasi_stationary(par, n=n)
        lo = max(q.x[0], -0.2 * x0)
        edges = np.linspace(lo, 2.5 * x0, bins + 1)
        prob = q.histogram(edges)
        counts = rng.multinomial(int(n_samples), prob / prob.sum()).astype(float)
        hists.append((edges, counts))
        truth.append(t)
    return hists, truth
