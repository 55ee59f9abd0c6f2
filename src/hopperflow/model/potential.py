"""The effective potential of the flow-rate dynamics, Phi(x) = -int (f - g')/g dx (paper Fig. 3b).

With g(x) = delta x / x0 (x > 0) the integrand splits into -f/g, a polynomial times Psi, and
g'/g = 1/x, so ``Phi(x) = int_{x0}^x s (s - x0) Psi(s) ds / (tau0 delta x0) + ln(x / x0)``
(zero at x = x0).  In u = x/x0 and for Psi = 1::

    Phi(u) = (u^3/3 - u^2/2 + 1/6) / delta_tilde + ln u,

whose local maximum (the barrier) lies at the small root of u^2 (1 - u) = delta_tilde and whose
minimum lies at the large root; the barrier height is 1/(6 delta_tilde) + (1/2) ln delta_tilde - 1/2
+ O(delta_tilde^(1/2)), proportional to 1/delta_tilde at leading order (docs/fokker_planck.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import integrate, optimize

from .._validate import real
from ..errors import ParameterError
from .params import LangevinParams

__all__ = ["effective_potential", "effective_potential_closed_form", "Barrier", "barrier", "barrier_height_asymptotic"]

# Gauss-Legendre nodes for the integral of s (s - x0) Psi(s) between consecutive points
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


def _integral_poly_psi(params: LangevinParams, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """int_a^b s (s - x0) Psi(s) ds, elementwise, by 8-point Gauss-Legendre (exact for Psi = 1)."""
    mid, half = 0.5 * (a + b), 0.5 * (b - a)
    s = mid[:, None] + half[:, None] * _GL_X[None, :]
    vals = s * (s - params.x0) * params.psi_of(s.ravel()).reshape(s.shape)
    return half * (vals @ _GL_W)


def effective_potential(params: LangevinParams, x, *, y: int = 0) -> np.ndarray:
    """Phi(x) = -int_{x0}^x (f - g_y')/g_y ds, dimensionless, zero at x = x0.

    Parameters
    ----------
    params : LangevinParams
        The model (any Psi).
    x : array_like
        Flow rates, m_L/s; > 0 for y = 0 (Phi -> -inf at x -> 0+ where g vanishes).
    y : {0, 1}
        Hidden mode: y = 1 uses g_1 = g + eps (defined for every x > -eps x0 / delta).

    Returns
    -------
    ndarray
        Phi at ``x``.

    Examples
    --------
    >>> p = LangevinParams.from_delta_tilde(x0=90.0, tau0=0.03, delta_tilde=0.075, eps=50.0, r0=2.0, r1=3.0)
    >>> u = np.array([0.2, 0.5, 1.5])
    >>> bool(np.allclose(effective_potential(p, 90.0 * u), effective_potential_closed_form(u, 0.075)))
    True
    """
    x = np.atleast_1d(np.asarray(x, float))
    if y not in (0, 1):
        raise ParameterError(f"parameter 'y' must be 0 or 1, got {y!r}")
    x0 = params.x0
    if y == 0:
        if np.any(x <= 0):
            raise ParameterError("argument 'x': the effective potential of y = 0 is defined for x > 0 only")
        # piecewise integration from x0 through sorted points (accurate, vectorised)
        order = np.argsort(x)
        xs = x[order]
        pts = np.concatenate([xs, [x0]])
        pts_sorted = np.unique(pts)
        I = np.concatenate([[0.0], np.cumsum(_integral_poly_psi(params, pts_sorted[:-1], pts_sorted[1:]))])
        I -= I[np.searchsorted(pts_sorted, x0)]
        val = I[np.searchsorted(pts_sorted, xs)] / (params.tau0 * params.delta * x0) + np.log(xs / x0)
        out = np.empty_like(x)
        out[order] = val
        return out
    # y = 1: g_1 = delta x/x0 H(x) + eps; integrate numerically
    if params.eps == 0 and np.any(x <= 0):
        raise ParameterError("argument 'x': with eps = 0 the potential of y = 1 is defined for x > 0 only")

    def integrand(s):
        g1 = params.g(s) + params.eps
        return -(params.f(s) - np.where(s > 0, params.delta / x0, 0.0)) / g1

    out = np.empty_like(x)
    for k, xv in enumerate(x):
        pts = [0.0] if min(xv, x0) < 0 < max(xv, x0) else None
        out[k] = integrate.quad(lambda s: float(integrand(np.array([s]))[0]), x0, xv, points=pts, limit=200)[0]
    return out


def effective_potential_closed_form(u, delta_tilde: float) -> np.ndarray:
    """Phi(u) for Psi = 1: (u^3/3 - u^2/2 + 1/6)/delta_tilde + ln u, with u = x/x0 > 0.

    Examples
    --------
    >>> abs(float(effective_potential_closed_form(1.0, 0.1))) < 1e-12
    True
    """
    u = np.asarray(u, float)
    dt_ = real("delta_tilde", delta_tilde, positive=True)
    return (u**3 / 3.0 - u**2 / 2.0 + 1.0 / 6.0) / dt_ + np.log(u)


@dataclass(frozen=True)
class Barrier:
    """The barrier of Phi between steady flow and the clog.

    Attributes
    ----------
    x_barrier, x_minimum : float
        Location of the local maximum and of the steady-flow minimum of Phi, m_L/s.
    height : float
        Phi(x_barrier) - Phi(x_minimum), dimensionless.
    """

    x_barrier: float
    x_minimum: float
    height: float


def barrier(params: LangevinParams) -> Barrier:
    """Location and height of the barrier of Phi (y = 0), from Phi'(x) = 0.

    Phi'(x) = x (x - x0) Psi(x)/(tau0 delta x0) + 1/x vanishes where
    h(u) = u^2 (1 - u) Psi(u x0) = delta_tilde: two roots in (0, 1) when delta_tilde is below the
    maximum of h, none otherwise.

    Raises
    ------
    ParameterError
        When Phi has no barrier (the noise is too strong: steady flow is not metastable).

    Examples
    --------
    >>> p = LangevinParams.from_delta_tilde(x0=90.0, tau0=0.03, delta_tilde=0.01, eps=50.0, r0=2.0, r1=3.0)
    >>> b = barrier(p)
    >>> round(b.height * 0.01, 3)  # ~ 1/6 + (delta_tilde/2)(ln delta_tilde - 1)
    0.139
    """
    dt_ = params.delta_tilde
    x0 = params.x0

    def h(u):
        return float(u * u * (1.0 - u) * params.psi_of(np.array([u * x0]))[0]) - dt_

    grid = np.linspace(1e-6, 1.0 - 1e-9, 4001)
    vals = np.array([h(u) for u in grid])
    k = int(np.argmax(vals))
    if vals[k] <= 0:
        raise ParameterError(
            f"the effective potential has no barrier: delta_tilde = {dt_:.4g} exceeds max u^2 (1-u) Psi "
            f"= {vals[k] + dt_:.4g}, so steady flow is not metastable"
        )
    ub = optimize.brentq(h, grid[0], grid[k], xtol=1e-14)
    um = optimize.brentq(h, grid[k], 1.0, xtol=1e-14)
    phi = effective_potential(params, np.array([ub, um]) * x0)
    return Barrier(x_barrier=ub * x0, x_minimum=um * x0, height=float(phi[0] - phi[1]))


def barrier_height_asymptotic(delta_tilde: float) -> float:
    """Leading terms of the barrier height for Psi = 1: 1/(6 dt) + ln(dt)/2 - 1/2 + sqrt(dt)/3 + O(dt)."""
    dt_ = real("delta_tilde", delta_tilde, positive=True)
    return 1.0 / (6.0 * dt_) + 0.5 * math.log(dt_) - 0.5 + math.sqrt(dt_) / 3.0
