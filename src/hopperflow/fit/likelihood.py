"""The synthetic likelihood of :func:`hopperflow.fit.infer.infer`: a Gaussian of the feature means.

``obs`` is a :class:`hopperflow.fit.infer.Observation`, ``em`` an emulator (``predict(u)`` returns
means, per-flow covariances and the emulator's error covariances at unit-cube points ``u``).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["likelihood_moments", "gaussian_log_likelihood", "log_likelihood"]


def likelihood_moments(em, obs, u: np.ndarray):
    """The likelihood's mean (n, F) and covariance (n, F, F) of ``obs``'s feature means at points ``u``
    of the prior's unit cube: the emulated per-flow covariance over the data's flows plus the
    emulator's own error."""
    mean, cov1, err = em.predict(np.atleast_2d(u))
    idx = obs.index(em.names)
    return mean[:, idx], cov1[:, idx][:, :, idx] * obs.scale()[None] + err[:, idx][:, :, idx]


def gaussian_log_likelihood(d: np.ndarray, c: np.ndarray) -> np.ndarray:
    """log N(d; 0, c) of residuals ``d`` (n, F) under covariances ``c`` (n, F, F); -inf where ``c`` is not one."""
    try:
        chol = np.linalg.cholesky(c)
    except np.linalg.LinAlgError:
        out = np.full(d.shape[0], -np.inf)
        for i in range(d.shape[0]):
            try:
                out[i] = _one(c[i], d[i])
            except np.linalg.LinAlgError:
                pass
        return out
    z = np.linalg.solve(chol, d[:, :, None])[:, :, 0]
    logdet = 2.0 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
    ll = -0.5 * (np.sum(z**2, axis=1) + logdet + d.shape[1] * math.log(2 * math.pi))
    return np.where(np.isfinite(ll), ll, -np.inf)


def log_likelihood(em, obs, u: np.ndarray) -> np.ndarray:
    """The synthetic log-likelihood of ``obs`` at points ``u`` of the prior's unit cube (vectorised)."""
    m, c = likelihood_moments(em, obs, u)
    return gaussian_log_likelihood(obs.mean[None, :] - m, c)


def _one(c, d):
    chol = np.linalg.cholesky(c)
    z = np.linalg.solve(chol, d)
    return -0.5 * (z @ z + 2.0 * np.log(np.diag(chol)).sum() + d.size * math.log(2 * math.pi))
