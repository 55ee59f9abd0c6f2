"""Fig. 2(b)-(e) of the paper from an event table: measured distributions with four-state predictions."""
from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["fig2"]


def _log_bins(x, n):
    x = np.asarray(x, float)
    x = x[x > 0]
    if x.size == 0:
        return np.linspace(0, 1, n + 1)
    return np.linspace(0.0, float(np.quantile(x, 0.995)) * 1.05, n + 1)


def fig2(events: pd.DataFrame, model=None, *, bins: int = 40, max_pauses: int = 3, title: str | None = None,
         figsize=(12.0, 3.2)):
    """Fig. 2(b)-(e): pause-count pmf, clogging-time pdfs for N = 0..3, whole-ensemble clogging-time
    pdf (exponential fit and double-exponential prediction), and the mass pdf.

    Parameters
    ----------
    events : pandas.DataFrame
        An event table (complete flows are histogrammed; censored flows are left out of the
        whole-flow distributions).
    model : FourStateModel, optional
        The model whose predictions are drawn; default fitted to ``events``
        (:meth:`FourStateModel.fit`).
    bins : int
        Histogram bins of the continuous panels.
    max_pauses : int
        Panel (c) shows N = 0 .. max_pauses.
    title : str, optional
        Figure title.
    figsize : tuple of float
        Inches.

    Returns
    -------
    matplotlib.figure.Figure
        Four axes: (b) P(N) (log scale), (c) p_{T_N}(t) [1/s] vs t [s], (d) p_T(t), (e) p_M(M) [1/m_L]
        vs M [m_L].

    Examples
    --------
    >>> from hopperflow.model.fourstate import FourStateModel
    >>> ev = FourStateModel(0.6, 0.8, 1.3, 70.0).sample(500, seed=2)
    >>> fig = fig2(ev)
    >>> len(fig.axes)
    4
    """
    from matplotlib.figure import Figure

    from ..model.fourstate import FourStateModel
    from ..pipeline.stats import flow_totals

    if model is None:
        model = FourStateModel.fit(events).model
    tot = flow_totals(events)
    comp = tot[~tot["censored"]]
    fig = Figure(figsize=figsize, layout="constrained")
    ax_b, ax_c, ax_d, ax_e = fig.subplots(1, 4)
    # (b) pause count
    nmax = int(max(comp["n_pauses"].max() if len(comp) else 0, 3))
    ns = np.arange(nmax + 1)
    cnt = np.bincount(comp["n_pauses"].to_numpy(), minlength=nmax + 1)
    obs = cnt / max(1, cnt.sum())
    ax_b.semilogy(ns[cnt > 0], obs[cnt > 0], "o", label="data")
    ax_b.semilogy(ns, model.pause_count_pmf(ns), "-", label=f"(1-p)^N p, p={model.p:.3f}")
    ax_b.set_xlabel("pauses N")
    ax_b.set_ylabel("P(N)")
    ax_b.legend(fontsize=7)
    ax_b.set_title("(b)", loc="left")
    # (c) clogging time by N
    edges = _log_bins(comp["clog_time"], bins)
    tt = np.linspace(edges[0], edges[-1], 300)
    for n in range(max_pauses + 1):
        sel = comp.loc[comp["n_pauses"] == n, "clog_time"].to_numpy()
        line = ax_c.plot(tt, model.clog_time_pdf(tt, n_pauses=n) * model.pause_count_pmf(n), "-", lw=1)[0]
        if sel.size:
            h, e = np.histogram(sel, bins=edges)
            width = np.diff(e)
            dens = h / (len(comp) * width)  # share of all flows: the curves are P(N) p_{T_N}
            ax_c.plot(0.5 * (e[1:] + e[:-1])[h > 0], dens[h > 0], "o", ms=3, color=line.get_color(), label=f"N={n}")
    ax_c.set_yscale("log")
    lo, hi = ax_c.get_ylim()
    ax_c.set_ylim(max(lo, hi * 1e-5), hi)  # the model curves reach far below the data near t = 0
    ax_c.set_xlabel("t (s)")
    ax_c.set_ylabel("P(N) p_{T_N}(t) (1/s)")
    ax_c.legend(fontsize=7)
    ax_c.set_title("(c)", loc="left")
    # (d) whole ensemble
    t_all = comp["clog_time"].to_numpy()
    if t_all.size:
        h, e = np.histogram(t_all, bins=edges, density=True)
        ax_d.plot(0.5 * (e[1:] + e[:-1])[h > 0], h[h > 0], "o", ms=3, label="data")
        mean = float(t_all.mean())
        ax_d.plot(tt, np.exp(-tt / mean) / mean, "--", label=f"exponential, mean {mean:.2f} s")
    ax_d.plot(tt, model.clog_time_pdf(tt), "-", label=f"Eq. 4: tau+={model.tau_plus:.2f}, tau-={model.tau_minus:.2f} s")
    ax_d.set_yscale("log")
    ax_d.set_xlabel("t (s)")
    ax_d.set_ylabel("p_T(t) (1/s)")
    ax_d.legend(fontsize=7)
    ax_d.set_title("(d)", loc="left")
    # (e) mass
    m_all = comp["mass"].to_numpy()
    me = _log_bins(m_all, bins)
    mm = np.linspace(me[0], me[-1], 300)
    if m_all.size:
        h, e = np.histogram(m_all, bins=me, density=True)
        ax_e.plot(0.5 * (e[1:] + e[:-1])[h > 0], h[h > 0], "o", ms=3, label="data")
    ax_e.plot(mm, model.mass_pdf(mm), "-", label=f"<M> = {model.mean_mass:.1f} m_L")
    ax_e.set_yscale("log")
    ax_e.set_xlabel("M (m_L)")
    ax_e.set_ylabel("p_M (1/m_L)")
    ax_e.legend(fontsize=7)
    ax_e.set_title("(e)", loc="left")
    if title:
        fig.suptitle(title)
    return fig
