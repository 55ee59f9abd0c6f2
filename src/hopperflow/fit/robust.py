"""A synthetic likelihood that survives a model which cannot make every feature: mean adjustment.

A Gaussian synthetic likelihood assumes the model can make the observed features.  When it cannot
make one of them (the virtual hopper's pauses are not exponential, and no Langevin parameter makes
their short-pause share), that feature's misfit drags every parameter towards the least bad
compromise, and the features the model *can* make stop agreeing too.  Frazier & Drovandi's robust
synthetic likelihood (Frazier, D. T. & Drovandi, C. 2021, "Robust approximate Bayesian inference
with synthetic likelihood", J. Comput. Graph. Stat. 30, 958) gives each feature j a mean
adjustment Gamma_j, in units of that feature's standard deviation in the likelihood,

    observed mean ~ N(mu(theta) + sd(theta) * Gamma, C(theta)),   Gamma_j ~ Laplace(0, 0.5) a priori,

and samples it with the parameters.  The Laplace prior is sparse: a feature the model makes keeps
Gamma_j near 0 (its adjustment costs prior mass for no gain), a feature it cannot make takes the
adjustment it needs and stops pulling the parameters.  The posterior of Gamma is the diagnosis:
the features whose 90% interval of Gamma_j excludes 0 are those the model does not make.

The sampler works in the unit cube (:func:`hopperflow.fit.infer.sample_posterior`). Gamma_j is
the Cauchy quantile of its coordinate v_j, tan(pi (v_j - 1/2)), so that an adjustment of 10
standard deviations is still at v = 0.97 rather than a Laplace quantile's 1 - 1e-9, and the
sampler adds the Laplace prior's log density and the map's log Jacobian (:func:`log_prior_unit`).
"""
from __future__ import annotations

import numpy as np

__all__ = ["SCALE", "gamma_of_unit", "unit_of_gamma", "log_prior_unit", "adjusted_log_likelihood",
           "log_posterior_function", "likelihood_part", "start_adjustments", "adjustment_summary"]

#: The Laplace prior's scale of every adjustment, in standard deviations (Frazier & Drovandi's choice).
SCALE: float = 0.5
_EDGE = 1e-9


def gamma_of_unit(v: np.ndarray) -> np.ndarray:
    """Adjustments Gamma (standard deviations) of the sampler's coordinates ``v`` in (0, 1).

    Examples
    --------
    >>> gamma_of_unit(np.array([0.5, 0.25, 0.75])).round(4).tolist()
    [0.0, -1.0, 1.0]
    """
    v = np.clip(np.asarray(v, float), _EDGE, 1.0 - _EDGE)
    return np.tan(np.pi * (v - 0.5))


def unit_of_gamma(g: np.ndarray) -> np.ndarray:
    """The inverse of :func:`gamma_of_unit`."""
    return 0.5 + np.arctan(np.asarray(g, float)) / np.pi


def log_prior_unit(v: np.ndarray) -> np.ndarray:
    """log density of the coordinates ``v`` (n, F) under Gamma_j ~ Laplace(0, SCALE), summed over features.

    Examples
    --------
    >>> from scipy.integrate import quad
    >>> round(quad(lambda x: float(np.exp(log_prior_unit(np.array([[x]])))[0]), 0, 1, points=[0.5])[0], 6)
    1.0
    """
    g = gamma_of_unit(v)
    return np.sum(-np.abs(g) / SCALE - np.log(2.0 * SCALE) + np.log(np.pi * (1.0 + g**2)), axis=-1)


def likelihood_part(logl: np.ndarray, chain: np.ndarray, dim: int, robust: bool) -> np.ndarray:
    """The log-likelihood of a chain whose log density ``logl`` the sampler followed: with ``robust``
    less the adjustments' log prior (coordinates ``dim`` on), else ``logl`` itself."""
    return logl - log_prior_unit(chain[..., dim:]) if robust else logl


def adjusted_log_likelihood(em, obs, u: np.ndarray, dim: int, scale_em=None) -> np.ndarray:
    """The mean-adjusted synthetic log-likelihood at points ``u`` (n, dim + F): the first ``dim``
    coordinates are the parameters' unit cube, the last F the adjustments' (one per feature of ``obs``).

    The adjustments are in standard deviations of ``scale_em``'s likelihood (default ``em``'s): the
    refinement stage's local emulator measures them in the bank emulator's units, so that an
    adjustment means one shift of the mean everywhere."""
    from .likelihood import gaussian_log_likelihood, likelihood_moments

    u = np.atleast_2d(u)
    m, c = likelihood_moments(em, obs, u[:, :dim])
    cs = c if scale_em is None or scale_em is em else likelihood_moments(scale_em, obs, u[:, :dim])[1]
    sd = np.sqrt(np.maximum(np.diagonal(cs, axis1=1, axis2=2), 0.0))
    return gaussian_log_likelihood(obs.mean[None, :] - m - sd * gamma_of_unit(u[:, dim:]), c)


def log_posterior_function(obs, dim: int, robust: bool, scale_em=None):
    """``f(em, u)``: the log density the sampler follows in the unit cube (the prior's is flat there):
    the synthetic log-likelihood, or with ``robust`` the adjusted one (adjustments in units of
    ``scale_em``'s likelihood, default each call's ``em``) plus the adjustments' log prior."""
    from .likelihood import log_likelihood

    if not robust:
        return lambda em, u: log_likelihood(em, obs, u)

    def f(em, u):
        u = np.atleast_2d(u)
        return adjusted_log_likelihood(em, obs, u, dim, scale_em) + log_prior_unit(u[:, dim:])
    return f


def start_adjustments(em, obs, u: np.ndarray, rng) -> np.ndarray:
    """Starting coordinates of the adjustments for walkers at parameter points ``u``: each feature's
    standardised residual there, times a uniform share, so that the walkers span no adjustment to
    the whole misfit."""
    from .likelihood import likelihood_moments

    m, c = likelihood_moments(em, obs, u)
    z = (obs.mean[None, :] - m) / np.sqrt(np.diagonal(c, axis1=1, axis2=2))
    return unit_of_gamma(z * rng.random(z.shape))


def adjustment_summary(chain_gamma: np.ndarray, names) -> dict:
    """Per feature: the posterior ``median`` and ``ci90`` of its adjustment (standard deviations) and
    ``misfit`` (the interval excludes 0: the model does not make this feature)."""
    g = gamma_of_unit(chain_gamma.reshape(-1, chain_gamma.shape[-1]))
    out = {}
    for j, name in enumerate(names):
        lo, med, hi = np.quantile(g[:, j], [0.05, 0.5, 0.95])
        out[name] = {"median": float(med), "ci90": [float(lo), float(hi)], "misfit": bool(lo > 0 or hi < 0)}
    return out
