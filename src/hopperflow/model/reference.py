"""Plain vectorised numpy Euler-Maruyama simulation of the Langevin model: the reference of the
tests and of ``benchmarks/bench_langevin.py`` (independent of the compiled kernel, the same model
and the same segmentation)."""
from __future__ import annotations

import math

import numpy as np

from .._validate import count, real
from ..events import (DEFAULT_END_QUIET, DEFAULT_MIN_FLOW_MASS, DEFAULT_MIN_PAUSE, DEFAULT_W_ZERO,
                      _segment_settings, segment)
from .params import LangevinParams

__all__ = ["simulate_reference"]


# --------------------------------------------------------------------------------------------
def simulate_reference(params: LangevinParams, n_flows: int, *, seed, dt: float, fps: float = 130.0,
                       t_max: float = 600.0, w_zero: float = DEFAULT_W_ZERO,
                       min_pause: float = DEFAULT_MIN_PAUSE, end_quiet: float = DEFAULT_END_QUIET,
                       min_flow_mass: float = DEFAULT_MIN_FLOW_MASS, batch: int = 8192,
                       return_steps: bool = False):
    """Plain vectorised numpy Euler-Maruyama simulation of the same model (reference).

    Uniform steps ``dt`` (rounded to fill a frame), the hidden mode switched by a per-step coin
    with probability ``1 - exp(-rate dt)``, absorption when y = 0 and x <= 0, the mass sampled
    at ``fps`` and segmented by :func:`hopperflow.events.segment`.  Uses
    ``numpy.random.default_rng(seed)`` (so its random numbers differ from :func:`simulate`'s:
    the two agree in distribution only).

    Parameters
    ----------
    params : LangevinParams
        The model.
    n_flows : int
        Number of flows.
    seed : int
        Seed.
    dt : float
        Step, s.
    fps, t_max, w_zero, min_pause, end_quiet, min_flow_mass : float
        As in :func:`simulate`.
    batch : int
        Trajectories integrated together (memory: about batch * frames * 8 bytes).
    return_steps : bool
        Also return the number of trajectory-steps taken.

    Returns
    -------
    pandas.DataFrame or (pandas.DataFrame, int)
        The event table (and the step count).

    Examples
    --------
    >>> p = LangevinParams.from_delta_tilde(x0=90.0, tau0=0.02, delta_tilde=0.075, eps=60.0, r0=10.0, r1=15.0)
    >>> ev = simulate_reference(p, 5, seed=1, dt=1e-3, t_max=2.0)
    >>> int(ev["flow_id"].nunique())
    5
    """
    n_flows = count("n_flows", n_flows, minimum=1)
    dt = real("dt", dt, positive=True)
    fps = real("fps", fps, positive=True)
    t_max = real("t_max", t_max, positive=True)
    seg = _segment_settings(fps, w_zero, min_pause, end_quiet, min_flow_mass)
    rng = np.random.default_rng(seed)
    n_sub = max(1, int(math.ceil(1.0 / (fps * dt) * (1 - 1e-12))))
    h = 1.0 / (fps * n_sub)
    x0, tau0, eps = params.x0, params.tau0, params.eps
    b = params.delta / x0
    k_max = int(round(t_max * fps))
    pad = seg["l_end"] + 8
    all_series = []
    steps = 0
    const_psi = params.psi == "constant"
    c_f = 1.0 / (tau0 * x0 * x0)
    r0u, r1u, r10 = params.r0 / x0, params.r1 / x0, params.r10
    for lo in range(0, n_flows, batch):
        n = min(batch, n_flows - lo)
        g0 = params.r0
        g1 = params.r10 + params.r1
        y = (rng.random(n) * (g0 + g1) < g0) if g0 > 0 else np.zeros(n, bool)
        x = np.full(n, x0)
        m = np.zeros(n)
        ids = np.arange(n)
        mass_full = np.zeros(n)
        frames = [mass_full.copy()]
        absorbed = np.zeros(n, bool)
        for _frame in range(k_max):
            if ids.size == 0:
                break
            for _ in range(n_sub):
                xp = np.maximum(x, 0.0)
                f = (x * x) * (x0 - x) * (c_f if const_psi else c_f * params.psi_of(x))
                v = b * xp + eps * y
                xn = x + f * h + np.sqrt(2.0 * h * v) * rng.standard_normal(x.size)
                m += 0.5 * h * (x + xn)
                # rate out of the current mode: r0 x/x0 in y = 0, r10 + r1 x/x0 in y = 1 (x > 0)
                rate = np.where(y == 0, r0u, r1u) * xp + np.where(x > 0, r10 * y, 0.0)
                flip = rng.random(x.size) < -np.expm1(-h * rate)
                y = y ^ flip
                x = xn
                steps += x.size
                dead = (y == 0) & (x <= 0.0)
                if dead.any():
                    m[dead] -= 0.5 * x[dead] * h
                    x[dead] = 0.0
                    mass_full[ids[dead]] = m[dead]
                    absorbed[ids[dead]] = True
                    keep = ~dead
                    x, y, m, ids = x[keep], y[keep], m[keep], ids[keep]
            mass_full[ids] = m
            frames.append(mass_full.copy())
        series = np.stack(frames, axis=1)  # (n, frames)
        for i in range(n):
            s_i = series[i]
            if absorbed[i]:
                s_i = np.concatenate([s_i, np.full(pad, s_i[-1])])
            all_series.append(s_i)
    ev = segment(all_series, fps=fps, w_zero=w_zero, min_pause=min_pause, end_quiet=end_quiet,
                 min_flow_mass=min_flow_mass)
    return (ev, steps) if return_steps else ev
