"""The four-state model: closed forms against quadrature, convolution and Monte Carlo."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate, stats

from hopperflow import ParameterError
from hopperflow.model.fourstate import FourStateModel

PAPER = dict(p=0.595, tau_f=0.77, tau_p=1.26, m_f=69.4)


@pytest.fixture(scope="module")
def paper():
    return FourStateModel(**PAPER)


# ----------------------------------------------------------------------------- summary numbers
def test_summary_numbers_against_hand_derivation(paper):
    p, tf, tp, mf = PAPER.values()
    assert paper.mean_pauses == pytest.approx((1 - p) / p, rel=1e-14)
    assert paper.mean_mass == pytest.approx(mf / p, rel=1e-14)
    # 1/tau_+- are the roots of tf tp s^2 - (tf + tp) s + p = 0 (Vieta)
    assert paper.tau_plus * paper.tau_minus == pytest.approx(tf * tp / p, rel=1e-13)
    assert paper.tau_plus + paper.tau_minus == pytest.approx((tf + tp) / p, rel=1e-13)
    assert paper.tau_plus > max(tf, tp) and paper.tau_minus < min(tf, tp)
    # the mean of the double exponential is <N+1> tau_f + <N> tau_p
    mean_mix = paper.c * paper.tau_plus + (1 - paper.c) * paper.tau_minus
    assert mean_mix == pytest.approx(tf / p + (1 - p) / p * tp, rel=1e-13)
    assert paper.mean_clog_time == pytest.approx(tf / p + (1 - p) / p * tp, rel=1e-14)


def test_values_for_the_paper_parameters(paper):
    # the derivation (docs/fourstate.md); the paper prints tau_+ = 2.856 s, tau_- = 0.580 s and
    # c = 0.301, which is the weight 1 - c of the tau_- term (the mean then comes out right only so)
    assert paper.tau_plus == pytest.approx(2.83701, abs=1e-5)
    assert paper.tau_minus == pytest.approx(0.574756, abs=1e-6)
    assert paper.c == pytest.approx(0.697097, abs=1e-6)
    assert 1 - paper.c == pytest.approx(0.301, abs=0.003)
    assert paper.mean_pauses == pytest.approx(0.682, abs=0.002)
    assert paper.mean_mass == pytest.approx(116.7, abs=0.1)


def test_laplace_transform_of_whole_ensemble_density(paper):
    p, tf, tp = paper.p, paper.tau_f, paper.tau_p
    for s in (0.1, 0.7, 3.0):
        numeric = integrate.quad(lambda t: math.exp(-s * t) * paper.clog_time_pdf(t), 0, np.inf)[0]
        exact = p * (1 + s * tp) / ((1 + s * tf) * (1 + s * tp) - (1 - p))
        assert numeric == pytest.approx(exact, rel=1e-9)


def test_whole_ensemble_is_geometric_mixture_of_fixed_n(paper):
    t = np.array([0.05, 0.5, 1.3, 4.0, 12.0])
    mix = sum(paper.pause_count_pmf(n) * paper.clog_time_pdf(t, n_pauses=n) for n in range(80))
    np.testing.assert_allclose(mix, paper.clog_time_pdf(t), rtol=1e-12)
    mix_sf = sum(paper.pause_count_pmf(n) * paper.clog_time_sf(t, n_pauses=n) for n in range(80))
    np.testing.assert_allclose(mix_sf, paper.clog_time_sf(t), rtol=1e-12)


@pytest.mark.parametrize("n", [0, 1, 2, 3])
@pytest.mark.parametrize("tau_p", [1.26, 0.3])
def test_fixed_n_density_against_numerical_convolution(n, tau_p):
    m = FourStateModel(0.6, 0.77, tau_p, 50.0)
    flows = stats.gamma(n + 1, scale=m.tau_f)
    for t in (0.2, 1.0, 3.5, 9.0):
        if n == 0:
            ref = flows.pdf(t)
        else:
            pauses = stats.gamma(n, scale=m.tau_p)
            ref = integrate.quad(lambda s: flows.pdf(s) * pauses.pdf(t - s), 0, t, epsabs=0, epsrel=1e-11)[0]
        assert m.clog_time_pdf(t, n_pauses=n) == pytest.approx(ref, rel=1e-8)


def test_equal_time_scales_give_a_gamma_law():
    m = FourStateModel(0.5, 1.1, 1.1, 10.0)
    t = np.linspace(0.1, 110.0, 50)
    for n in (0, 5, 100):
        np.testing.assert_allclose(m.clog_time_pdf(t, n_pauses=n), stats.gamma(2 * n + 1, scale=1.1).pdf(t), rtol=1e-10)
        np.testing.assert_allclose(m.clog_time_sf(t, n_pauses=n), stats.gamma(2 * n + 1, scale=1.1).sf(t), rtol=1e-9, atol=1e-300)


@pytest.mark.parametrize("tau_p", [0.77, 1.26, 0.2, 8.0])
@pytest.mark.parametrize("n", [10, 50, 100])
def test_fixed_n_density_is_stable_for_large_n(n, tau_p):
    m = FourStateModel(0.595, 0.77, tau_p, 69.4)
    mean, var = m.clog_time_mean(n), m.clog_time_var(n)
    t = np.linspace(0.0, max(100 * m.tau_f, mean + 12 * math.sqrt(var)), 8001)
    pdf = m.clog_time_pdf(t, n_pauses=n)
    assert np.all(np.isfinite(pdf)) and np.all(pdf >= 0)
    dt = t[1] - t[0]
    assert integrate.simpson(pdf, dx=dt) == pytest.approx(1.0, abs=1e-8)
    assert integrate.simpson(t * pdf, dx=dt) == pytest.approx(mean, rel=1e-8)
    assert integrate.simpson((t - mean) ** 2 * pdf, dx=dt) == pytest.approx(var, rel=1e-6)
    cdf, sf = m.clog_time_cdf(t, n_pauses=n), m.clog_time_sf(t, n_pauses=n)
    np.testing.assert_allclose(cdf + sf, 1.0, atol=1e-12)
    assert np.all(np.diff(cdf) >= -1e-15)
    # the cdf is the integral of the pdf
    cum = integrate.cumulative_simpson(pdf, dx=dt, initial=0.0)
    np.testing.assert_allclose(cum[::80], cdf[::80], atol=1e-8)


def test_fixed_n_density_tail_has_no_cancellation():
    # far in the tail the density must decay like the slowest exponential, not turn into noise
    m = FourStateModel(0.595, 0.77, 1.26, 69.4)
    t = np.array([60.0, 70.0, 77.0])
    pdf = m.clog_time_pdf(t, n_pauses=3)
    assert np.all(pdf > 0)
    # log-density slope approaches -1/tau_p (the slower component dominates the tail)
    slope = np.diff(np.log(pdf)) / np.diff(t)
    assert np.all(slope < -1 / m.tau_p + 0.25) and np.all(slope > -1 / m.tau_p - 1e-9)


def test_pause_count_pmf_sums_to_one_and_matches_mean(paper):
    n = np.arange(400)
    pmf = paper.pause_count_pmf(n)
    assert pmf.sum() == pytest.approx(1.0, abs=1e-14)
    assert (n * pmf).sum() == pytest.approx(paper.mean_pauses, rel=1e-12)
    assert paper.pause_count_pmf(-1) == 0 and paper.pause_count_pmf(1.5) == 0
    assert paper.pause_count_sf(2) == pytest.approx(1 - pmf[:3].sum(), rel=1e-12)


def test_mass_distributions(paper):
    assert integrate.quad(paper.mass_pdf, 0, np.inf)[0] == pytest.approx(1.0, rel=1e-10)
    assert integrate.quad(lambda m: m * paper.mass_pdf(m), 0, np.inf)[0] == pytest.approx(paper.mean_mass, rel=1e-9)
    m = np.array([10.0, 100.0, 400.0])
    mix = sum(paper.pause_count_pmf(n) * paper.mass_pdf(m, n_pauses=n) for n in range(120))
    np.testing.assert_allclose(mix, paper.mass_pdf(m), rtol=1e-10)
    assert paper.mass_pdf(-1.0) == 0.0
    np.testing.assert_allclose(paper.mass_cdf(m, 2) + paper.mass_sf(m, 2), 1.0)


def test_p_equal_one_is_a_single_exponential():
    for tp in (0.5, 1.0, 2.0):
        m = FourStateModel(1.0, 1.0, tp, 5.0)
        t = np.array([0.1, 1.0, 5.0])
        np.testing.assert_allclose(m.clog_time_pdf(t), np.exp(-t), rtol=1e-12)
        assert m.mean_pauses == 0.0


# ----------------------------------------------------------------------------- hypothesis
params = st.fixed_dictionaries(
    {
        "p": st.floats(0.01, 1.0),
        "tau_f": st.floats(0.05, 20.0),
        "tau_p": st.floats(0.05, 20.0),
        "m_f": st.floats(0.1, 1e4),
    }
)


@settings(max_examples=60, deadline=None)
@given(params, st.integers(0, 30))
def test_property_densities_are_proper(kw, n):
    m = FourStateModel(**kw)
    assert 0.0 <= m.c <= 1.0
    scale = m.clog_time_mean(n) + 15 * math.sqrt(m.clog_time_var(n))
    t = np.linspace(0, scale, 7)
    for nn in (None, n):
        pdf = m.clog_time_pdf(t, n_pauses=nn)
        assert np.all(np.isfinite(pdf)) and np.all(pdf >= 0)
        cdf, sf = m.clog_time_cdf(t, n_pauses=nn), m.clog_time_sf(t, n_pauses=nn)
        np.testing.assert_allclose(cdf + sf, 1.0, atol=1e-12)
        assert np.all(np.diff(cdf) >= -1e-12)
    # normalisation and mean of the whole-ensemble density, by quadrature on the time scales
    total = integrate.quad(m.clog_time_pdf, 0, np.inf, points=None, limit=200)[0]
    assert total == pytest.approx(1.0, rel=1e-7)
    assert m.c * m.tau_plus + (1 - m.c) * m.tau_minus == pytest.approx(m.mean_clog_time, rel=1e-10)


@settings(max_examples=15, deadline=None)
@given(params, st.integers(1, 12))
def test_property_fixed_n_density_normalised(kw, n):
    m = FourStateModel(**kw)
    mean = m.clog_time_mean(n)
    total = integrate.quad(lambda t: m.clog_time_pdf(t, n_pauses=n), 0, np.inf, limit=400)[0]
    first = integrate.quad(lambda t: t * m.clog_time_pdf(t, n_pauses=n) / mean, 0, np.inf, limit=400)[0]
    assert total == pytest.approx(1.0, rel=1e-6)
    assert first == pytest.approx(1.0, rel=1e-6)


# ----------------------------------------------------------------------------- Monte Carlo
def test_sample_schema_and_structure(paper):
    ev = paper.sample(500, seed=7)
    assert list(ev.columns) == ["flow_id", "segment", "kind", "start", "duration", "mass"]
    assert ev.flow_id.nunique() == 500
    g = ev.groupby("flow_id")
    assert (g.kind.last() == "flow").all()
    # starts are cumulative durations within the flow
    expected_start = g.duration.cumsum() - ev.duration
    np.testing.assert_allclose(ev.start, expected_start, rtol=1e-12, atol=1e-12)
    assert (ev.loc[ev.kind == "pause", "mass"] == 0).all()
    pd.testing.assert_frame_equal(ev, paper.sample(500, seed=7))
    assert not ev.equals(paper.sample(500, seed=8))


def test_sample_distributions_match_predictions(paper):
    ev = paper.sample(20000, seed=11)
    per_flow = ev.groupby("flow_id").agg(T=("duration", "sum"), M=("mass", "sum"), nseg=("segment", "size"))
    n_pauses = (per_flow.nseg - 1) // 2
    T, M = per_flow["T"].to_numpy(), per_flow["M"].to_numpy()
    se_T = math.sqrt(paper.clog_time_var() / T.size)
    assert abs(T.mean() - paper.mean_clog_time) < 4 * se_T
    assert abs(M.mean() - paper.mean_mass) < 4 * paper.mean_mass / math.sqrt(M.size)
    assert stats.kstest(T, paper.clog_time_cdf).pvalue > 1e-3
    assert stats.kstest(M, paper.mass_cdf).pvalue > 1e-3
    sel = T[n_pauses.to_numpy() == 2]
    assert stats.kstest(sel, lambda t: paper.clog_time_cdf(t, n_pauses=2)).pvalue > 1e-3
    # pause counts: chi-square against the geometric law
    k = np.arange(6)
    obs = np.array([(n_pauses == i).sum() for i in k[:-1]] + [(n_pauses >= 5).sum()])
    exp = np.r_[paper.pause_count_pmf(k[:-1]), paper.pause_count_sf(4)] * T.size
    assert stats.chisquare(obs, exp).pvalue > 1e-3


# ----------------------------------------------------------------------------- fit
def test_fit_recovers_parameters_within_standard_errors():
    truth = FourStateModel(0.62, 0.9, 1.4, 75.0)
    fit = FourStateModel.fit(truth.sample(30000, seed=5))
    for name in ("p", "tau_f", "tau_p", "m_f"):
        assert abs(getattr(fit, name) - getattr(truth, name)) < 3.5 * fit.stderr[name], name
        lo, hi = fit.ci(0.999)[name]
        assert lo < getattr(truth, name) < hi
    summ = fit.summary()
    for name in ("mean_pauses", "mean_mass", "tau_plus", "tau_minus", "c", "mean_clog_time"):
        est, se = summ.loc[name, "estimate"], summ.loc[name, "stderr"]
        assert abs(est - getattr(truth, name)) < 4 * se, name
    assert fit.gof.preferred == "double-exponential"
    assert fit.gof.ks_pvalue_double > 1e-3 and fit.gof.ks_pvalue_single < 1e-6


def test_fit_standard_errors_match_the_spread_over_replicas():
    truth = FourStateModel(0.5, 1.0, 2.0, 40.0)
    fits = [FourStateModel.fit(truth.sample(1500, seed=s)) for s in range(40)]
    for name in ("p", "tau_f", "tau_p"):
        values = np.array([getattr(f, name) for f in fits])
        mean_se = np.mean([f.stderr[name] for f in fits])
        # the sample sd of 40 replicas is within ~25% of the true sd with high probability
        assert values.std(ddof=1) == pytest.approx(mean_se, rel=0.35), name


def _censor(events: pd.DataFrame, t_max: float) -> pd.DataFrame:
    """Cut every flow at t_max (as a recording that ends), marking the cut segment censored."""
    ev = events[events.start < t_max].copy()
    end = ev.start + ev.duration
    cut = end > t_max
    ev.loc[cut, "duration"] = t_max - ev.loc[cut, "start"]
    ev.loc[cut, "mass"] = ev.loc[cut, "duration"] * 69.4 / 0.77
    ev["censored"] = cut
    return ev


def test_fit_treats_right_censoring_correctly():
    truth = FourStateModel(0.595, 0.77, 1.26, 69.4)
    ev = _censor(truth.sample(30000, seed=9), t_max=1.5)
    fit = FourStateModel.fit(ev)
    assert fit.n_censored_flows > 5000
    for name in ("p", "tau_f", "tau_p", "m_f"):
        assert abs(getattr(fit, name) - getattr(truth, name)) < 4 * fit.stderr[name], name
    # treating the cut segments as complete would be biased low by far more than the error
    naive = ev.copy()
    naive["censored"] = False
    naive = naive[~((naive.kind == "pause") & ev.censored)]
    biased = FourStateModel.fit(naive)
    assert truth.tau_f - biased.tau_f > 10 * fit.stderr["tau_f"]


def test_fit_without_pauses():
    ev = FourStateModel(1.0, 0.5, 1.0, 10.0).sample(200, seed=1)
    fit = FourStateModel.fit(ev)
    assert fit.p == 1.0 and math.isnan(fit.tau_p)
    assert fit.model.mean_pauses == 0.0


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kw, word",
    [
        (dict(p=0.0), "'p'"),
        (dict(p=1.2), "'p'"),
        (dict(p=float("nan")), "'p'"),
        (dict(tau_f=-1.0), "'tau_f'"),
        (dict(tau_p=0.0), "'tau_p'"),
        (dict(tau_p=float("inf")), "'tau_p'"),
        (dict(m_f=-3.0), "'m_f'"),
        (dict(m_f="a lot"), "'m_f'"),
    ],
)
def test_bad_parameters_name_the_parameter(kw, word):
    with pytest.raises(ParameterError, match=word):
        FourStateModel(**{**PAPER, **kw})


def test_bad_arguments(paper):
    with pytest.raises(ParameterError, match="n_pauses"):
        paper.clog_time_pdf(1.0, n_pauses=-1)
    with pytest.raises(ParameterError, match="n_pauses"):
        paper.clog_time_pdf(1.0, n_pauses=1.5)
    with pytest.raises(ParameterError, match="NaN"):
        paper.clog_time_pdf([1.0, float("nan")])
    with pytest.raises(ParameterError, match="n_flows"):
        paper.sample(-3)
