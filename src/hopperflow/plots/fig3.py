"""Fig. 3 of the paper: (a) flow-rate distributions with their quasi-stationary fits, (b) the
effective potentials, with the outlet law delta_tilde^-1 = a (D/d_L)^2 as an inset."""
from __future__ import annotations

import numpy as np

from ..fit.histograms import HistogramFit
from ..fit.outlet import OutletLaw, fit_outlet_law
from ..model.potential import effective_potential

__all__ = ["fig3a", "fig3b"]


def _figure(ax, figsize):
    if ax is not None:
        return ax.figure, ax
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.add_subplot()


def fig3a(fit: HistogramFit, *, ax=None, n: int = 1500, log: bool = True):
    """Measured (symbols) and fitted (lines) flow-rate distributions, one colour per outlet.

    Parameters
    ----------
    fit : HistogramFit
        From :func:`hopperflow.fit.histograms.fit_flow_rate_histograms`.
    ax : matplotlib Axes, optional
        Draw into this Axes; default a new Figure.
    n : int
        Grid nodes of the fitted densities.
    log : bool
        Logarithmic density axis.

    Returns
    -------
    matplotlib.figure.Figure

    Examples
    --------
    >>> from hopperflow.fit.histograms import shape_params, fit_flow_rate_histograms
    >>> from hopperflow.model.fokker_planck import quasi_stationary
    >>> e = np.linspace(-10.0, 250.0, 30)
    >>> c = np.round(quasi_stationary(shape_params(100.0, 700.0, 1.7, 0.05, 5.0), n=300).histogram(e) * 1e4)
    >>> fig = fig3a(fit_flow_rate_histograms([(e, c)], shared=(), n=300), n=300)
    >>> len(fig.axes)
    1
    """
    from matplotlib import cm

    fig, ax = _figure(ax, (4.2, 3.2))
    colors = cm.viridis(np.linspace(0.1, 0.9, len(fit.counts)))
    floor = np.inf
    for k, (edges, counts) in enumerate(zip(fit.edges, fit.counts)):
        widths = np.diff(edges)
        mids = 0.5 * (edges[1:] + edges[:-1])
        dens = counts / (counts.sum() * widths)
        q = fit.density(k, n=n)
        prob = q.histogram(edges)
        norm = prob.sum()
        sel = (q.x >= edges[0]) & (q.x <= edges[-1])
        label = f"D = {fit.outlets[k]:g} $d_L$"
        ok = dens > 0
        if ok.any():
            floor = min(floor, float(dens[ok].min()))
        ax.plot(mids[ok], dens[ok], "o", ms=3, color=colors[k], label=label)
        ax.plot(q.x[sel], q.density[sel] / norm, "-", lw=1.2, color=colors[k])
    ax.set_xlabel("flow rate $x = W/m_L$ (1/s)")
    ax.set_ylabel("probability density (s)")
    if log:
        ax.set_yscale("log")
        if np.isfinite(floor):
            ax.set_ylim(bottom=0.3 * floor)
    ax.legend(fontsize=7, frameon=False)
    return fig


def fig3b(fit: HistogramFit, *, law: OutletLaw | None = None, ax=None, points: int = 300):
    """Effective potentials Phi(x) of the fitted outlets and, inset, delta_tilde^-1 against D with the law.

    Parameters
    ----------
    fit : HistogramFit
        The joint fit (its outlets are D/d_L).
    law : OutletLaw, optional
        Default: :func:`hopperflow.fit.outlet.fit_outlet_law` of the fitted delta_tilde (alpha = 2).
    ax : matplotlib Axes, optional
        Draw into this Axes.
    points : int
        Points per potential curve.

    Returns
    -------
    matplotlib.figure.Figure

    Examples
    --------
    >>> from hopperflow.fit.histograms import shape_params, fit_flow_rate_histograms
    >>> from hopperflow.model.fokker_planck import quasi_stationary
    >>> e = np.linspace(-10.0, 250.0, 30)
    >>> c = np.round(quasi_stationary(shape_params(100.0, 700.0, 1.7, 0.05, 5.0), n=300).histogram(e) * 1e4)
    >>> fig = fig3b(fit_flow_rate_histograms([(e, c)], shared=(), n=300, outlets=[3.86]))
    >>> len(fig.axes), len(fig.axes[0].child_axes)  # the inset is a child of the main Axes
    (1, 1)
    """
    from matplotlib import cm

    fig, ax = _figure(ax, (4.2, 3.2))
    K = len(fit.counts)
    colors = cm.viridis(np.linspace(0.1, 0.9, K))
    for k in range(K):
        par = fit.params(k)
        x = np.linspace(0.02 * par.x0, 1.8 * par.x0, points)
        ax.plot(x, effective_potential(par, x), color=colors[k], label=f"D = {fit.outlets[k]:g} $d_L$")
    ax.set_xlabel("flow rate $x$ (1/s)")
    ax.set_ylabel(r"$\Phi(x)$")
    ax.legend(fontsize=7, frameon=False, loc="upper right")
    law = law if law is not None else fit_outlet_law(fit.outlets, fit.delta_tilde, fit.delta_tilde_std)
    inset = ax.inset_axes([0.18, 0.55, 0.35, 0.38])
    inv = 1.0 / fit.delta_tilde
    err = fit.delta_tilde_std / fit.delta_tilde**2
    inset.errorbar(fit.outlets, inv, yerr=err, fmt="o", ms=3, color="k")
    D = np.linspace(0.9 * fit.outlets.min(), 1.1 * fit.outlets.max(), 50)
    inset.plot(D, law.inverse_delta_tilde(D), "-", color="C3", lw=1)
    inset.set_xlabel("$D/d_L$", fontsize=7)
    inset.set_ylabel(r"$\widetilde\Delta^{-1}$", fontsize=7)
    inset.tick_params(labelsize=6)
    inset.text(0.05, 0.85, f"a = {law.a:.3f} ± {law.a_std:.3f}", transform=inset.transAxes, fontsize=6)
    return fig
