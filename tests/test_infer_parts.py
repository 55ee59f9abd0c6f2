"""The parts of `hopperflow infer`: prior, features, moments, emulator, bank, simulation cache, checks, command.

Every reference is computed here, independently of the code under test: by hand (the event and
mass-series features), by numpy / pandas / scipy (moments, KS distances, integrals), or by a plain
re-simulation with :func:`hopperflow.model.langevin.simulate` (a bank point).
"""
from __future__ import annotations

import math
import re
import shutil
import warnings

import numpy as np
import pandas as pd
import pytest
from scipy import integrate, stats

from hopperflow.cli import main
from hopperflow.errors import DataFileError, ParameterError
from hopperflow.events import event_definition, with_event_definition
from hopperflow.fit import emulator as emu
from hopperflow.fit import ppc
from hopperflow.fit.bank import build_bank, read_bank, write_bank
from hopperflow.fit.features import FEATURES, event_features, flow_features, moments, until_clog, w_features
from hopperflow.fit.infer import observe
from hopperflow.fit.prior import Bound, Prior, default_prior, read_prior
from hopperflow.fit.simcache import SimTask, dataset_samples, run_simulations
from hopperflow.io.events import read_events, write_events
from hopperflow.io.mass import write_mass
from hopperflow.model.langevin import simulate
from hopperflow.model.params import LangevinParams
from hopperflow.model.presets import load_preset
from hopperflow.segmentation import Segmentation

PRESET = load_preset("paper-D3.86")
PRESET_THETA = {"x0": PRESET.x0, "tau0": PRESET.tau0, "delta_tilde": PRESET.delta_tilde, "eps": PRESET.eps,
                "r0": PRESET.r0, "r1": PRESET.r1, "a": PRESET.psi_params["a"]}
# the tiny bank of the tests (build_bank's own minimums: 10 points, 100 flows)
BANK_SETTINGS = dict(n_points=10, n_flows=200, n_w=50, chunk=5, seed=0, serial=True)


def _tiny_prior() -> Prior:
    return Prior(bounds={k: Bound(v / 1.05, v * 1.05) for k, v in PRESET_THETA.items()}, psi="backstop")


def _build(prior, definition, out, **changes):
    with warnings.catch_warnings():
        # scipy: "The balance properties of Sobol' points require n to be a power of 2" (10 points)
        warnings.filterwarnings("ignore", message=".*balance properties of Sobol", category=UserWarning)
        return build_bank(prior, definition, out, **{**BANK_SETTINGS, **changes})


@pytest.fixture(scope="module")
def tiny_bank(tmp_path_factory):
    out = tmp_path_factory.mktemp("bank") / "bank"
    prior = _tiny_prior()
    return out, _build(prior, Segmentation(), out), prior


def _lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.strip()]


# ================================================================================ 1. prior

def test_log_bound_round_trip_and_unit_points():
    b = Bound(0.5, 8.0)
    assert b.scale == "log"
    v = np.geomspace(0.5, 8.0, 17)
    np.testing.assert_allclose(b.from_unit(b.to_unit(v)), v, rtol=1e-13)
    # by hand: log-uniform => u is linear in log v; the geometric midpoint sqrt(0.5 * 8) = 2 is u = 1/2,
    # and 1 = 0.5 * 2 is a quarter of the way (log 2 of log 16)
    np.testing.assert_allclose(b.to_unit([0.5, 1.0, 2.0, 8.0]), [0.0, 0.25, 0.5, 1.0], atol=1e-14)
    np.testing.assert_allclose(b.from_unit([0.0, 0.75, 1.0]), [0.5, 4.0, 8.0], rtol=1e-13)
    lin = Bound(-1.0, 3.0, "linear")
    np.testing.assert_allclose(lin.to_unit([-1.0, 0.0, 3.0]), [0.0, 0.25, 1.0], atol=1e-15)
    np.testing.assert_allclose(lin.from_unit([0.5]), [1.0])


@pytest.mark.parametrize("low, high, scale", [(0.5, 8.0, "log"), (50.0, 300.0, "log"), (0.005, 0.05, "log"),
                                              (-1.0, 3.0, "linear")])
def test_bound_variance_against_numerical_integration(low, high, scale):
    if scale == "log":
        def density(x):
            return 1.0 / (x * math.log(high / low))
    else:
        def density(x):
            return 1.0 / (high - low)
    m0 = integrate.quad(density, low, high, epsabs=0, epsrel=1e-12)[0]
    m1 = integrate.quad(lambda x: x * density(x), low, high, epsabs=0, epsrel=1e-12)[0]
    m2 = integrate.quad(lambda x: x * x * density(x), low, high, epsabs=0, epsrel=1e-12)[0]
    assert m0 == pytest.approx(1.0, rel=1e-10)
    assert Bound(low, high, scale).variance == pytest.approx(m2 - m1**2, rel=1e-8)


def test_bound_variance_against_monte_carlo():
    b = Bound(50.0, 300.0)
    x = b.from_unit(np.random.default_rng(7).random(400_000))
    # standard error of a sample variance: sqrt((mu4 - s^4) / n)
    s2 = x.var()
    se = math.sqrt((np.mean((x - x.mean()) ** 4) - s2**2) / x.size)
    assert abs(b.variance - s2) < 4 * se


def test_bound_rejects_bad_bounds():
    with pytest.raises(ParameterError, match="high"):
        Bound(2.0, 2.0)
    with pytest.raises(ParameterError, match="scale"):
        Bound(1.0, 2.0, "cubic")
    with pytest.raises(ParameterError):
        Bound(-1.0, 2.0, "log")


def test_prior_sample_inside_bounds_with_log_mean_at_midpoint():
    prior = default_prior()
    assert prior.names == ("x0", "tau0", "delta_tilde", "eps", "r0", "r1", "a")
    n = 4000
    theta = prior.sample(n, seed=3)
    assert theta.shape == (n, 7)
    for j, name in enumerate(prior.names):
        b = prior.bounds[name]
        assert np.all((theta[:, j] >= b.low) & (theta[:, j] <= b.high)), name
        # log v is uniform on [log low, log high]: mean at the midpoint, sd = width / sqrt(12)
        width = math.log(b.high) - math.log(b.low)
        se = width / math.sqrt(12 * n)
        assert abs(np.log(theta[:, j]).mean() - 0.5 * (math.log(b.low) + math.log(b.high))) < 4 * se, name
    assert np.array_equal(prior.sample(5, seed=3), theta[:5])       # seeded
    assert bool(np.all(prior.contains(theta)))
    assert not prior.contains(np.array([[400.0, 0.01, 0.1, 50.0, 5.0, 5.0, 1.0]]))[0]   # x0 above 300


def test_prior_params_and_theta_of():
    prior = Prior(r10=0.5)
    theta = np.array([100.0, 0.02, 0.08, 50.0, 5.0, 7.0, 1.2])
    p = prior.params(theta)
    assert isinstance(p, LangevinParams)
    assert p.delta_tilde == pytest.approx(0.08, rel=1e-12)
    assert p.delta == pytest.approx(0.08 * 100.0**2 / 0.02, rel=1e-12)    # delta = delta_tilde x0^2 / tau0 = 40000
    assert (p.x0, p.tau0, p.eps, p.r0, p.r1, p.r10) == (100.0, 0.02, 50.0, 5.0, 7.0, 0.5)
    assert p.psi == "backstop" and p.psi_params == {"a": 1.2}
    np.testing.assert_allclose(prior.theta_of(p), theta, rtol=1e-12)
    # and the other way round, from the shipped preset
    back = prior.params(prior.theta_of(PRESET))
    for k in ("x0", "tau0", "delta", "eps", "r0", "r1"):
        assert getattr(back, k) == pytest.approx(getattr(PRESET, k), rel=1e-12), k
    assert back.psi_params == PRESET.psi_params
    # a family without parameters has six
    p0 = Prior(psi="constant")
    assert p0.names == ("x0", "tau0", "delta_tilde", "eps", "r0", "r1")
    assert p0.params(theta[:6]).psi == "constant"


def test_read_prior_changed_bounds(tmp_path):
    path = tmp_path / "prior.toml"
    path.write_text('psi = "backstop"\n[x0]\nlow = 80.0\nhigh = 200.0\n\n[r0]\nlow = 2.0\nhigh = 10.0\n'
                    'scale = "linear"\n')
    prior = read_prior(path)
    assert prior.bounds["x0"] == Bound(80.0, 200.0, "log")
    assert prior.bounds["r0"] == Bound(2.0, 10.0, "linear")
    # the others keep the defaults of the module docstring: tau0 5 - 50 ms, delta_tilde 0.04 - 0.15
    assert prior.bounds["tau0"] == Bound(0.005, 0.05, "log")
    assert prior.bounds["delta_tilde"] == Bound(0.04, 0.15, "log")
    assert prior.psi == "backstop" and prior.r10 == 0.0
    # a prior written from a Prior's own bounds reads back equal
    tiny = _tiny_prior()
    path2 = tmp_path / "tiny.toml"
    path2.write_text(_prior_toml(tiny))
    assert read_prior(path2) == tiny


def _prior_toml(prior: Prior) -> str:
    text = f'psi = "{prior.psi}"\n'
    for name, b in prior.bounds.items():
        text += f'[{name}]\nlow = {b.low!r}\nhigh = {b.high!r}\nscale = "{b.scale}"\n'
    return text


def test_read_prior_errors(tmp_path):
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[x0]\nlow = 80.0\nhigh = 200.0\n[foo]\nlow = 1.0\nhigh = 2.0\n")
    with pytest.raises(ParameterError, match="foo") as exc:
        read_prior(unknown)
    assert "unknown.toml" in str(exc.value)
    for low, high in ((200.0, 80.0), (80.0, 80.0)):
        bad = tmp_path / "inverted.toml"
        bad.write_text(f"[x0]\nlow = {low}\nhigh = {high}\n")
        with pytest.raises(ParameterError, match=r"x0.*high") as exc:
            read_prior(bad)
        assert "inverted.toml" in str(exc.value)
    no_a = tmp_path / "constant.toml"
    no_a.write_text('psi = "constant"\n[a]\nlow = 0.5\nhigh = 2.0\n')
    with pytest.raises(ParameterError, match="'a'"):
        read_prior(no_a)
    not_toml = tmp_path / "prior.toml"
    not_toml.write_text("this is = = not [ toml\n")
    with pytest.raises(DataFileError, match="not a TOML"):
        read_prior(not_toml)
    with pytest.raises(DataFileError, match="no such file"):
        read_prior(tmp_path / "absent.toml")


# ================================================================================ 2. event features

def _hand_events() -> pd.DataFrame:
    rows = [  # flow_id, segment, kind, start, duration, mass, censored
        (3, 0, "flow", 0.0, 2.0, 150.0, False),
        (5, 0, "flow", 0.0, 0.2, 10.0, False),
        (5, 1, "pause", 0.2, 0.1, 0.5, False),
        (5, 2, "flow", 0.3, 1.0, 60.0, False),
        (5, 3, "pause", 1.3, 0.5, -0.2, False),
        (5, 4, "flow", 1.8, 0.3, 20.0, False),
        (7, 0, "flow", 0.0, 1.0, 50.0, False),     # cut by the end of the recording: dropped
        (7, 1, "pause", 1.0, 0.3, 0.0, False),
        (7, 2, "flow", 1.3, 0.5, 30.0, True),
        (8, 0, "flow", 0.0, 0.24, 12.0, False),
        (8, 1, "pause", 0.24, 2.0, 0.1, False),
        (8, 2, "flow", 2.24, 0.8, 40.0, False),
    ]
    return pd.DataFrame(rows, columns=["flow_id", "segment", "kind", "start", "duration", "mass", "censored"])


def test_event_features_by_hand():
    f = event_features(_hand_events())
    assert f.index.tolist() == [3, 5, 8]
    # by hand; "short" is < 0.25 s
    expected = {
        "n_pauses": [0, 2, 1],
        "no_pause": [1, 0, 0],
        "one_pause": [0, 0, 1],
        "short_pauses": [0, 1, 0],                                   # 0.1 s (flow 5)
        "flow_time": [2.0, 0.2 + 1.0 + 0.3, 0.24 + 0.8],
        "log_flow": [math.log(2.0), math.log(0.2 * 1.0 * 0.3), math.log(0.24 * 0.8)],
        "pause_time": [0.0, 0.6, 2.0],
        "log_pause": [0.0, math.log(0.1 * 0.5), math.log(2.0)],
        "mass": [150.0, 10.0 + 0.5 + 60.0 - 0.2 + 20.0, 52.1],
        "short_flows": [0, 1, 1],                                    # 0.2 s (flow 5), 0.24 s (flow 8)
    }
    assert list(f.columns) == list(expected)
    for name, want in expected.items():
        np.testing.assert_allclose(f[name].to_numpy(), want, rtol=1e-12, atol=1e-12, err_msg=name)


def test_dataset_samples_by_hand():
    s = dataset_samples(_hand_events(), None)
    np.testing.assert_array_equal(s["pause_count"], [0, 2, 1])
    np.testing.assert_allclose(s["pause_duration"], [0.1, 0.5, 2.0])
    np.testing.assert_allclose(s["flow_duration"], [2.0, 0.2, 1.0, 0.3, 0.24, 0.8])
    np.testing.assert_allclose(s["clog_time"], [2.0, 2.1, 3.04])
    np.testing.assert_allclose(s["mass"], [150.0, 90.3, 52.1])
    assert s["w"].size == 0


# ================================================================================ 3. flow-rate features

FPS = 10.0


def _hand_mass():
    """Flow 10: M = 2 k (W = 20 m_L/s) to frame 12, then a jump of 1000 m_L (after its clog at 1.0 s);
    flow 11: M = k (W = 10), 20 frames; flow 12: M = 3 k, 12 frames."""
    k10 = np.arange(30.0)
    m10 = 2.0 * k10 + np.where(k10 >= 13, 1000.0, 0.0)
    m11 = np.arange(20.0)
    m12 = 3.0 * np.arange(12.0)
    return [10, 11, 12], np.array([0, 30, 50, 62]), np.concatenate([m10, m11, m12])


def test_until_clog_and_w_features_by_hand():
    ids, offs, m = _hand_mass()
    ends = {10: 1.0, 11: 5.0}     # flow 12 has no end (not a complete flow)
    from hopperflow.events import flow_rate

    w = flow_rate(m, FPS, offsets=offs)
    keep, which, end = until_clog(w, np.array(ids), offs, FPS, ends)
    # a full five-frame window is frames 2 .. n-3; flow 10 ends at t = 1.0 s = frame 10, flow 11
    # after its series (frame 17 is its last full window)
    want = np.zeros(62, bool)
    want[2:11] = True
    want[30 + 2:30 + 18] = True
    np.testing.assert_array_equal(keep, want)
    np.testing.assert_array_equal(which, np.repeat([0, 1, 2], [30, 20, 12]))
    np.testing.assert_array_equal(end, [1.0, 5.0, -np.inf])
    np.testing.assert_allclose(w[keep], np.r_[np.full(9, 20.0), np.full(16, 10.0)], rtol=1e-12)

    f = w_features(ids, offs, m, FPS, ends)
    assert f.index.tolist() == ids
    # w2 = W^2 (kept frames) / fps: flow 10 400 * 9 / 10, flow 11 100 * 16 / 10; w3 likewise with W^3
    np.testing.assert_allclose(f.loc[10].to_numpy(), [400.0 * 9 / 10, 8000.0 * 9 / 10], rtol=1e-12)
    np.testing.assert_allclose(f.loc[11].to_numpy(), [100.0 * 16 / 10, 1000.0 * 16 / 10], rtol=1e-12)
    assert np.isnan(f.loc[12]).all()


def test_flow_features_joins_the_mass_series_of_complete_flows():
    ev = pd.DataFrame({"flow_id": [10, 10, 10, 11, 12], "segment": [0, 1, 2, 0, 0],
                       "kind": ["flow", "pause", "flow", "flow", "flow"], "start": [0.0, 0.6, 0.8, 0.0, 0.0],
                       "duration": [0.6, 0.2, 0.2, 1.5, 0.5], "mass": [12.0, 0.0, 4.0, 30.0, 15.0],
                       "censored": [False, False, False, True, False]})
    ids, offs, m = _hand_mass()
    nfr = np.diff(offs)
    mass = pd.DataFrame({"flow_id": np.repeat(ids, nfr), "frame": np.concatenate([np.arange(n) for n in nfr]),
                         "mass": m})
    ff = flow_features(ev, mass.iloc[::-1], fps=FPS)          # any row order
    t = ff.table
    assert t.index.tolist() == [10, 12]                        # flow 11 is censored
    # flow 10's last flow segment ends at 0.8 + 0.2 = 1.0 s: frames 2..10 at W = 20
    np.testing.assert_allclose(t.loc[10, ["w2", "w3"]].to_numpy(float), [360.0, 7200.0], rtol=1e-12)
    # flow 12's series (frames 2..8 at W = 30 up to its end at 0.5 s -> frames 2..5) counts too
    np.testing.assert_allclose(t.loc[12, ["w2", "w3"]].to_numpy(float), [900.0 * 4 / 10, 27000.0 * 4 / 10],
                               rtol=1e-12)
    assert ff.n_flows == 2 and ff.n_w == 2
    no_mass = flow_features(ev)
    assert no_mass.n_w == 0 and np.isnan(no_mass.table["w2"]).all()
    other = mass.assign(flow_id=mass["flow_id"] + 1000)
    with pytest.raises(ParameterError, match="other flows"):
        flow_features(ev, other, fps=FPS)


# ================================================================================ 4. moments

def test_moments_complete_data_against_numpy():
    f = np.random.default_rng(4).normal(size=(50, 4)) @ np.array([[1, 0.5, 0, 0], [0, 1, 0.2, 0],
                                                                 [0, 0, 1, -0.3], [0, 0, 0, 2.0]])
    mean, cov, n = moments(f)
    np.testing.assert_allclose(mean, f.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(cov, np.cov(f, rowvar=False), rtol=1e-10, atol=1e-14)
    np.testing.assert_array_equal(n, [50, 50, 50, 50])


def test_moments_pairwise_with_nested_missing_rows():
    """Columns available on nested sets of rows (as the W features on the flows with a mass series):
    pandas' pairwise-complete covariance is the reference."""
    rng = np.random.default_rng(5)
    f = rng.normal(size=(60, 4)) + np.array([1.0, -2.0, 3.0, 0.5])
    f[:, 1] += 0.7 * f[:, 0]
    f[:, 3] += 0.5 * f[:, 2] - 0.4 * f[:, 0]
    f[40:, 1] = np.nan
    f[20:, 2:] = np.nan
    mean, cov, n = moments(f)
    np.testing.assert_array_equal(n, [60, 40, 20, 20])
    np.testing.assert_allclose(mean, np.nanmean(f, axis=0), rtol=1e-12)
    np.testing.assert_allclose(cov, pd.DataFrame(f).cov().to_numpy(), rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(np.diag(cov), np.nanvar(f, axis=0, ddof=1), rtol=1e-10)
    # a column of no value: NaN mean, count 0, zero covariance
    g = np.column_stack([f[:, 0], np.full(60, np.nan)])
    mean, cov, n = moments(g)
    assert np.isnan(mean[1]) and n[1] == 0 and np.all(cov[1] == 0)


# ================================================================================ 5. emulator

NAMES5 = ("n_pauses", "no_pause", "flow_time", "log_flow", "log_pause")


def _true_means(u):
    """Means whose transforms (emulator.TRANSFORMS: log, logit, log, per_flow, per_pause) are
    quadratics in u, written out here: log(k + 1e-3), logit(q), log(m + 1e-3), m / (1 + k), m / (k + 1e-3)."""
    u0, u1, u2 = u[:, 0], u[:, 1], u[:, 2]
    k = np.exp(0.2 + 0.5 * u0 - 0.3 * u1**2 + 0.2 * u0 * u2) - 1e-3
    q = 1.0 / (1.0 + np.exp(-(-0.5 + u1 - 0.4 * u2**2)))
    ft = np.exp(0.5 + 0.3 * u2 + 0.2 * u0 * u1) - 1e-3
    lf = (-0.8 + 0.4 * u0 - 0.1 * u1 * u2) * (1.0 + k)
    lp = (-1.0 + 0.3 * u1) * (k + 1e-3)
    return np.column_stack([k, q, ft, lf, lp])


def _true_cov():
    sd = np.array([0.9, 0.45, 1.2, 0.8, 0.6])
    r = np.eye(5)
    for (i, j), v in {(0, 1): -0.6, (0, 3): 0.4, (1, 2): 0.3, (2, 3): 0.5, (3, 4): -0.2, (0, 4): 0.5}.items():
        r[i, j] = r[j, i] = v
    assert np.linalg.eigvalsh(r).min() > 0.05
    return r * np.outer(sd, sd)


def test_emulator_recovers_noiseless_means_and_constant_covariance():
    rng = np.random.default_rng(8)
    u, ut = rng.random((150, 3)), rng.random((40, 3))
    c = _true_cov()
    covs = np.repeat(c[None], 150, axis=0)
    em = emu.fit_emulator(u, _true_means(u), covs, np.full((150, 5), 1e6), names=NAMES5)
    mean, cov, err = em.predict(ut)
    np.testing.assert_allclose(mean, _true_means(ut), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(cov, np.repeat(c[None], 40, axis=0), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(cov, np.swapaxes(cov, 1, 2), atol=1e-14)
    assert np.linalg.eigvalsh(cov).min() > 0
    assert err.shape == (40, 5, 5) and np.all(np.linalg.eigvalsh(err) > -1e-15)


def test_emulator_with_noisy_moments_within_their_standard_errors():
    """Means with the sampling noise of n = 400 flows of per-flow covariance C, covariances the sample
    covariances of 60 flows: the emulated means stay within the standard error sqrt(C_jj / n) of the
    truth (a fit over 200 points averages the noise), and every emulated covariance is a covariance."""
    rng = np.random.default_rng(9)
    npts, nflow, ncov = 200, 400, 60
    c = _true_cov()
    lc = np.linalg.cholesky(c)
    u, ut = rng.random((npts, 3)), rng.random((300, 3))
    mean = _true_means(u) + (rng.normal(size=(npts, 5)) @ lc.T) / math.sqrt(nflow)
    covs = np.array([np.cov(rng.normal(size=(ncov, 5)) @ lc.T, rowvar=False) for _ in range(npts)])
    em = emu.fit_emulator(u, mean, covs, np.full((npts, 5), nflow), names=NAMES5)
    pm, pc, _ = em.predict(ut)
    se = np.sqrt(np.diag(c) / nflow)
    z = (pm - _true_means(ut)) / se
    assert np.sqrt(np.mean(z**2)) < 1.0, np.sqrt(np.mean(z**2, axis=0))
    assert np.abs(z).max() < 4.0
    np.testing.assert_allclose(pc, np.swapaxes(pc, 1, 2), atol=1e-12)
    assert np.linalg.eigvalsh(pc).min() > 0
    # the transformed means are quadratics: cross-validation picks degree 2 (10 basis functions)
    assert em.degree == 2
    # per point, a sample of 60 flows has an sd of log sd of 1 / sqrt(2 * 59) = 0.09 and of a correlation
    # (1 - rho^2) / sqrt(60) <= 0.13; a fit of 10 basis functions to 200 points averages that down by
    # about sqrt(10 / 200) = 0.22, to RMS errors of ~0.02 and <= 0.03: bound them by 0.05
    sd = np.sqrt(np.diagonal(pc, axis1=1, axis2=2))
    assert np.sqrt(np.mean(np.log(sd / np.sqrt(np.diag(c))) ** 2)) < 0.05
    r_true = c / np.outer(np.sqrt(np.diag(c)), np.sqrt(np.diag(c)))
    assert np.sqrt(np.mean((pc / (sd[:, :, None] * sd[:, None, :]) - r_true) ** 2)) < 0.05
    # its own error: the held-out residual variance of a transformed mean is the bank's noise (the model is
    # exact), which the emulator computes by the delta method; their ratio has an SE of ~ sqrt(2 / 200) = 0.1
    assert np.all((em.cv_g / em.noise_g > 0.6) & (em.cv_g / em.noise_g < 1.6)), em.cv_g / em.noise_g


def test_local_emulator_error_does_not_inherit_the_noises_correlation():
    """An exact model (quadratic transformed means) whose bank means carry strongly correlated noise
    (rho = -0.9, as pause count and the share of flows without a pause): the held-out residuals are
    pure noise, so the neighbourhood error model, once the noise's whole covariance is taken off, is
    small against the noise in every direction. Taking off only the noise's diagonal (the emulator
    until 2026-12-22) leaves the noise's covariance, -0.9 of its scale, as an error correlation."""
    rng = np.random.default_rng(12)
    npts, nflow = 900, 500   # >= LOCAL_MIN points: the neighbourhood error model
    names = ("flow_time", "mass")
    u = rng.random((npts, 2))
    g = np.column_stack([1.0 + 0.5 * u[:, 0] + 0.2 * u[:, 1] ** 2, 2.0 - 0.3 * u[:, 1] + 0.1 * u[:, 0] * u[:, 1]])
    m = np.exp(g) - emu._TINY
    sd1 = 0.8 * m                             # per-flow sds of an exponential-like feature
    rho = -0.9
    cov = np.empty((npts, 2, 2))
    cov[:, 0, 0], cov[:, 1, 1] = sd1[:, 0] ** 2, sd1[:, 1] ** 2
    cov[:, 0, 1] = cov[:, 1, 0] = rho * sd1[:, 0] * sd1[:, 1]
    lc = np.linalg.cholesky(cov)
    mean = m + np.einsum("nij,nj->ni", lc, rng.normal(size=(npts, 2))) / math.sqrt(nflow)
    em = emu.fit_emulator(u, mean, cov, np.full((npts, 2), nflow), names=names)
    assert em.err_local is not None
    # the transformed noise of one bank mean: (0.8^2 / n) with correlation rho, per point
    noise_g = 0.64 / nflow
    off = np.median(em.err_local[:, 0, 1]) / noise_g
    diag = np.median(np.diagonal(em.err_local, axis1=1, axis2=2), axis=0) / noise_g
    # 100 neighbours estimate a second moment to about sqrt(2 / 100) = 0.14 of the noise; the
    # projection onto positive semi-definite matrices adds a little: bound the medians by 0.25
    assert abs(off) < 0.25, off
    assert np.all(diag < 0.25), diag


def test_inverse_transform_jacobian_by_finite_differences():
    rng = np.random.default_rng(10)
    g = np.column_stack([rng.normal(0.0, 0.5, 6), rng.normal(0.0, 1.0, 6), rng.normal(0.5, 0.3, 6),
                         rng.normal(-1.0, 0.3, 6), rng.normal(-0.8, 0.3, 6)])
    m, jac = emu._inv(NAMES5, g)
    h = 1e-6
    fd = np.empty_like(jac)
    for j in range(5):
        e = np.zeros(5)
        e[j] = h
        fd[:, :, j] = (emu._inv(NAMES5, g + e)[0] - emu._inv(NAMES5, g - e)[0]) / (2 * h)
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-9)
    # the per-flow and per-pause means depend on n_pauses' transform: off-diagonal terms exist
    assert np.all(np.abs(jac[:, 3, 0]) > 1e-3) and np.all(np.abs(jac[:, 4, 0]) > 1e-3)
    # and _inv inverts _fwd
    np.testing.assert_allclose(emu._fwd(NAMES5, m), g, rtol=1e-10, atol=1e-12)


def test_legendre_basis_by_hand():
    u = np.array([[0.0, 0.25, 1.0]])
    exps = emu._exponents(3, 2)
    assert exps.shape == (10, 3)          # 1 + 3 + 6 monomials of total degree <= 2 in 3 variables
    b = emu._basis(u, exps)
    z = 2 * u[0] - 1                      # P1 = z, P2 = (3 z^2 - 1) / 2
    p1, p2 = z, (3 * z**2 - 1) / 2
    by_hand = {(0, 0, 0): 1.0, (1, 0, 0): p1[0], (0, 2, 0): p2[1], (1, 0, 1): p1[0] * p1[2], (0, 1, 1): p1[1] * p1[2]}
    for e, want in by_hand.items():
        row = int(np.flatnonzero((exps == e).all(axis=1))[0])
        assert b[0, row] == pytest.approx(want, abs=1e-14), e


# ================================================================================ 6. bank

def test_bank_shape_and_read_round_trip(tiny_bank, tmp_path):
    out, bank, prior = tiny_bank
    assert bank.theta.shape == (10, 7) and bank.mean.shape == (10, len(FEATURES))
    assert bank.cov.shape == (10, len(FEATURES), len(FEATURES))
    assert bool(np.all(prior.contains(bank.theta)))
    # 200 flows of ~2 s under a 120 s limit: all complete; the W features of the first 50
    np.testing.assert_array_equal(bank.n, np.tile([200.0] * 10 + [50.0] * 2, (10, 1)))
    assert bank.prior == prior and bank.definition == Segmentation() and bank.seed == 0
    for got in (read_bank(out), read_bank(out / "bank.parquet"), read_bank(write_bank(bank, tmp_path / "b.parquet"))):
        for k in ("theta", "mean", "cov", "n", "seconds"):
            np.testing.assert_array_equal(getattr(got, k), getattr(bank, k), err_msg=k)
        assert got.prior == prior and got.definition == bank.definition and got.seed == bank.seed


def test_bank_resumes_to_the_same_bank(tiny_bank, tmp_path):
    out, bank, prior = tiny_bank
    copy = tmp_path / "bank"
    shutil.copytree(out, copy)
    lost = copy / "chunks" / "chunk-000005.parquet"
    assert lost.is_file() and (copy / "chunks" / "chunk-000000.parquet").is_file()
    lost.unlink()
    again = _build(prior, Segmentation(), copy)
    assert lost.is_file()
    for k in ("theta", "mean", "cov", "n"):
        np.testing.assert_array_equal(getattr(again, k), getattr(bank, k), err_msg=k)
    np.testing.assert_array_equal(again.seconds[:5], bank.seconds[:5])      # the kept chunk was not redone
    np.testing.assert_array_equal(read_bank(copy).mean, bank.mean)


def test_bank_folder_of_other_settings_is_refused(tiny_bank, tmp_path):
    out, bank, prior = tiny_bank
    copy = tmp_path / "bank"
    shutil.copytree(out, copy)
    with pytest.raises(DataFileError, match="other settings"):
        _build(prior, Segmentation(), copy, n_flows=300)
    with pytest.raises(DataFileError, match="other settings"):
        _build(prior, Segmentation(min_pause=0.2), copy)
    with pytest.raises(DataFileError, match="other settings"):
        _build(default_prior(), Segmentation(), copy)
    np.testing.assert_array_equal(read_bank(copy).mean, bank.mean)


def test_read_bank_refuses_other_files(tmp_path):
    with pytest.raises(DataFileError, match="no such file"):
        read_bank(tmp_path)
    pd.DataFrame({"a": [1.0]}).to_parquet(tmp_path / "x.parquet")
    with pytest.raises(DataFileError, match="not a hopperflow simulation bank"):
        read_bank(tmp_path / "x.parquet")
    (tmp_path / "y.parquet").write_text("not parquet")
    with pytest.raises(DataFileError, match="not a Parquet"):
        read_bank(tmp_path / "y.parquet")


def test_bank_point_against_a_plain_simulation(tiny_bank, tmp_path):
    """Point 7 (in the second chunk) re-simulated with simulate() and the documented seed (seed, index):
    the first n_w = 50 flows with their mass series, the other 150 as flows 50.. of the same ensemble."""
    import h5py

    _out, bank, prior = tiny_bank
    i = 7
    params = prior.params(bank.theta[i])
    seed = np.random.SeedSequence([0, i])
    series = tmp_path / "s.h5"
    a = simulate(params, 50, seed=seed, segmentation=Segmentation(), t_max=120.0, series=series)
    b = simulate(params, 150, seed=seed, first_flow=50, segmentation=Segmentation(), t_max=120.0)
    ev = pd.concat([a.events, b.events], ignore_index=True)
    assert ev["flow_id"].nunique() == 200 and not ev["censored"].any()
    pauses = (ev["kind"] == "pause").groupby(ev["flow_id"]).sum()
    j = FEATURES.index("n_pauses")
    assert bank.mean[i, j] == pytest.approx(pauses.mean(), rel=1e-12)
    assert bank.cov[i, j, j] == pytest.approx(pauses.var(ddof=1), rel=1e-10)
    clog = ev.groupby("flow_id")["duration"].sum()
    assert bank.mean[i, FEATURES.index("flow_time")] + bank.mean[i, FEATURES.index("pause_time")] == \
        pytest.approx(clog.mean(), rel=1e-12)
    # w2 = sum over frames up to the end of the last flow segment of W^2 / fps, W the five-frame slope
    with h5py.File(series, "r") as h:
        mass, offs, ids, fps = h["mass"][:], h["offsets"][:], h["flow_id"][:], float(h.attrs["fps"])
    last_flow = a.events[a.events["kind"] == "flow"].groupby("flow_id").last()
    ends = (last_flow["start"] + last_flow["duration"]).to_dict()
    w2 = []
    for fid, lo, hi in zip(ids, offs[:-1], offs[1:]):
        m = mass[lo:hi]
        k = np.arange(2, m.size - 2)
        w = (2 * (m[k + 2] - m[k - 2]) + m[k + 1] - m[k - 1]) * fps / 10
        w2.append(np.sum(w[k / fps <= ends[int(fid)] + 0.5 / fps] ** 2) / fps)
    assert bank.mean[i, FEATURES.index("w2")] == pytest.approx(np.mean(w2), rel=1e-9)


# ================================================================================ 7. simulation cache

def test_run_simulations_is_cached(tmp_path, monkeypatch):
    import hopperflow.fit.bank as bank_mod

    prior = _tiny_prior()
    theta = prior.theta_of(PRESET)
    tasks = [SimTask(theta, 100, 20, (5, 0), samples=True), SimTask(theta * 1.01, 100, 0, (5, 1))]
    work = tmp_path / "work"
    first = run_simulations(tasks, prior, Segmentation(), work, serial=True)
    files = sorted(work.glob("*.npz"))
    assert len(files) == 2
    stamps = {p: p.stat().st_mtime_ns for p in files}
    r0 = first[0]
    # the features and the samples of one dataset agree: mean n_pauses is the mean pause count
    assert r0["mean"][FEATURES.index("n_pauses")] == pytest.approx(r0["s_pause_count"].mean(), rel=1e-12)
    assert r0["mean"][FEATURES.index("mass")] == pytest.approx(r0["s_mass"].mean(), rel=1e-12)
    assert r0["n"][-1] == 20 and r0["s_w"].size > 0 and "s_w" not in first[1]

    calls = []
    real = bank_mod.simulate_dataset

    def counting(*args, **kwargs):
        calls.append(kwargs["seed"])
        return real(*args, **kwargs)

    monkeypatch.setattr(bank_mod, "simulate_dataset", counting)
    again = run_simulations(tasks, prior, Segmentation(), work, serial=True)
    assert calls == []
    assert {p: p.stat().st_mtime_ns for p in files} == stamps
    for x, y in zip(first, again):
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)
    # a new task is simulated, alone
    more = run_simulations(tasks + [SimTask(theta, 100, 0, (5, 2))], prior, Segmentation(), work, serial=True)
    assert len(calls) == 1 and len(more) == 3 and len(list(work.glob("*.npz"))) == 3


# ================================================================================ 8. predictive checks

def test_ks_distance_against_scipy():
    rng = np.random.default_rng(11)
    for a, b in ((rng.normal(size=37), rng.normal(0.3, 1.2, size=250)),
                 (np.round(rng.exponential(size=80), 1), np.round(rng.exponential(1.3, size=500), 1)),  # ties
                 (np.array([1.0]), np.array([0.0, 2.0]))):
        assert ppc._ks(a, np.sort(b)) == pytest.approx(stats.ks_2samp(a, b).statistic, abs=1e-15)
    assert np.isnan(ppc._ks(np.zeros(0), np.ones(3)))


def test_chi2_distance_and_pmf_by_hand():
    k = np.array([0, 0, 1, 2, 7])     # 7 counts in the last class, "5+"
    np.testing.assert_allclose(ppc._pmf(k), [0.4, 0.2, 0.2, 0.0, 0.0, 0.2])
    pool = np.array([0.5, 0.2, 0.1, 0.1, 0.05, 0.05])
    # observed counts 2 1 1 0 0 1 against expected 2.5 1 0.5 0.5 0.25 0.25
    by_hand = 0.5**2 / 2.5 + 0 + 0.5**2 / 0.5 + 0.5**2 / 0.5 + 0.25**2 / 0.25 + 0.75**2 / 0.25
    assert by_hand == pytest.approx(3.6)
    assert ppc._chi2(k, pool) == pytest.approx(by_hand, rel=1e-12)


def test_posterior_predictive_pvalues_recomputed(tmp_path):
    """Five replicates: every discrepancy and p-value (1 + #{D_rep >= D_obs}) / (1 + n) recomputed from the
    replicates kept in the work folder, with scipy's KS statistic and a hand-written chi-squared distance."""
    prior = _tiny_prior()
    ev = simulate(PRESET, 60, seed=21, t_max=120.0).events
    obs = observe(ev)
    draws = pd.DataFrame(prior.sample(5, seed=2), columns=list(prior.names))
    work = tmp_path / "ppc"
    out = ppc.posterior_predictive(obs, draws, prior, n_ppc=5, seed=3, work=work, serial=True)
    assert out["_n_replicates"] == 5
    reps = []
    for p in sorted(work.glob("*.npz")):
        with np.load(p) as z:
            reps.append({k: z[k] for k in z.files})
    assert len(reps) == 5
    o = dataset_samples(obs.events, None)

    def pmf(x):
        c = np.bincount(np.minimum(x.astype(int), 5), minlength=6).astype(float)
        return c / c.sum()

    def chi2(x, p):
        counts = pmf(x) * x.size
        e = p * x.size
        return float(np.sum((counts - e) ** 2 / e))

    def pvalue(d_obs, d_rep):
        return (1 + sum(d >= d_obs for d in d_rep)) / (1 + len(d_rep))

    pc = [r["s_pause_count"] for r in reps]
    pm = np.array([pmf(x) for x in pc])
    d_obs = chi2(o["pause_count"], pm.mean(axis=0))
    d_rep = [chi2(x, np.delete(pm, i, axis=0).mean(axis=0)) for i, x in enumerate(pc)]
    got = out["pause_count_pmf"]
    assert got["distance"]["observed"] == pytest.approx(d_obs, rel=1e-10)
    assert got["pvalue"] == pytest.approx(pvalue(d_obs, d_rep))
    np.testing.assert_allclose(got["observed"], pmf(o["pause_count"]))
    for stat, key in (("pause_duration", "pause_duration"), ("flow_duration", "flow_duration"),
                      ("clog_time", "clog_time"), ("mass", "mass")):
        rs = [r[f"s_{key}"] for r in reps]
        d_obs = stats.ks_2samp(o[key], np.concatenate(rs)).statistic
        d_rep = [stats.ks_2samp(x, np.concatenate(rs[:i] + rs[i + 1:])).statistic for i, x in enumerate(rs)]
        got = out[stat]
        assert got["distance"]["observed"] == pytest.approx(d_obs, abs=1e-12), stat
        assert got["pvalue"] == pytest.approx(pvalue(d_obs, d_rep)), stat
        assert got["observed"] == pytest.approx(np.mean(o[key])), stat
        assert got["n_observed"] == o[key].size
    assert out["w_histogram"]["pvalue"] is None and "--mass" in out["w_histogram"]["note"]


# ================================================================================ 9. the command, bad input

@pytest.fixture(scope="module")
def cli_inputs(tiny_bank, tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    out, _bank, prior = tiny_bank
    ev = simulate(PRESET, 40, seed=31, t_max=120.0).events
    good = write_events(ev, d / "events.parquet")
    toml = d / "prior.toml"
    toml.write_text(_prior_toml(prior))
    return {"dir": d, "bank": out, "prior": toml, "events": good, "ev": ev}


def _infer(cli_inputs, *args, out_name="post", prior=True):
    out = cli_inputs["dir"] / out_name
    argv = ["infer", *map(str, args), "--out", str(out), "--bank", str(cli_inputs["bank"]), "--serial",
            "--no-progress", "--no-ppc", "--no-refine", "--steps", "100"]
    if prior:
        argv += ["--prior", str(cli_inputs["prior"])]
    return main(argv), out


def _one_line_error(capsys, rc, out, pattern):
    err = capsys.readouterr().err
    lines = _lines(err)
    assert rc == 2, err
    assert len(lines) == 1 and lines[0].startswith("error:"), err
    assert re.search(pattern, lines[0]), err
    assert not out.exists() and not out.with_name(out.name + ".work").exists()
    return lines[0]


def test_cli_missing_events_file(cli_inputs, capsys):
    rc, out = _infer(cli_inputs, cli_inputs["dir"] / "absent.parquet", out_name="p1")
    line = _one_line_error(capsys, rc, out, "no such file")
    assert "absent.parquet" in line


def test_cli_events_of_different_definitions(cli_inputs, capsys):
    d = cli_inputs["dir"]
    a = write_events(with_event_definition(cli_inputs["ev"].copy(), Segmentation(min_pause=0.2)), d / "a.parquet")
    b = write_events(with_event_definition(cli_inputs["ev"].copy(), Segmentation()), d / "b.parquet")
    assert event_definition(read_events(a)) == Segmentation(min_pause=0.2)
    assert event_definition(read_events(b)) == Segmentation()
    rc, out = _infer(cli_inputs, a, b, out_name="p2")
    line = _one_line_error(capsys, rc, out, "different event definitions")
    assert "min_pause 0.2" in line


def test_cli_no_complete_flow(cli_inputs, capsys):
    d = cli_inputs["dir"]
    ev = pd.DataFrame({"flow_id": [0, 1, 2], "segment": 0, "kind": "flow", "start": 0.0,
                       "duration": [1.0, 2.0, 0.5], "mass": [90.0, 180.0, 45.0], "censored": True})
    path = write_events(with_event_definition(ev, Segmentation()), d / "censored.parquet")
    assert read_events(path)["censored"].all()
    rc, out = _infer(cli_inputs, path, out_name="p3")
    _one_line_error(capsys, rc, out, "no complete flow")


def test_cli_mass_of_other_flows(cli_inputs, capsys):
    d = cli_inputs["dir"]
    n = 100
    mass = pd.DataFrame({"flow_id": 999, "frame": np.arange(n), "t": np.arange(n) / 130.0,
                         "mass": np.arange(n) * 0.8})
    mpath = write_mass(mass, d / "mass.parquet")
    rc, out = _infer(cli_inputs, cli_inputs["events"], "--mass", mpath, out_name="p4")
    line = _one_line_error(capsys, rc, out, "not in the events")
    assert "999" in line and "mass.parquet" in line


def test_cli_bank_of_another_prior(cli_inputs, capsys):
    # the tiny bank is for the tiny prior, the command's default prior is the shipped one
    rc, out = _infer(cli_inputs, cli_inputs["events"], out_name="p5", prior=False)
    _one_line_error(capsys, rc, out, r"another prior|outside the bank")


def test_cli_bank_of_another_definition(cli_inputs, capsys):
    d = cli_inputs["dir"]
    path = write_events(with_event_definition(cli_inputs["ev"].copy(), Segmentation(min_pause=0.2)),
                        d / "other_def.parquet")
    rc, out = _infer(cli_inputs, path, out_name="p6")
    _one_line_error(capsys, rc, out, r"bank was built with .*min_pause 0\.1.*min_pause 0\.2")


def test_cli_out_folder_of_other_files(cli_inputs, capsys):
    out = cli_inputs["dir"] / "busy"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    rc, _ = _infer(cli_inputs, cli_inputs["events"], out_name="busy")
    err = capsys.readouterr().err
    assert rc == 2 and len(_lines(err)) == 1 and "other files" in err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_cli_robust_writes_the_adjustments(cli_inputs, capsys):
    import json

    rc, out = _infer(cli_inputs, cli_inputs["events"], "--robust", out_name="robust")
    assert rc == 0, capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert "robust" in s["method"]
    assert set(s["adjustments"]) == set(s["features"])
    for a in s["adjustments"].values():
        lo, hi = a["ci90"]
        assert lo <= a["median"] <= hi and a["misfit"] == (lo > 0 or hi < 0)


def test_cli_robust_with_outlets_is_refused(cli_inputs, capsys):
    ev = cli_inputs["events"]
    rc, out = _infer(cli_inputs, ev, ev, "--outlet", "3.0", "--outlet", "4.0", "--robust", out_name="rob2")
    _one_line_error(capsys, rc, out, "--robust")


def test_robust_prior_of_the_adjustments_integrates_to_one_and_is_laplace():
    """The sampler's coordinate v maps to Gamma = tan(pi (v - 1/2)); under the density
    exp(log_prior_unit(v)) on (0, 1), Gamma must be Laplace(0, SCALE): its CDF checked at points."""
    from scipy.integrate import quad

    from hopperflow.fit.robust import SCALE, gamma_of_unit, log_prior_unit, unit_of_gamma

    dens = lambda v: float(np.exp(log_prior_unit(np.array([[v]])))[0])  # noqa: E731
    assert quad(dens, 0.0, 1.0, points=[0.5], limit=200)[0] == pytest.approx(1.0, abs=1e-6)
    for g in (-2.0, -0.3, 0.4, 1.5):
        cdf = quad(dens, 0.0, float(unit_of_gamma(g)), points=[0.5] if g > 0 else None, limit=200)[0]
        laplace = 0.5 * np.exp(g / SCALE) if g < 0 else 1.0 - 0.5 * np.exp(-g / SCALE)
        assert cdf == pytest.approx(laplace, abs=1e-6)
    assert gamma_of_unit(unit_of_gamma(np.array([-7.0, 0.0, 3.0]))) == pytest.approx([-7.0, 0.0, 3.0])


def test_cli_robust_with_refinement_and_the_default_refinement(cli_inputs, capsys):
    """Data larger than the bank's datasets (300 flows against 200) refine by default, and the robust
    likelihood runs through the refinement: its draws, adjustments and the recorded choice."""
    import json

    d = cli_inputs["dir"]
    big = write_events(simulate(PRESET, 300, seed=32, t_max=120.0).events, d / "big.parquet")
    base = ["infer", str(big), "--bank", str(cli_inputs["bank"]), "--prior", str(cli_inputs["prior"]), "--serial",
            "--no-progress", "--no-ppc", "--steps", "200", "--local", "20"]
    for name, extra in (("auto", []), ("robust-refined", ["--robust"])):
        out = d / name
        assert main(base + ["--out", str(out)] + extra) == 0, capsys.readouterr().err
        s = json.loads((out / "summary.json").read_text())
        assert s["stages"][0]["refine"] == {"run": True, "forced": False, "data_flows": s["n_flows"],
                                            "bank_median_flows_per_point": 200}
        assert [st["stage"] for st in s["stages"]] == ["bank", "local"] and s["n_simulations"] == 10 + 20
        draws = pd.read_parquet(out / "draws.parquet")
        assert np.all(np.isfinite(draws["log_likelihood"]))
        if extra:
            assert set(s["adjustments"]) == set(s["features"])
    out = d / "forced-off"
    assert main(base + ["--out", str(out), "--no-refine"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["stages"][0]["refine"]["run"] is False and s["stages"][0]["refine"]["forced"] is True
