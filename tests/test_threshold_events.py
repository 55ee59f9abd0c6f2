"""The simulator's threshold events (events='thresholds') against the backward equations.

The first-passage theory (hopperflow.model.first_passage) and the simulator share one event
definition here, so p, tau_F, tau_P, m_F and <T> must agree within Monte Carlo error.  The
standard errors are those of ratio estimators over independent flows (the four-state model's
exponential standard errors of ``summarize_events`` are too small here: threshold flow
durations have a coefficient of variation near 1.5, not 1).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from hopperflow.errors import ParameterError
from hopperflow.model.first_passage import first_passage
from hopperflow.model.langevin import default_step, simulate
from hopperflow.model.presets import load_preset

PRESET = load_preset("paper-D3.86")


def _ratio(num, den):
    """Ratio estimator sum(num) / sum(den) over flows and its standard error (delta method)."""
    num, den = np.asarray(num, float), np.asarray(den, float)
    r = num.sum() / den.sum()
    n = num.size
    return r, math.sqrt(np.var(num - r * den, ddof=1) / n) / den.mean()


def _statistics(ev, n_flows):
    flows = ev[ev["kind"] == "flow"]
    pauses = ev[ev["kind"] == "pause"]
    ids = np.arange(n_flows)
    n_f = flows.groupby("flow_id").size().reindex(ids, fill_value=0).to_numpy()
    t_f = flows.groupby("flow_id")["duration"].sum().reindex(ids, fill_value=0).to_numpy()
    m_f = flows.groupby("flow_id")["mass"].sum().reindex(ids, fill_value=0).to_numpy()
    n_p = pauses.groupby("flow_id").size().reindex(ids, fill_value=0).to_numpy()
    t_p = pauses.groupby("flow_id")["duration"].sum().reindex(ids, fill_value=0).to_numpy()
    total = t_f + t_p
    return {
        "p": _ratio(np.ones(n_flows), n_f),
        "tau_f": _ratio(t_f, n_f),
        "tau_p": _ratio(t_p, n_p),
        "m_f": _ratio(m_f, n_f),
        "mean_clog_time": (total.mean(), total.std(ddof=1) / math.sqrt(n_flows)),
    }


def _check(fp, ev, n_flows, z=4.0):
    got = _statistics(ev, n_flows)
    for key, (value, se) in got.items():
        ref = getattr(fp, key)
        assert abs(value - ref) <= z * se, f"{key}: simulated {value:.4f} +- {se:.4f}, backward equations {ref:.4f}"


def test_default_thresholds_agree_with_the_backward_equations():
    fp = first_passage(PRESET, n=1500)
    n = 8000
    res = simulate(PRESET, n, seed=41, events="thresholds")
    assert res.n_censored == 0
    assert res.settings["events"] == "thresholds"
    assert res.settings["x_stop"] == fp.x_stop and res.settings["x_restart"] == fp.x_restart
    _check(fp, res.events, n)


def test_duration_rules_agree_with_the_backward_equations():
    rules = dict(x_stop=4.0, x_restart=8.0, min_pause=0.05, end_quiet=1.0)
    fp = first_passage(PRESET, n=1500, **rules)
    n = 8000
    res = simulate(PRESET, n, seed=42, events="thresholds", **rules)
    _check(fp, res.events, n)
    # end_quiet = 1 s: no pause lasts that long
    assert res.events.loc[res.events["kind"] == "pause", "duration"].max() < 1.0


def test_threshold_event_table_is_contiguous_and_thread_independent():
    a = simulate(PRESET, 300, seed=43, events="thresholds", n_threads=1).events
    b = simulate(PRESET, 300, seed=43, events="thresholds", n_threads=2, chunk_size=37).events
    assert a.equals(b)
    for _, g in a.groupby("flow_id"):
        assert list(g["kind"]) == ["flow", "pause"] * (len(g) // 2) + ["flow"] * (len(g) % 2)
        ends = (g["start"] + g["duration"]).to_numpy()[:-1]
        np.testing.assert_allclose(g["start"].to_numpy()[1:], ends, rtol=0, atol=1e-9)
        assert (g["duration"] > 0).all()
    # the flow is over at the start of the final zero-flow interval; flows pass mass, pauses little
    flows = a[a["kind"] == "flow"]
    assert (flows["mass"] > 0).all()
    assert a.loc[a["kind"] == "pause", "mass"].abs().mean() < 0.2 * flows["mass"].mean()


def test_threshold_events_are_censored_at_t_max():
    res = simulate(PRESET, 200, seed=44, events="thresholds", t_max=0.3)
    last = res.events.groupby("flow_id").tail(1)
    assert res.n_censored == int(last["censored"].sum()) > 0
    assert ((last["start"] + last["duration"])[last["censored"]] <= 0.3 + 1e-9).all()


def test_threshold_options_are_validated():
    with pytest.raises(ParameterError, match="x_restart"):
        simulate(PRESET, 5, seed=1, events="thresholds", x_stop=5.0, x_restart=2.0)
    with pytest.raises(ParameterError, match="events='thresholds'"):
        simulate(PRESET, 5, seed=1, x_restart=2.0)
    with pytest.raises(ParameterError, match="'events'"):
        simulate(PRESET, 5, seed=1, events="crossings")
    with pytest.raises(ParameterError, match="end_quiet"):
        simulate(PRESET, 5, seed=1, events="thresholds", min_pause=2.0, end_quiet=1.0)
    assert default_step(PRESET, events="thresholds")[0] == pytest.approx(default_step(PRESET)[0] / 8)
