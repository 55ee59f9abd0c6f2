"""Fig. 4(b)-(d): arch densities and arch features of pauses against clogs.

Each function returns a :class:`matplotlib.figure.Figure` built without pyplot (no global figure
state, no display needed); save it with ``fig.savefig(path)``.
"""
from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from ..arches.compare import compare_features
from ..arches.density import ArchDensityMap
from ..errors import SchemaError

__all__ = ["plot_density_difference", "plot_densities", "plot_feature_panels", "fig4_angles", "fig4_size", "fig4"]

_LABELS = {
    "angle_min": r"min $\theta$ (deg)",
    "angle_std": r"std $\theta$ (deg)",
    "width": "width $w$",
    "height": "height $h$",
    "n_grains": "grains in arch",
    "angle_max": r"max $\theta$ (deg)",
    "aspect_ratio": "$h/w$",
}
_COLORS = {"pause": "tab:orange", "clog": "tab:blue"}


def plot_density_difference(density: ArchDensityMap, *, ax=None) -> Figure:
    """Fig. 4(b): clog minus pause average arch density on the outlet grid.

    Parameters
    ----------
    density : ArchDensityMap
        A computed map.
    ax : matplotlib.axes.Axes, optional
        Draw into it; default a new figure.

    Returns
    -------
    matplotlib.figure.Figure
    """
    if ax is None:
        ax = Figure(figsize=(5.0, 3.2), layout="constrained").add_subplot()
    density.plot(ax=ax, which="difference")
    ax.set_title(f"clog $-$ pause ({density.n_clog} clogs, {density.n_pause} pauses)")
    return ax.figure


def plot_densities(density: ArchDensityMap) -> Figure:
    """The pause density, the clog density and their difference (clog minus pause), side by side.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(13.0, 3.2), layout="constrained")
    axes = fig.subplots(1, 3)
    for ax, which in zip(axes, ("pause", "clog", "difference")):
        density.plot(ax=ax, which=which)
    axes[0].set_title(f"pauses (n={density.n_pause})")
    axes[1].set_title(f"clogs (n={density.n_clog})")
    axes[2].set_title("clog $-$ pause")
    return fig


def plot_feature_panels(comparison: pd.DataFrame, features, *, unit: str = "") -> Figure:
    """One panel per feature: pause and clog population means (lines, +-1 SEM bands) and pauses
    binned by duration (points with +-1 SEM error bars) against the bins' mean pause duration.

    Parameters
    ----------
    comparison : pandas.DataFrame
        The output of :func:`hopperflow.arches.compare_features`.
    features : sequence of str
        Which features, one panel each.
    unit : str
        Length unit for width and height labels (e.g. 'mm').

    Returns
    -------
    matplotlib.figure.Figure
    """
    features = list(features)
    for c in ("group", "feature", "mean", "sem", "duration_mean"):
        if c not in comparison.columns:
            raise SchemaError(f"comparison table: missing column {c!r} (use compare_features)")
    fig = Figure(figsize=(3.2 * len(features), 3.0), layout="constrained")
    axes = fig.subplots(1, len(features), squeeze=False)[0]
    for ax, f in zip(axes, features):
        rows = comparison[comparison["feature"] == f]
        bins = rows[rows["group"] == "pause_bin"]
        xs = bins["duration_mean"].to_numpy(float)
        finite = np.isfinite(xs)
        xlim = (0.0, float(np.nanmax(xs)) * 1.15 if finite.any() else 1.0)
        for g in ("pause", "clog"):
            r = rows[rows["group"] == g]
            if r.empty or not np.isfinite(r["mean"].iloc[0]):
                continue
            m, s = float(r["mean"].iloc[0]), float(r["sem"].iloc[0])
            ax.axhline(m, color=_COLORS[g], label=f"{g}s (n={int(r['n'].iloc[0])})")
            if np.isfinite(s):
                ax.axhspan(m - s, m + s, color=_COLORS[g], alpha=0.2, lw=0)
        if finite.any():
            ax.errorbar(xs[finite], bins["mean"].to_numpy(float)[finite], yerr=bins["sem"].to_numpy(float)[finite],
                        fmt="o", color=_COLORS["pause"], mec="k", label="pauses by duration")
        ax.set_xlim(*xlim)
        ax.set_xlabel("pause duration (s)")
        label = _LABELS.get(f, f)
        if unit and f in ("width", "height"):
            label += f" ({unit})"
        ax.set_ylabel(label)
    axes[0].legend(fontsize="small")
    return fig


def fig4_angles(arches: pd.DataFrame, *, pause_bins=4) -> Figure:
    """Fig. 4(c): minimum arch angle and angle standard deviation (per arch, then averaged)."""
    return plot_feature_panels(compare_features(arches, features=("angle_min", "angle_std"), pause_bins=pause_bins),
                               ("angle_min", "angle_std"))


def fig4_size(arches: pd.DataFrame, *, pause_bins=4, unit: str = "") -> Figure:
    """Fig. 4(d): arch width and height."""
    return plot_feature_panels(compare_features(arches, features=("width", "height"), pause_bins=pause_bins),
                               ("width", "height"), unit=unit)


def fig4(arches: pd.DataFrame, *, pause_bins=4, density: ArchDensityMap | None = None, unit: str = "") -> dict:
    """All of Fig. 4(b)-(d) from an arch table.

    Parameters
    ----------
    arches : pandas.DataFrame
        An arch table with outcomes (and ``pause_duration`` for the binned points).
    pause_bins : int or sequence of float
        See :func:`hopperflow.arches.compare_features`.
    density : ArchDensityMap, optional
        A configured (not necessarily computed) map; default grid in units of D.
    unit : str
        Length unit for the width/height labels.

    Returns
    -------
    dict
        ``{'fig4b': Figure, 'fig4b_densities': Figure, 'fig4c': Figure, 'fig4d': Figure}``: the
        difference map, the two class densities beside it, the angle and the size panels.

    Examples
    --------
    >>> from hopperflow.arches import Outlet, find_arches, synthetic_snapshots
    >>> snaps, _ = synthetic_snapshots(30, seed=4)
    >>> figs = fig4(find_arches(snaps, Outlet(center=(0.0, 0.0), width=33.2)))
    >>> sorted(figs)
    ['fig4b', 'fig4b_densities', 'fig4c', 'fig4d']
    """
    density = (density or ArchDensityMap()).compute(arches)
    return {"fig4b": plot_density_difference(density), "fig4b_densities": plot_densities(density),
            "fig4c": fig4_angles(arches, pause_bins=pause_bins),
            "fig4d": fig4_size(arches, pause_bins=pause_bins, unit=unit)}
