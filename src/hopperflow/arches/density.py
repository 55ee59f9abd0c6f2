"""Averaged positional arch densities for pauses and clogs, and their difference (Fig. 4b).

The density of a class at a point of the outlet frame is the fraction of that class's arches
whose grains (full disks) cover the point: 1 where every arch has a grain, 0 where none has.
Pauses and clogs are rasterised on one grid, fixed relative to the outlet centre, by default in
units of the outlet width D (so that stops from different outlets can be pooled); the
difference is clog minus pause.  The binomial standard error of each class density,
``sqrt(p (1 - p) / n)``, gives that of the difference.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from .._validate import count, real
from ..errors import ParameterError, SchemaError

__all__ = ["ArchDensityMap"]

_SCALES = ("D", "length")


class ArchDensityMap:
    """Accumulates arch-grain coverage maps for pauses and clogs (a compute object).

    Parameters
    ----------
    extent : (float, float, float, float)
        ``(u_min, u_max, v_min, v_max)`` of the grid relative to the outlet centre, v up from the
        outlet line, in units of D (``scale='D'``) or of length (``scale='length'``).
    bins : (int, int)
        Number of cells along u and v.
    scale : {'D', 'length'}
        Unit of the grid: the outlet width of each arch's row (column ``outlet_width``), or the
        length unit of the data.

    Examples
    --------
    >>> arches = pd.DataFrame({"status": ["ok", "ok"], "outcome": ["pause", "clog"],
    ...     "outlet_width": [2.0, 2.0], "arch_u": [[-1.0, 0.0, 1.0], [-1.0, 1.0]],
    ...     "arch_v": [[0.5, 1.2, 0.5], [0.5, 0.5]], "arch_diameter": [[1.0] * 3, [1.0] * 2]})
    >>> m = ArchDensityMap(extent=(-1.0, 1.0, 0.0, 1.0), bins=(40, 20)).compute(arches)
    >>> m.n_pause, m.n_clog, float(m.pause.max()), float(m.difference.min())
    (1, 1, 1.0, -1.0)
    """

    def __init__(self, *, extent=(-1.5, 1.5, 0.0, 1.5), bins=(60, 30), scale: str = "D") -> None:
        try:
            umin, umax, vmin, vmax = (real(f"extent[{k}]", e) for k, e in enumerate(extent))
        except (TypeError, ValueError):
            raise ParameterError(f"parameter 'extent' must be (u_min, u_max, v_min, v_max), got {extent!r}") from None
        if not (umin < umax and vmin < vmax):
            raise ParameterError(f"parameter 'extent' must have u_min < u_max and v_min < v_max, got {extent!r}")
        try:
            nu, nv = (count(f"bins[{k}]", b, minimum=1) for k, b in enumerate(bins))
        except TypeError:
            raise ParameterError(f"parameter 'bins' must be (n_u, n_v), got {bins!r}") from None
        if scale not in _SCALES:
            raise ParameterError(f"parameter 'scale' must be 'D' or 'length', got {scale!r}")
        self.extent = (umin, umax, vmin, vmax)
        self.bins = (nu, nv)
        self.scale = scale
        self.u_edges = np.linspace(umin, umax, nu + 1)
        self.v_edges = np.linspace(vmin, vmax, nv + 1)
        self._uc = 0.5 * (self.u_edges[1:] + self.u_edges[:-1])
        self._vc = 0.5 * (self.v_edges[1:] + self.v_edges[:-1])
        self._reset()

    def _reset(self) -> None:
        self._sum = {"pause": np.zeros(self.bins[::-1]), "clog": np.zeros(self.bins[::-1])}
        self._n = {"pause": 0, "clog": 0}
        self._computed = False

    def compute(self, arches: pd.DataFrame, *, reset: bool = True) -> "ArchDensityMap":
        """Add the arches of a table (rows with status 'ok' and outcome 'pause' or 'clog').

        Parameters
        ----------
        arches : pandas.DataFrame
            An arch table (:func:`hopperflow.arches.find_arches`): columns ``status, outcome,
            arch_u, arch_v, arch_diameter`` and, for ``scale='D'``, ``outlet_width``.
        reset : bool
            Start from empty maps (True) or add to what was accumulated.

        Returns
        -------
        ArchDensityMap
            self.
        """
        need = ["status", "outcome", "arch_u", "arch_v", "arch_diameter"] + (["outlet_width"] if self.scale == "D" else [])
        missing = [c for c in need if c not in arches.columns]
        if missing:
            raise SchemaError(f"arch table: missing column(s) {', '.join(missing)} for the density map")
        if reset:
            self._reset()
        uu, vv = np.meshgrid(self._uc, self._vc)  # shape (nv, nu)
        sel = (arches["status"] == "ok") & arches["outcome"].isin(["pause", "clog"])
        for row in arches.loc[sel].itertuples(index=False):
            self._sum[row.outcome] += self._cover(row, uu, vv)
            self._n[row.outcome] += 1
        self._computed = True
        return self

    def arch_sizes(self, arches: pd.DataFrame) -> np.ndarray:
        """Area each arch covers on this map's grid (D^2 with ``scale='D'``, else length^2).

        The mean over a class is the integral of that class's density map, so the difference of
        the class means is the integral of :attr:`difference`: the "size" of Fig. 4(b), one value
        per arch (NaN for rows that are not usable arches), so that it has a standard error.

        Examples
        --------
        >>> arches = pd.DataFrame({"status": ["ok"], "outcome": ["clog"], "outlet_width": [1.0],
        ...                        "arch_u": [[0.0]], "arch_v": [[0.5]], "arch_diameter": [[0.5]]})
        >>> m = ArchDensityMap(extent=(-1.0, 1.0, 0.0, 1.0), bins=(200, 100))
        >>> abs(float(m.arch_sizes(arches)[0]) - 3.14159 / 16) < 0.005  # the disk's area, pi / 16
        True
        """
        uu, vv = np.meshgrid(self._uc, self._vc)
        cell = (self.u_edges[1] - self.u_edges[0]) * (self.v_edges[1] - self.v_edges[0])
        out = np.full(len(arches), np.nan)
        sel = ((arches["status"] == "ok") & arches["outcome"].isin(["pause", "clog"])).to_numpy()
        for i, row in enumerate(arches.itertuples(index=False)):
            if sel[i]:
                out[i] = self._cover(row, uu, vv).sum() * cell
        return out

    def _cover(self, row, uu, vv) -> np.ndarray:
        """The grid cells covered by the grains of one arch (a row of an arch table)."""
        u = np.asarray(row.arch_u, float)
        v = np.asarray(row.arch_v, float)
        r = 0.5 * np.asarray(row.arch_diameter, float)
        if self.scale == "D":
            D = float(row.outlet_width)
            u, v, r = u / D, v / D, r / D
        cover = np.zeros(uu.shape, bool)
        for uk, vk, rk in zip(u, v, r):
            cover |= (uu - uk) ** 2 + (vv - vk) ** 2 <= rk * rk
        return cover

    def _need(self) -> None:
        if not self._computed:
            raise AttributeError("no density computed yet: call compute() first")

    def _mean(self, cls: str) -> np.ndarray:
        self._need()
        n = self._n[cls]
        return self._sum[cls] / n if n else np.full(self._sum[cls].shape, np.nan)

    @property
    def n_pause(self) -> int:
        """Number of pause arches accumulated."""
        self._need()
        return self._n["pause"]

    @property
    def n_clog(self) -> int:
        """Number of clog arches accumulated."""
        self._need()
        return self._n["clog"]

    @property
    def pause(self) -> np.ndarray:
        """Pause density, shape ``(n_v, n_u)`` (row = v cell, column = u cell), in [0, 1]."""
        return self._mean("pause")

    @property
    def clog(self) -> np.ndarray:
        """Clog density, shape ``(n_v, n_u)``, in [0, 1]."""
        return self._mean("clog")

    @property
    def difference(self) -> np.ndarray:
        """Clog minus pause density, shape ``(n_v, n_u)``."""
        return self.clog - self.pause

    @property
    def difference_se(self) -> np.ndarray:
        """Binomial standard error of :attr:`difference` (cells where a class has no arch: NaN)."""
        out = np.zeros(self._sum["pause"].shape)
        for cls in ("pause", "clog"):
            p = self._mean(cls)
            n = self._n[cls]
            out = out + (p * (1 - p) / n if n else np.nan)
        return np.sqrt(out)

    def plot(self, ax=None, *, which: str = "difference"):
        """Draw one map (``'difference'``, ``'pause'`` or ``'clog'``); returns the Axes."""
        if which not in ("difference", "pause", "clog"):
            raise ParameterError(f"parameter 'which' must be 'difference', 'pause' or 'clog', got {which!r}")
        data = getattr(self, which)
        if ax is None:
            from matplotlib.figure import Figure

            ax = Figure(figsize=(5, 3), layout="constrained").add_subplot()
        if which == "difference":
            lim = float(np.nanmax(np.abs(data))) if np.isfinite(data).any() else 1.0
            lim = lim if lim > 0 else 1.0
            mesh = ax.pcolormesh(self.u_edges, self.v_edges, data, cmap="RdBu_r", vmin=-lim, vmax=lim)
            label = "clog $-$ pause density"
        else:
            mesh = ax.pcolormesh(self.u_edges, self.v_edges, data, cmap="viridis", vmin=0, vmax=1)
            label = f"{which} density"
        ax.figure.colorbar(mesh, ax=ax, label=label)
        unit = "D" if self.scale == "D" else "length"
        ax.set_xlabel(f"u ({unit})")
        ax.set_ylabel(f"v ({unit})")
        ax.set_aspect("equal")
        return ax
