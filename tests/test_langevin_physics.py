"""Physics and numerics of the Langevin simulator, against independent references.

Monte Carlo tolerances are 4 combined standard errors unless said otherwise; seeds are fixed.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from hopperflow.io.series import open_series
from hopperflow.model.langevin import default_step, demo_params, simulate, simulate_reference

P = demo_params()
KEYS = ("p", "tau_f", "tau_p", "mean_clog_time")


def _agree(a, b, keys=KEYS, n_sigma=4.0):
    for key in keys:
        se = np.hypot(a[f"{key}_se"], b[f"{key}_se"])
        assert abs(a[key] - b[key]) < n_sigma * se, (key, a[key], b[key], se)


@pytest.mark.slow
def test_statistics_converge_as_dt_shrinks():
    # the default step and a quarter of it (pauses on a quarter of their sub-step too)
    dt, m = default_step(P)
    coarse = simulate(P, 5000, seed=21, dt=dt).summary()
    fine = simulate(P, 5000, seed=22, dt=dt / 4, pause_substeps=m).summary()
    _agree(coarse, fine)


@pytest.mark.slow
def test_agrees_with_the_plain_numpy_euler_maruyama_reference():
    ours = simulate(P, 6000, seed=31).summary()
    ev = simulate_reference(P, 1500, seed=32, dt=2e-4)
    from hopperflow.summary import summarize_events

    ref = summarize_events(ev)
    _agree(ours, ref)
    assert ref["n_flows"] == 1500


def test_switching_is_right_when_rate_times_dt_is_large(tmp_path):
    # rates ~ r x/x0 with r0 * dt, r1 * dt = 1.6, 2.4 at x0: several switches per step.  Both
    # rates are proportional to x, so y is a time-changed two-state chain whose occupation of
    # y = 1 is r0 / (r0 + r1) at any time (eps only weakly couples y back to x).  A per-step
    # coin with probability 1 - exp(-rate dt) would give 0.468 instead.
    q = P.replace(r0=400.0, r1=600.0)
    dt = 4e-3
    path = tmp_path / "s.h5"
    simulate(q, 150, seed=41, dt=dt, series=path)
    with open_series(path) as sf:
        ys = []
        for i in range(sf.n_flows):
            f = sf.flow(i)
            ys.append(f.y[f.x > 0.7 * q.x0])
    y = np.concatenate(ys)
    assert y.size > 5000, y.size
    print('y=1 occupation', y.mean(), y.size)
    assert abs(y.mean() - 0.4) < 4 * np.sqrt(0.24 / y.size) + 0.01


def test_fast_switching_pause_count_is_geometric(tmp_path):
    # r0, r1 >> 1/tau_F.  Eq. 3: the pause count N is geometric.  The hidden mode at the start of
    # a zero-flow interval is 0 with probability r1/(r0 + r1) = 0.6 (the fast-switching limit),
    # but p itself is larger: during a pause, x makes sub-threshold excursions to x > 0, where
    # gamma_1 = r1 x/x0 may switch y to 0 and turn the pause into a clog.
    q = P.replace(r0=100.0, r1=150.0)
    path = tmp_path / "s.h5"
    res = simulate(q, 2500, seed=51, series=path)
    ev = res.events
    n = ev.groupby("flow_id")["kind"].apply(lambda k: int((k == "pause").sum())).to_numpy()
    p_hat = 1.0 / (1.0 + n.mean())
    counts = np.bincount(n, minlength=4)[:4].astype(float)
    tail = n.size - counts.sum()
    expected = n.size * p_hat * (1 - p_hat) ** np.arange(4)
    obs = np.r_[counts, tail]
    exp_ = np.r_[expected, n.size - expected.sum()]
    chi2 = ((obs - exp_) ** 2 / exp_).sum()
    assert stats.chi2.sf(chi2, df=len(obs) - 2) > 1e-3
    # y at the first frame of each zero-flow interval
    starts = ev[ev["kind"] == "flow"]
    ends = (starts["start"] + starts["duration"]).to_numpy()
    with open_series(path) as sf:
        pos = {fid: i for i, fid in enumerate(sf.flow_ids)}
        y_at_stop = np.array([sf.flow(pos[f]).y[int(round(t * 130.0)) - 2]
                              for f, t in zip(starts["flow_id"], ends)])
    p_fast = q.r1 / (q.r0 + q.r1)
    frac0 = np.mean(y_at_stop == 0)
    assert abs(frac0 - p_fast) < 4 * np.sqrt(p_fast * (1 - p_fast) / y_at_stop.size) + 0.02
    s = res.summary()
    assert s["p"] > p_fast + 4 * s["p_se"]  # the pause-to-clog conversion described above


def test_fourstate_fit_reproduces_clog_time_and_mass_distributions():
    from hopperflow.model.fourstate import FourStateModel

    ev = simulate(P, 3000, seed=61).events
    model = FourStateModel.fit(ev).model
    per_flow = ev.groupby("flow_id")
    t = per_flow["duration"].sum().to_numpy()
    m = per_flow["mass"].sum().to_numpy()
    # the four-state model assumes exponential flow durations; the Langevin flow needs a while
    # to leave x0 before it can stop, so short clogging times are rarer than predicted: the
    # distributions agree to a few percent in the cdf, not exactly.
    assert stats.kstest(t, model.clog_time_cdf).statistic < 0.06
    assert stats.kstest(m, model.mass_cdf).statistic < 0.04
    n = per_flow["kind"].apply(lambda k: int((k == "pause").sum())).to_numpy()
    pmf = np.array([model.pause_count_pmf(k) for k in range(3)])
    emp = np.array([np.mean(n == k) for k in range(3)])
    assert np.all(np.abs(emp - pmf) < 4 * np.sqrt(pmf * (1 - pmf) / n.size))


def test_quasi_stationary_start_draws_from_the_flowing_part_of_the_qsd(tmp_path):
    from hopperflow.model.fokker_planck import quasi_stationary

    q = quasi_stationary(P)
    keep = q.x >= 0.5 * P.x0
    w = q.weights[keep]
    m0, m1 = q.p0[keep] * w, q.p1[keep] * w
    tot = m0.sum() + m1.sum()
    mean_x = ((m0 + m1) * q.x[keep]).sum() / tot
    sd_x = np.sqrt(((m0 + m1) * (q.x[keep] - mean_x) ** 2).sum() / tot)
    frac1 = m1.sum() / tot
    path = tmp_path / "s.h5"
    n = 2000
    simulate(P, n, seed=71, start="qsd", series=path, t_max=0.02)
    with open_series(path) as sf:
        x0 = np.array([sf.flow(i).x[0] for i in range(n)])
        y0 = np.array([sf.flow(i).y[0] for i in range(n)])
    assert x0.min() >= 0.5 * P.x0 - 1.0
    assert abs(x0.mean() - mean_x) < 4 * sd_x / np.sqrt(n)
    assert abs(y0.mean() - frac1) < 4 * np.sqrt(frac1 * (1 - frac1) / n)
