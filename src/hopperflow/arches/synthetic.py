"""Synthetic arches whose pause and clog classes differ in a known way (seeded).

For tests and benchmarks without DEM data.  Each stop gets one arch of touching tri-disperse disks
that rests on the flat floor just outside the two outlet corners, built from its bond angles: the
bond from grain k to k+1 points at ``phi_k = a (1 - 2k/(n-2)) + delta + noise_k`` above the
horizontal, the turning ``a`` and tilt ``delta`` solved so that the arch spans the chosen width
and its last grain rests on the floor.  Optionally a triangular lattice of bulk grains fills the
hopper above the arch, so that a frame has about as many grains as a laboratory frame.

The classes (:class:`ArchClass`) differ in the number of grains beyond the minimum that spans the
width (more grains: a taller arch), in the width beyond D and in the bond-angle noise (more noise:
a larger angle spread, a smaller minimum angle and more defects).  With ``differ=False`` pauses are
drawn from the clog class, so no classifier can tell them apart.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.optimize import brentq

from .._validate import count, real
from ..errors import ParameterError

__all__ = ["ArchClass", "CLOG_CLASS", "PAUSE_CLASS", "synthetic_arch", "synthetic_snapshots", "TRIDISPERSE_MM"]

#: The laboratory's grain diameters, mm (d_S, d_M, d_L).
TRIDISPERSE_MM: tuple[float, float, float] = (6.0, 7.4, 8.6)


@dataclass(frozen=True)
class ArchClass:
    """How one class of synthetic arches is drawn.

    Parameters
    ----------
    extra_grains : tuple of float
        Probabilities of 1, 2, 3, ... grains beyond the fewest that can span the width.
    extra_width : (float, float)
        The width between end-grain centres is ``D + U(lo, hi) * d_L`` (units of d_L).
    angle_noise : float
        Degrees, standard deviation of the independent bond-angle noise.
    """

    extra_grains: tuple[float, ...]
    extra_width: tuple[float, float]
    angle_noise: float

    def __post_init__(self) -> None:
        p = np.asarray(self.extra_grains, float)
        if p.size == 0 or (p < 0).any() or not math.isclose(float(p.sum()), 1.0, rel_tol=1e-9):
            raise ParameterError(f"parameter 'extra_grains' must be probabilities summing to 1, got {self.extra_grains!r}")
        lo, hi = self.extra_width
        if not 0 <= lo <= hi:
            raise ParameterError(f"parameter 'extra_width' must satisfy 0 <= lo <= hi, got {self.extra_width!r}")
        real("angle_noise", self.angle_noise, nonnegative=True)


#: Permanent clogs: compact, smooth arches.
CLOG_CLASS = ArchClass(extra_grains=(0.6, 0.4), extra_width=(0.1, 0.6), angle_noise=4.0)
#: Pauses: wider, taller, more irregular arches (the paper's Fig. 4c-d tendencies).
PAUSE_CLASS = ArchClass(extra_grains=(0.45, 0.4, 0.15), extra_width=(0.2, 0.8), angle_noise=6.5)


def _chain(u0: float, v0: float, lengths: np.ndarray, phi: np.ndarray):
    u = np.concatenate([[u0], u0 + np.cumsum(lengths * np.cos(phi))])
    v = np.concatenate([[v0], v0 + np.cumsum(lengths * np.sin(phi))])
    return u, v


def synthetic_arch(rng: np.random.Generator, *, outlet_width: float, cls: ArchClass,
                   diameters=TRIDISPERSE_MM, margin: float = 0.08, max_tries: int = 200):
    """Draw one arch in the outlet frame (flat floor, v up).

    Parameters
    ----------
    rng : numpy.random.Generator
        The random stream.
    outlet_width : float
        D, same length unit as ``diameters``.
    cls : ArchClass
        Which class to draw from.
    diameters : sequence of float
        Grain diameters to draw from uniformly (length unit); the largest is d_L.
    margin : float
        Non-neighbouring grains stay at least ``(1 + margin)`` times the sum of their radii apart
        and interior grains that far from the floor and the corners, so that the chain is the only
        contact chain whatever contact tolerance below ``margin`` is used.
    max_tries : int
        Rejected draws before giving up.

    Returns
    -------
    u, v, d : numpy.ndarray
        Centres (outlet frame) and diameters of the arch grains, left to right.

    Examples
    --------
    >>> u, v, d = synthetic_arch(np.random.default_rng(1), outlet_width=33.2, cls=CLOG_CLASS)
    >>> bool(u[0] < -16.6 < 16.6 < u[-1]), bool(np.allclose(v[[0, -1]], d[[0, -1]] / 2))
    (True, True)
    """
    D = float(outlet_width)
    h = 0.5 * D
    diam = np.asarray(diameters, float)
    dL = float(diam.max())
    probs = np.asarray(cls.extra_grains, float)
    for _ in range(max_tries):
        w = D + rng.uniform(*cls.extra_width) * dL
        d_all = rng.choice(diam, size=64)
        L_all = 0.5 * (d_all[1:] + d_all[:-1])
        n_min = int(np.searchsorted(np.cumsum(L_all), 1.02 * w)) + 2
        n = n_min + 1 + int(rng.choice(probs.size, p=probs))
        d = d_all[:n]
        r = 0.5 * d
        L = L_all[: n - 1]
        base = 1.0 - 2.0 * np.arange(n - 1) / max(n - 2, 1)
        noise = np.radians(cls.angle_noise) * rng.standard_normal(n - 1)
        shift = rng.uniform(-0.15, 0.15) * dL
        u0 = -0.5 * w + shift

        def span(a, delta):
            return float(np.sum(L * np.cos(a * base + delta + noise))) - w

        def rise(delta, a):
            return r[0] + float(np.sum(L * np.sin(a * base + delta + noise))) - r[-1]

        a, delta = 0.5, 0.0
        try:
            for _ in range(6):
                if span(0.0, delta) * span(1.55, delta) > 0:
                    raise ValueError
                a = brentq(span, 0.0, 1.55, args=(delta,), xtol=1e-13)
                if rise(-0.6, a) * rise(0.6, a) > 0:
                    raise ValueError
                delta = brentq(rise, -0.6, 0.6, args=(a,), xtol=1e-13)
        except ValueError:
            continue
        phi = a * base + delta + noise
        u, v = _chain(u0, r[0], L, phi)
        if abs(span(a, delta)) > 1e-6 * w or abs(v[-1] - r[-1]) > 1e-6 * w:
            continue
        if not (u[0] <= -h and u[-1] >= h):
            continue
        inner = slice(1, n - 1)
        if (v[inner] <= (1 + margin) * r[inner]).any():
            continue
        corner_ok = True
        for cu in (-h, h):
            if (np.hypot(u[inner] - cu, v[inner]) <= (1 + margin) * r[inner]).any():
                corner_ok = False
        if not corner_ok:
            continue
        du = u[:, None] - u[None, :]
        dv = v[:, None] - v[None, :]
        dist = np.hypot(du, dv)
        rs = r[:, None] + r[None, :]
        far = np.abs(np.arange(n)[:, None] - np.arange(n)[None, :]) >= 2
        if (dist[far] <= (1 + margin) * rs[far]).any():
            continue
        return u, v, d
    raise ParameterError(f"could not draw an arch over an outlet of width {D} with grains {tuple(diam)} "
                         f"in {max_tries} tries")


def _bulk(rng, arch_u, arch_v, arch_d, *, n_bulk: int, diameters, outlet_width: float):
    """A triangular lattice of grains above the arch (about n_bulk of them)."""
    diam = np.asarray(diameters, float)
    a = float(diam.max())
    rows_h = a * math.sqrt(3) / 2
    half = max(1.5 * outlet_width, 0.5 * a * math.sqrt(2.0 * n_bulk / math.sqrt(3)))
    n_cols = int(2 * half / a) + 1
    n_rows = int(math.ceil(1.1 * n_bulk / n_cols)) + 3
    ii, jj = np.meshgrid(np.arange(n_rows), np.arange(n_cols), indexing="ij")
    u = -half + a * (jj + 0.5 * (ii % 2))
    v = 0.5 * a + rows_h * ii
    u = u.ravel()
    v = v.ravel()
    d = rng.choice(diam, size=u.size)
    # the lattice sites of grains that fit: not below the arch, not overlapping it, not in the outlet
    below = (u >= arch_u[0]) & (u <= arch_u[-1]) & (v <= np.interp(u, arch_u, arch_v) + 0.5 * a)
    du = u[:, None] - arch_u[None, :]
    dv = v[:, None] - arch_v[None, :]
    clash = (np.hypot(du, dv) < 1.02 * 0.5 * (d[:, None] + arch_d[None, :])).any(axis=1)
    keep = ~below & ~clash
    u, v, d = u[keep], v[keep], d[keep]
    order = np.argsort(v, kind="stable")[:n_bulk]
    return u[order], v[order], d[order]


def synthetic_snapshots(n_events: int, *, outlet_width: float = 3.86 * 8.6, pause_fraction: float = 0.4,
                        differ: bool = True, n_bulk: int = 0, outlet_center=(0.0, 0.0), y_up: bool = False,
                        jitter: float = 0.0, clog: ArchClass = CLOG_CLASS, pause: ArchClass = PAUSE_CLASS,
                        mean_pause: float = 1.26, seed=None):
    """A labelled snapshot table of synthetic stops, with the true arch of each.

    Parameters
    ----------
    n_events : int
        Number of stops (>= 1), event ids 0 .. n_events-1.
    outlet_width : float
        D in mm (default 3.86 d_L).
    pause_fraction : float
        Probability in [0, 1] that a stop is a pause.
    differ : bool
        True: pauses drawn from ``pause``, clogs from ``clog``; False: both from ``clog``.
    n_bulk : int
        Bulk grains added above each arch (0: the arch alone).
    outlet_center : (float, float)
        Outlet centre in the output coordinates, mm.
    y_up : bool
        Output coordinates with y up (True) or image coordinates, y down (False, default).
    jitter : float
        mm, standard deviation of Gaussian noise added to every position (a tracker's noise).
    clog, pause : ArchClass
        The two classes.
    mean_pause : float
        s, mean of the exponential pause durations (written for pauses, NaN for clogs).
    seed : int or numpy.random.SeedSequence, optional
        Seed of the random stream.

    Returns
    -------
    snapshots : pandas.DataFrame
        The snapshot table (one frame, frame 0, per event).
    truth : pandas.DataFrame
        Per event: ``event_id, outcome, arch_particles`` (true ids, left to right), ``n_grains``.

    Examples
    --------
    >>> snaps, truth = synthetic_snapshots(4, seed=3)
    >>> sorted(set(snaps["outcome"])) <= ["clog", "pause"], len(truth)
    (True, 4)
    """
    n_events = count("n_events", n_events, minimum=1)
    n_bulk = count("n_bulk", n_bulk, minimum=0)
    pf = real("pause_fraction", pause_fraction, nonnegative=True)
    if pf > 1:
        raise ParameterError(f"parameter 'pause_fraction' must be in [0, 1], got {pf!r}")
    jitter = real("jitter", jitter, nonnegative=True)
    mean_pause = real("mean_pause", mean_pause, positive=True)
    rng = np.random.default_rng(seed)
    cx, cy = (real("outlet center x", outlet_center[0]), real("outlet center y", outlet_center[1]))
    frames = []
    truth = []
    for e in range(n_events):
        is_pause = bool(rng.random() < pf)
        cls = pause if (is_pause and differ) else clog
        u, v, d = synthetic_arch(rng, outlet_width=outlet_width, cls=cls)
        n_arch = u.size
        if n_bulk:
            bu, bv, bd = _bulk(rng, u, v, d, n_bulk=n_bulk, diameters=TRIDISPERSE_MM, outlet_width=outlet_width)
            u = np.concatenate([u, bu])
            v = np.concatenate([v, bv])
            d = np.concatenate([d, bd])
        if jitter:
            u = u + jitter * rng.standard_normal(u.size)
            v = v + jitter * rng.standard_normal(v.size)
        pid = rng.permutation(u.size) + 1000 * e
        x = u + cx
        y = (v + cy) if y_up else (cy - v)
        outcome = "pause" if is_pause else "clog"
        frames.append(pd.DataFrame({
            "event_id": e, "frame": 0, "particle": pid, "x": x, "y": y, "diameter": d, "outcome": outcome,
            "pause_duration": float(rng.exponential(mean_pause)) if is_pause else float("nan"),
        }))
        truth.append({"event_id": e, "outcome": outcome, "arch_particles": pid[:n_arch].tolist(),
                      "n_grains": n_arch})
    return pd.concat(frames, ignore_index=True), pd.DataFrame(truth)
