"""Tests of the discrete Fokker-Planck operator and the quasi-stationary state.

Independent references: the exact 1D mean first-passage time by quadrature (scale and speed
densities), a separate uniform-grid central-difference discretisation with a dense eigen-solver,
and a plain Euler-Maruyama ensemble (numba loop written here, not the package's simulator).
"""
from __future__ import annotations

import math

import numba
import numpy as np
import pytest
import scipy.linalg as sla
from scipy import integrate
from threadpoolctl import ThreadpoolController

# dense LAPACK on a shared 2-core machine: one BLAS thread is much faster than an oversubscribed pool
one_blas_thread = ThreadpoolController().wrap(limits=1, user_api="blas")

from hopperflow.errors import ParameterError
from hopperflow.model.fokker_planck import assemble, make_grid, quasi_stationary
from hopperflow.model.params import LangevinParams

DT_PAPER = 1.0 / (0.89 * 3.86**2)


def params(**kw):
    base = dict(x0=90.0, tau0=0.027, delta_tilde=DT_PAPER, eps=300.0, r0=1.0, r1=3.0)
    base.update(kw)
    return LangevinParams.from_delta_tilde(**base)


PARAM_SETS = [
    params(),
    params(eps=50.0, r0=2.0, r1=5.0, r10=0.5),
    params(delta_tilde=0.03, eps=0.0, r0=1.0, r1=2.0),  # eps = 0: no pauses, y = 1 absorbs at 0 too
    params(psi="quadratic", psi_params={"a": 0.5}),
    params(psi="exponential", psi_params={"a": 0.3}, r0=0.0),
]


@pytest.mark.parametrize("par", PARAM_SETS)
def test_operator_is_a_generator_losing_mass_only_at_the_clog(par):
    op = assemble(par, make_grid(par, 600, points=[0.1 * par.x0, par.x0]))
    A = op.A.tocoo()
    off = A.row != A.col
    assert np.all(A.data[off] >= 0)
    colsum = np.asarray(op.A.sum(axis=0)).ravel()
    scale = np.abs(op.A.diagonal()).max()
    np.testing.assert_allclose(colsum, -op.exit_rate, atol=1e-12 * scale)
    # the only leaking unknowns sit beside x = 0: y = 0 always, y = 1 only when eps = 0
    leak = np.flatnonzero(op.exit_rate > 0)
    assert np.all(op.node[leak] == op.grid.i0 + 1)
    assert set(op.y[leak]) == ({0} if par.eps > 0 else {0, 1})
    # exit rate of the first y = 0 cell: Scharfetter-Gummel flux ~ (delta/x0) P(0) / w
    k = op.state(op.grid.i0 + 1, 0)
    h = op.grid.x[op.grid.i0 + 1]
    assert op.exit_rate[k] * op.grid.w[op.grid.i0 + 1] == pytest.approx(par.delta / par.x0, rel=5 * h / par.x0 + 1e-3)
    # no y = 0 unknown at x <= 0
    assert np.all(op.x[op.y == 0] > 0)


def test_total_probability_decays_by_the_clog_flux():
    par = PARAM_SETS[0]
    op = assemble(par, make_grid(par, 800))
    rng = np.random.default_rng(3)
    m = rng.random(op.size)
    dm = op.A @ m
    assert dm.sum() == pytest.approx(-(op.exit_rate @ m), rel=1e-10)


def _mfpt_1d(par):
    """Exact mean absorption time from x0 of the y = 0 diffusion (r0 = 0, Psi = 1) by quadrature:
    T(x0) = int_0^x0 s(y) M(y) dy with M(y) = int_y^inf m(z) dz, scale density s = exp(phi),
    speed density m = exp(-phi)/g and phi = -int_x0^x f/g = (x^3/3 - x0 x^2/2 + x0^3/6)/(tau0 delta x0)."""
    x0 = par.x0

    def phi(x):
        return (x**3 / 3 - x0 * x**2 / 2 + x0**3 / 6) / (par.tau0 * par.delta * x0)

    def M(y):
        return integrate.quad(lambda z: math.exp(-phi(z)) * x0 / (par.delta * z), y, 8 * x0,
                              points=[x0] if y < x0 else None, limit=400)[0]

    return integrate.quad(lambda y: math.exp(phi(y)) * M(y), 0.0, x0, limit=400, epsabs=0, epsrel=1e-9)[0]


def test_one_mode_mean_absorption_time_matches_quadrature():
    from hopperflow.model.first_passage import first_passage

    par = params(delta_tilde=0.05, r0=0.0, r1=1.0, eps=100.0)
    ref = _mfpt_1d(par)
    fp = first_passage(par, n=4000, y1_fraction=0.0)
    assert fp.mean_absorption_time == pytest.approx(ref, rel=2e-3)
    assert fp.p == pytest.approx(1.0, abs=1e-12)
    # started from the quasi-stationary state the clogging time is exactly exponential with rate
    # -lambda_1: the backward solution averaged over the mode is -1/lambda_1 (a discrete identity)
    op = assemble(par, make_grid(par, 3000))
    q = quasi_stationary(par, operator=op)
    import scipy.sparse.linalg as spla

    T = spla.spsolve(op.A.T.tocsc(), -np.ones(op.size))
    mass = np.where(op.y == 0, q.p0[op.node], q.p1[op.node]) * op.grid.w[op.node]
    assert float(T @ mass) == pytest.approx(-1.0 / q.eigenvalue, rel=1e-8)


def test_metastable_limit_decay_rate_is_inverse_mean_time():
    from hopperflow.model.first_passage import first_passage

    par = params(delta_tilde=0.02, r0=0.0, r1=1.0, eps=100.0)
    ref = _mfpt_1d(par)
    assert first_passage(par, n=3000, y1_fraction=0.0).mean_absorption_time == pytest.approx(ref, rel=2e-3)
    q = quasi_stationary(par, n=3000)
    assert -1.0 / q.eigenvalue == pytest.approx(ref, rel=0.01)
    # the large-outlet (Kramers) form pi tau0 exp(1/(6 delta_tilde)) is approached as delta_tilde -> 0,
    # with a relative correction close to 10 delta_tilde (docs/fokker_planck.md)
    ratios = []
    for d in (0.02, 0.01):
        pd = params(delta_tilde=d, r0=0.0, r1=1.0, eps=100.0)
        ratios.append(_mfpt_1d(pd) / (math.pi * pd.tau0 * math.exp(1.0 / (6.0 * d))))
    assert 1.0 < ratios[1] < ratios[0]
    assert ratios[0] - 1 == pytest.approx(0.18, abs=0.03) and ratios[1] - 1 == pytest.approx(0.098, abs=0.02)


def _dense_reference_eigenvalue(par, n):
    """Uniform grid, central differences in the density, y = 0 only (r0 = 0), dense LAPACK."""
    L = 3.0 * par.x0
    h = L / n
    x = h * np.arange(1, n + 1)            # unknowns at x_1..x_n, P(0) enters via g(0) = 0
    f, g = par.f(x), par.g(x)
    M = np.zeros((n, n))
    for i in range(n):
        # -(fP)' + (gP)'' with central differences; reflecting at L approximately by truncation
        if i > 0:
            M[i, i - 1] += f[i - 1] / (2 * h) + g[i - 1] / h**2
        if i < n - 1:
            M[i, i + 1] += -f[i + 1] / (2 * h) + g[i + 1] / h**2
        M[i, i] += -2 * g[i] / h**2
    ev = sla.eigvals(M)
    return ev[np.argmax(ev.real)].real


@one_blas_thread
def test_eigenvalue_against_independent_dense_discretisation():
    par = params(delta_tilde=0.08, r0=0.0, r1=1.0, eps=100.0)
    ref = [_dense_reference_eigenvalue(par, n) for n in (300, 600)]
    ref_extrap = ref[1] + (ref[1] - ref[0]) / 3.0  # second order: Richardson
    # with r0 = 0 the y = 0 block is invariant: its spectrum is part of the full operator's
    op = assemble(par, make_grid(par, 900))
    m0 = op.y == 0
    block = op.A[m0][:, m0].toarray()
    ev = sla.eigvals(block)
    lam = ev[np.argmax(ev.real)].real
    assert lam == pytest.approx(ref_extrap, rel=3e-3)
    small = assemble(par, make_grid(par, 200))
    full = sla.eigvals(small.A.toarray())
    sub = sla.eigvals(small.A[small.y == 0][:, small.y == 0].toarray())
    assert all(np.min(np.abs(full - v)) < 1e-7 * np.abs(sub).max() for v in sub[:20])


@pytest.mark.parametrize("par", PARAM_SETS[:4])
@one_blas_thread
def test_grid_refinement_and_dense_solver(par):
    coarse = quasi_stationary(par, n=1000)
    fine = quasi_stationary(par, n=4000)
    assert coarse.eigenvalue < 0 and fine.eigenvalue < 0
    assert coarse.eigenvalue == pytest.approx(fine.eigenvalue, rel=2e-3)
    assert coarse.mean() == pytest.approx(fine.mean(), rel=2e-3)
    assert float(fine.density @ fine.weights) == pytest.approx(1.0, abs=1e-12)
    assert np.all(fine.p0 >= 0) and np.all(fine.p1 >= 0)
    assert np.all(fine.p0[fine.x <= 0] == 0)
    small = quasi_stationary(par, n=250)
    dense = quasi_stationary(par, n=250, method="dense")
    assert dense.eigenvalue == pytest.approx(small.eigenvalue, rel=1e-9)
    np.testing.assert_allclose(dense.density, small.density, rtol=1e-6, atol=1e-9 * small.density.max())


def test_histogram_is_normalised_and_consistent():
    q = quasi_stationary(PARAM_SETS[0], n=1500)
    edges = np.linspace(q.x[0], q.x[-1], 80)
    h = q.histogram(edges)
    assert h.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.all(h >= 0)
    mids = 0.5 * (edges[1:] + edges[:-1])
    assert (h * mids).sum() == pytest.approx(q.mean(), rel=2e-3)
    with pytest.raises(ParameterError, match="edges"):
        q.histogram([1.0])


def test_no_quasi_stationary_state_is_a_clear_error():
    with pytest.raises(ParameterError, match="never returns"):
        quasi_stationary(params(r0=0.0, r1=0.0), n=300)
    with pytest.raises(ParameterError, match="confine"):
        quasi_stationary(params(delta_tilde=2.0, psi="exponential", psi_params={"a": -8.0}), n=300)
    with pytest.raises(ParameterError, match="method"):
        quasi_stationary(PARAM_SETS[0], n=300, method="qr")


# ---- Monte Carlo: histogram of surviving trajectories and the exponential tail of the clog time


@numba.njit(cache=False)
def _em_survival(n_traj, dt, seed, x0, tau0, delta, eps, r0, r1, t_snap, t_max, alpha, snap_x, t_abs):
    np.random.seed(seed)
    for k in range(n_traj):
        x = x0
        y = 1 if np.random.random() < r0 / (r0 + r1) else 0
        t = 0.0
        snap_x[k] = np.nan
        t_abs[k] = np.inf
        while t < t_max:
            xp = x if x > 0 else 0.0
            g = delta * xp / x0 + eps * y
            h = dt
            if y == 0 and g > 0:  # resolve the approach to the absorbing x = 0
                hl = (alpha * x) ** 2 / (2 * g)
                h = min(dt, max(hl, 1e-9))
            if t < t_snap <= t + h:
                snap_x[k] = x
            xn = x - x * x * (x - x0) / (tau0 * x0 * x0) * h + math.sqrt(2 * g * h) * np.random.standard_normal()
            rate = r0 * xp / x0 if y == 0 else r1 * xp / x0
            if np.random.random() < -math.expm1(-rate * h):
                y = 1 - y
            elif y == 0 and xn <= 0:
                t_abs[k] = t + h
                break
            x = xn
            t += h


@pytest.mark.slow
def test_qsd_against_langevin_ensemble():
    par = params(eps=600.0, r0=0.5, r1=3.0, delta_tilde=0.05)
    q = quasi_stationary(par, n=3000, gap=True)
    lam = q.eigenvalue
    relax = 1.0 / (abs(lam) * (q.gap - 1.0))  # time for the survivors to reach the QSD
    t_snap = 4.0 * relax  # the second mode's share has decayed to ~ e^-4
    n = 3000
    snap_x = np.empty(n)
    t_abs = np.empty(n)
    _em_survival(n, 2e-4, 20251212, par.x0, par.tau0, par.delta, par.eps, par.r0, par.r1, t_snap,
                 t_snap + 2.0 / abs(lam), 0.2, snap_x, t_abs)
    alive = snap_x[np.isfinite(snap_x)]
    assert alive.size > 400
    edges = np.array([q.x[0], 0.0, 0.1, 0.3, 0.6, 0.9, 1.2, 1.6, 4.0]) * np.array([1] + [par.x0] * 8)
    edges[0] = q.x[0]
    counts, _ = np.histogram(alive, edges)
    expected = q.histogram(edges) * alive.size
    # Pearson chi-square with 8 bins: 99.9% quantile of chi2(7) is 24.3
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert chi2 < 24.3, (counts, expected)
    # exponential tail: the rate of clogging among survivors after t_snap is -lambda_1
    late = t_abs[(t_abs > t_snap) & np.isfinite(t_abs)] - t_snap
    cens = np.count_nonzero(np.isinf(t_abs) & np.isfinite(snap_x))
    horizon = 2.0 / abs(lam)
    rate = late.size / (late.sum() + cens * horizon)  # MLE of an exponential rate with censoring
    se = rate / math.sqrt(late.size)
    assert abs(rate - abs(lam)) < 4 * se
