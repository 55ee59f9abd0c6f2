"""Tests of the backward (first-passage) event statistics p, tau_F, tau_P, m_F, <T>.

Independent references: closed-form/quadrature limits (one mode, pure pause diffusion), internal
identities (phase sums = absorption time), grid refinement, and a plain Euler-Maruyama ensemble
written here (numba loop, the same event definitions as the module: a flow ends at x <= x_stop, a
zero-flow interval ends as a pause at x >= x_restart, the clog at x <= 0 with y = 0).  Near the
thresholds the step is refined so that the noise increment is a small fraction (alpha) of the
distance, which removes the O(sqrt(dt)) discrete-monitoring bias of hitting times.
"""
from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from scipy import integrate

from hopperflow.errors import ParameterError
from hopperflow.model.first_passage import first_passage
from hopperflow.model.fokker_planck import assemble, make_grid
from hopperflow.model.params import LangevinParams
from hopperflow.model.presets import load_preset

DT_PAPER = 1.0 / (0.89 * 3.86**2)


@numba.njit(cache=False)
def _em(n_traj, dt_max, alpha, seed, x0, tau0, delta, eps, r0, r1, r10, x_stop, x_restart, t_min, t_end,
        t_max, pi1, out):
    np.random.seed(seed)
    # out[k]: flows, total flow time, total flow mass, pauses, total pause time, clog time, short
    # interruptions, censored (per trajectory: the estimators are ratios over trajectories)
    for k in range(n_traj):
        o = out[k]
        x = x0
        y = 1 if np.random.random() < pi1 else 0
        flowing = True
        t = 0.0
        ts = 0.0     # start of the current flow segment
        t_run = 0.0  # start of the current zero-flow run
        m = 0.0      # mass of the current flow segment (flow pieces only)
        while True:
            if t > t_max:
                o[7] = 1
                break
            xp = x if x > 0 else 0.0
            g = delta * xp / x0 + eps * y
            d = x - x_stop if flowing else x_restart - x
            if (not flowing) and y == 0 and x < d:
                d = x
            h = dt_max
            if g > 0:
                hl = (alpha * d) ** 2 / (2.0 * g)
                if hl < h:
                    h = hl if hl > 1e-10 else 1e-10
            xn = x - x * x * (x - x0) / (tau0 * x0 * x0) * h + math.sqrt(2.0 * g * h) * np.random.standard_normal()
            rate = r0 * xp / x0 if y == 0 else ((r10 + r1 * xp / x0) if x > 0 else 0.0)
            flip = np.random.random() < -math.expm1(-rate * h)
            if flowing:
                m += 0.5 * (x + xn) * h
            t += h
            if flowing and xn <= x_stop:
                t_run = t
                flowing = False
            absorbed = y == 0 and xn <= 0.0
            quiet = (not flowing) and (t - t_run >= t_end)
            if absorbed or quiet:  # the clog: close the flow segment, the clog starts at t_run
                o[0] += 1; o[1] += t_run - ts; o[2] += m
                o[5] = t_run
                break
            if (not flowing) and xn >= x_restart:
                dur = t - t_run
                if dur < t_min:
                    o[6] += 1  # a short interruption: part of the flow segment
                else:
                    o[0] += 1; o[1] += t_run - ts; o[2] += m
                    o[3] += 1; o[4] += dur
                    ts = t
                    m = 0.0
                flowing = True
            if flip:
                y = 1 - y
            x = xn


def em_events(par, n_traj, seed, *, dt_max=5e-5, alpha=0.2, x_stop=0.0, x_restart=None, min_pause=0.0,
              end_quiet=math.inf, t_max=500.0):
    """Event statistics and their standard errors from a plain Euler-Maruyama ensemble."""
    xr = 0.1 * par.x0 if x_restart is None else x_restart
    pi1 = par.r0 / (par.r0 + par.r1 + par.r10)
    o = np.zeros((n_traj, 8))
    _em(n_traj, dt_max, alpha, seed, par.x0, par.tau0, par.delta, par.eps, par.r0, par.r1, par.r10,
        x_stop, xr, min_pause, end_quiet, t_max, pi1, o)
    assert o[:, 7].sum() == 0, "censored trajectories"
    n = o.shape[0]

    def ratio(A, B):
        """sum A / sum B over trajectories, with its delta-method standard error."""
        R = A.sum() / B.sum()
        return R, math.sqrt(np.var(A - R * B, ddof=1) / n) / B.mean()

    one = np.ones(n)
    return {"p": ratio(one, o[:, 0]), "tau_f": ratio(o[:, 1], o[:, 0]), "m_f": ratio(o[:, 2], o[:, 0]),
            "tau_p": ratio(o[:, 4], o[:, 3]), "mean_clog_time": ratio(o[:, 5], one), "short": o[:, 6].mean()}


def params(**kw):
    base = dict(x0=90.0, tau0=0.027, delta_tilde=DT_PAPER, eps=300.0, r0=1.0, r1=3.0)
    base.update(kw)
    return LangevinParams.from_delta_tilde(**base)


def test_phases_add_up_to_the_absorption_time_and_counts_are_consistent():
    for par in (params(), params(eps=40.0, r10=0.3), params(x0=60.0, psi="quadratic", psi_params={"a": 1.0})):
        fp = first_passage(par, n=1500)
        d = fp.details
        assert abs(d["absorption_check"]) < 1e-9 * fp.mean_absorption_time
        assert fp.mean_pauses == pytest.approx(1 / fp.p - 1, rel=1e-12)
        assert fp.mean_mass == pytest.approx(fp.m_f / fp.p, rel=1e-12)
        assert fp.mean_clog_time == pytest.approx(fp.tau_f / fp.p + fp.tau_p * fp.mean_pauses, rel=1e-12)
        assert fp.mean_absorption_time > fp.mean_clog_time
        assert 0 < fp.p < 1 and fp.tau_f > 0 and fp.tau_p > 0 and 0 < fp.m_f < fp.tau_f * 2 * par.x0


def test_grid_refinement():
    par = params(eps=40.0)
    a = first_passage(par, n=800).as_dict()
    b = first_passage(par, n=3200).as_dict()
    for k in ("p", "tau_f", "tau_p", "m_f", "mean_clog_time"):
        assert a[k] == pytest.approx(b[k], rel=2e-3), k


def test_without_hidden_mode_every_stop_is_a_clog():
    # r0 = 0 and a start in y = 0: one flow, a 1D first passage; compare with quadrature (Psi = 1)
    par = params(r0=0.0, r1=1.0, delta_tilde=0.06)
    fp = first_passage(par, n=3000, y1_fraction=0.0)
    assert fp.p == pytest.approx(1.0, abs=1e-12)
    assert math.isnan(fp.tau_p)
    x0 = par.x0

    def phi(x):
        return (x**3 / 3 - x0 * x**2 / 2 + x0**3 / 6) / (par.tau0 * par.delta * x0)

    def M(yv, w):  # int_y^inf w(z) exp(-phi(z))/g(z) dz
        return integrate.quad(lambda z: w(z) * math.exp(-phi(z)) * x0 / (par.delta * z), yv, 8 * x0,
                              points=[x0] if yv < x0 else None, limit=400)[0]

    T = integrate.quad(lambda yv: math.exp(phi(yv)) * M(yv, lambda z: 1.0), 0, x0, limit=400)[0]
    mass = integrate.quad(lambda yv: math.exp(phi(yv)) * M(yv, lambda z: z), 0, x0, limit=400)[0]
    assert fp.tau_f == pytest.approx(T, rel=2e-3)
    assert fp.mean_clog_time == pytest.approx(T, rel=2e-3)
    assert fp.m_f == pytest.approx(mass, rel=2e-3)
    # eps = 0: y = 1 also absorbs at x = 0, no pauses either
    fp0 = first_passage(params(eps=0.0), n=1000)
    assert fp0.p == pytest.approx(1.0, abs=1e-12)


def test_zero_flow_phase_of_pure_diffusion():
    # switching and drift negligible (r1 tiny, tau0 huge): a zero-flow interval in y = 1 is free
    # diffusion with D = eps between the reflecting end x_min = a and x_restart; from x = 0 its mean
    # duration is ((x_r - a)^2 - a^2) / (2 eps)
    from hopperflow.model.first_passage import _Phase

    par = LangevinParams(x0=100.0, tau0=1e6, delta=1e-6, eps=10.0, r0=0.0, r1=1e-9)
    xr, a = 2.0, -3.0
    op = assemble(par, make_grid(par, 3000, points=[xr, par.x0], x_min=a, x_max=150.0))
    kr = op.grid.index(xr)
    zero = _Phase(op, op.x < xr, [op.state(kr, 0), op.state(kr, 1)], "zero flow")
    T = zero.solve(np.ones(zero.D.size))
    start = zero.pos[op.state(op.grid.i0, 1)]
    assert T[start] == pytest.approx(((xr - a) ** 2 - a**2) / (2 * par.eps), rel=1e-3)
    # and the restart is certain
    H = zero.solve(zero.R)
    assert H[start, 1] == pytest.approx(1.0, abs=1e-6)


def test_bad_thresholds_are_rejected():
    par = params()
    with pytest.raises(ParameterError, match="x_restart"):
        first_passage(par, n=300, x_restart=0.0)
    with pytest.raises(ParameterError, match="x_restart"):
        first_passage(par, n=300, x_stop=5.0, x_restart=4.0)
    with pytest.raises(ParameterError, match="x_restart"):
        first_passage(par, n=300, x_restart=2 * par.x0)
    with pytest.raises(ParameterError, match="never returns"):
        first_passage(params(r0=0.0, r1=0.0), n=300)
    with pytest.raises(ParameterError, match="y1_fraction"):
        first_passage(par, n=300, y1_fraction=1.5)


def _compare(fp, mc, keys, z=3.5):
    for k in keys:
        mu, se = mc[k]
        assert abs(getattr(fp, k) - mu) < z * se, (k, getattr(fp, k), mu, se)


@pytest.mark.slow
def test_against_euler_maruyama_with_threshold_above_zero():
    par = params(eps=300.0, r0=1.0, r1=3.0)
    fp = first_passage(par, n=2000, x_stop=2.0, x_restart=12.0)
    mc = em_events(par, 1500, 7, dt_max=5e-5, x_stop=2.0, x_restart=12.0)
    _compare(fp, mc, ("p", "tau_f", "tau_p", "m_f", "mean_clog_time"))


#: calibrate(0.595, 0.77, 1.26, 69.4, delta_tilde=1/(0.89*3.86^2)) with the threshold definitions
#: (x_stop = 0, x_restart = 0.1 x0, switching (r0 + r1) tau_F = 10): docs/fokker_planck.md, section 7
FP_PAPER = LangevinParams(x0=115.45674027254071, tau0=0.024078749659967546, delta=41748.41923921472,
                          eps=71.1212059697182, r0=2.1365339037332136, r1=10.850479083279774)


@pytest.mark.slow
def test_threshold_calibration_of_the_paper_numbers_reproduces_them():
    assert FP_PAPER.delta_tilde == pytest.approx(DT_PAPER, rel=1e-9)
    fp = first_passage(FP_PAPER, n=4000)
    targets = {"p": 0.595, "tau_f": 0.77, "tau_p": 1.26, "m_f": 69.4}
    for k, v in targets.items():
        assert getattr(fp, k) == pytest.approx(v, rel=0.03)
    # the four-state mean clogging time follows from the same four numbers
    assert fp.mean_clog_time == pytest.approx(fp.four_state().mean_clog_time, rel=1e-9)
    mc = em_events(FP_PAPER, 2500, 20251212, dt_max=5e-5)
    _compare(fp, mc, ("p", "tau_f", "tau_p", "m_f", "mean_clog_time"))


def test_shipped_preset_records_its_first_passage_statistics():
    import tomllib
    from importlib import resources

    par = load_preset("paper-D3.86")
    assert par.delta_tilde == pytest.approx(DT_PAPER, rel=1e-6)
    meta = tomllib.loads((resources.files("hopperflow") / "data" / "presets" / "paper-D3.86.toml").read_text())["meta"]
    assert "first_passage" in meta, "the shipped preset must record its first-passage statistics"
    fp = first_passage(par, n=4000)
    for k, v in meta["first_passage"].items():
        assert getattr(fp, k) == pytest.approx(v, rel=1e-3), k


def test_talbot_matrix_exponential_against_expm_multiply():
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from hopperflow.model.first_passage import _Phase, _expm_talbot

    par = params()
    op = assemble(par, make_grid(par, 120, points=[9.0, par.x0]))
    kr = op.grid.index(9.0)
    zero = _Phase(op, op.x < 9.0, [op.state(kr, 0), op.state(kr, 1)], "zero flow")
    B = zero.A_DD
    E = np.zeros((zero.D.size, 2))
    E[zero.pos[op.state(op.grid.i0, 1)], 0] = 1.0
    E[zero.pos[op.state(op.grid.i0 + 3, 0)], 1] = 1.0
    eye = sp.identity(B.shape[0], format="csc", dtype=complex)
    for t in (0.003, 0.05):  # expm_multiply (scaling and squaring) is slow for this stiff matrix beyond
        ref = spla.expm_multiply(B * t, E)
        got = _expm_talbot(lambda z: spla.splu((z * eye - B).tocsc()), B, E, t)
        assert np.abs(got - ref).max() < 1e-12  # the columns start as unit vectors


def test_duration_rules_reduce_to_the_plain_definitions():
    par = params(eps=40.0)
    plain = first_passage(par, n=800)
    same = first_passage(par, n=800, min_pause=0.0, end_quiet=1e6)
    for k in ("p", "tau_f", "tau_p", "m_f", "mean_clog_time"):
        assert getattr(same, k) == pytest.approx(getattr(plain, k), rel=1e-8), k
    ruled = first_passage(par, n=800, min_pause=0.05)
    assert ruled.p > plain.p and ruled.tau_f > plain.tau_f and ruled.tau_p > plain.tau_p
    assert abs(ruled.details["absorption_check"]) < 1e-9 * ruled.mean_absorption_time
    # merging short interruptions conserves the total flow time + pause time
    assert ruled.mean_clog_time == pytest.approx(plain.mean_clog_time, rel=1e-8)
    with pytest.raises(ParameterError, match="end_quiet"):
        first_passage(par, n=300, min_pause=1.0, end_quiet=0.5)


@pytest.mark.slow
def test_duration_rules_against_euler_maruyama():
    # the segmentation's rules: pauses shorter than min_pause are part of the flow, a zero-flow
    # interval of end_quiet is the clog (here short, so that the rule acts often)
    par = params(eps=300.0, r0=1.0, r1=3.0)
    kw = dict(x_stop=2.0, x_restart=12.0, min_pause=0.05, end_quiet=2.0)
    fp = first_passage(par, n=2000, **kw)
    mc = em_events(par, 2000, 7, dt_max=5e-5, **kw)
    _compare(fp, mc, ("p", "tau_f", "tau_p", "m_f", "mean_clog_time"))
    assert mc["short"] > 0.5  # the rule is exercised


@pytest.mark.slow
def test_mean_clogging_time_against_the_segmented_simulator():
    # the package's simulator (issue 3) with the segmentation's Markov rules only (no restart-mass
    # criterion, 1 ms frames so the five-frame smoothing is short): the clogging time -- the start of
    # the final zero-flow run -- must agree with the backward solution under the same rules
    from hopperflow.model import langevin  # ours: a missing module fails, it does not skip
    par = load_preset("paper-D3.86")
    res = langevin.simulate(par, 3000, seed=11, min_flow_mass=0.0, fps=1000.0, w_zero=4.0, min_pause=0.1,
                            end_quiet=5.0)
    ev = res.events
    assert not ev["censored"].any()
    T = ev.groupby("flow_id")["duration"].sum().to_numpy()
    fp = first_passage(par, n=3000, x_stop=4.0, x_restart=4.1, min_pause=0.1, end_quiet=5.0)
    se = T.std(ddof=1) / math.sqrt(T.size)
    assert abs(T.mean() - fp.mean_clog_time) < 3.5 * se
