"""Fig. 1(b) of the paper: the histogram of the flow rate over all flows, and one trajectory."""
from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["fig1b"]


def fig1b(mass: pd.DataFrame, *, fps: float = 130.0, events: pd.DataFrame | None = None, flow_id=None,
          bins: int = 80, figsize=(8.0, 3.0)):
    """Fig. 1(b): one flow-rate trajectory W(t)/m_L and the flow-rate histogram of all flows.

    Parameters
    ----------
    mass : pandas.DataFrame
        Mass series ``flow_id, frame, t, mass`` (m_L), each flow from its start.
    fps : float
        Frame rate, 1/s.
    events : pandas.DataFrame, optional
        Leaves each flow's clog and quiet tail out of the histogram, and picks for the trajectory
        the first flow with exactly one pause (as in the paper) when ``flow_id`` is None.
    flow_id : int, optional
        The flow whose trajectory is drawn.
    bins : int
        Histogram bins.
    figsize : tuple of float
        Inches.

    Returns
    -------
    matplotlib.figure.Figure
        Left: W/m_L (m_L/s) against t (s); right: the density of W/m_L (s/m_L), sideways.

    Examples
    --------
    >>> ms = pd.DataFrame({"flow_id": 0, "frame": np.arange(200), "t": np.arange(200) / 130,
    ...                    "mass": 0.003 * np.arange(200) ** 2})
    >>> len(fig1b(ms).axes)
    2
    """
    from matplotlib.figure import Figure

    from ..events import flow_rate
    from ..pipeline.stats import flow_rate_samples

    w_all = flow_rate_samples(mass, fps, events=events)
    if flow_id is None:
        flow_id = mass["flow_id"].iloc[0]
        if events is not None:
            from ..pipeline.stats import flow_totals

            tot = flow_totals(events)
            one = tot[(tot["n_pauses"] == 1) & ~tot["censored"]]
            if len(one):
                flow_id = one["flow_id"].iloc[0]
    one_flow = mass[mass["flow_id"] == flow_id]
    w = flow_rate(one_flow["mass"].to_numpy(), fps)
    fig = Figure(figsize=figsize, layout="constrained")
    ax_t, ax_h = fig.subplots(1, 2, sharey=True, gridspec_kw={"width_ratios": [3, 1]})
    ax_t.plot(one_flow["t"].to_numpy(), w, lw=0.8)
    ax_t.axhline(0.0, color="0.6", lw=0.5)
    ax_t.set_xlabel("t (s)")
    ax_t.set_ylabel("W / m_L (1/s)")
    ax_t.set_title(f"flow {flow_id}", loc="left", fontsize=8)
    if w_all.size and np.ptp(w_all) > 0:
        h, e = np.histogram(w_all, bins=bins, density=True)
        ax_h.barh(0.5 * (e[1:] + e[:-1]), h, height=np.diff(e), color="0.4")
    ax_h.set_xlabel("density (s)")
    return fig
