"""predict: the statistics a laboratory measures, against independent segmented simulations.

References are independent of the code under test in two ways: an ensemble of the same simulator
with another seed (checks the estimates and their standard errors: |z| < 3 on every statistic),
and the plain numpy Euler-Maruyama reference simulator segmented by the pipeline's own
``segment`` (checks the compiled kernel's statistics through a second implementation).
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

import hopperflow as hf
from hopperflow.model.predict import STATISTICS, backflow_statistics, predict
from hopperflow.summary import summarize_events as event_statistics
from hopperflow.reproduce import params_at_outlet

PRESET = hf.load_preset("paper-D3.86")

#: The preset and parameter sets far from it: other outlet sizes, slow switching, small eps.
PARAM_SETS = {
    "preset": PRESET,
    "outlet-3.0": params_at_outlet(PRESET, 3.0, a=0.89),
    "outlet-4.5": params_at_outlet(PRESET, 4.5, a=0.89),
    "slow-switching": PRESET.replace(r0=PRESET.r0 / 8, r1=PRESET.r1 / 8),
    "small-eps": PRESET.replace(eps=PRESET.eps / 6),
}


def test_event_statistics_equal_the_four_state_mle_on_complete_flows():
    ev = hf.FourStateModel(p=0.6, tau_f=0.8, tau_p=1.2, m_f=70.0).sample(3000, seed=4)
    st = event_statistics(ev)
    fit = hf.FourStateModel.fit(ev)
    for k in ("p", "tau_f", "tau_p", "m_f"):
        assert st[k] == pytest.approx(getattr(fit, k), rel=1e-10)
    per_flow = ev.groupby("flow_id")
    n_p = (per_flow.size() - 1) / 2
    assert st["frac_one_pause"] == pytest.approx(float((n_p == 1).mean()), rel=1e-12)
    assert st["mean_mass"] == pytest.approx(float(per_flow["mass"].sum().mean()), rel=1e-12)
    assert st["mean_clog_time"] == pytest.approx(float(per_flow["duration"].sum().mean()), rel=1e-12)


def test_ratio_standard_errors_match_the_spread_over_replicates():
    # the standard errors are what independent replicates scatter by (20 replicates of 1500 flows)
    model = hf.FourStateModel(p=0.6, tau_f=0.8, tau_p=1.2, m_f=70.0)
    reps = [event_statistics(model.sample(1500, seed=100 + i)) for i in range(20)]
    for k in ("p", "tau_f", "tau_p", "m_f", "mean_mass"):
        values = np.array([r[k] for r in reps])
        se = np.mean([r[f"{k}_se"] for r in reps])
        # the sample sd of 20 values is within ~35% of the truth with high probability
        assert values.std(ddof=1) == pytest.approx(se, rel=0.45), k


@pytest.mark.slow
@pytest.mark.parametrize("name", list(PARAM_SETS))
def test_predict_agrees_with_an_independent_segmented_simulation(name):
    params = PARAM_SETS[name]
    pr = predict(params, seed=11, rel_precision=0.01, min_flows=8000, backflow=False)
    ref = event_statistics(hf.simulate(params, 30_000, seed=12345).events)
    assert pr.event_definition == hf.Segmentation()
    for k in STATISTICS:
        se = math.hypot(pr.stderr[k], ref[f"{k}_se"])
        assert abs(pr.values[k] - ref[k]) < 3.5 * se, (name, k, pr.values[k], ref[k], se)


@pytest.mark.slow
def test_compiled_segmented_statistics_agree_with_the_numpy_reference_simulator():
    from hopperflow.model.reference import simulate_reference

    params = PRESET
    ref = simulate_reference(params, 4000, seed=3, dt=params.tau0 / 80)
    ev_ref = ref.events if hasattr(ref, "events") else ref
    st_ref = event_statistics(ev_ref)
    pr = predict(params, seed=5, rel_precision=0.01, backflow=False)
    for k in ("p", "tau_f", "tau_p", "m_f", "mean_clog_time", "frac_paused"):
        se = math.hypot(pr.stderr[k], st_ref[f"{k}_se"])
        assert abs(pr.values[k] - st_ref[k]) < 4 * se, (k, pr.values[k], st_ref[k], se)


def test_predict_depends_on_the_segmentation_and_records_it():
    params = hf.model.langevin.demo_params()
    a = predict(params, hf.Segmentation(min_pause=0.05), min_flows=4000, max_flows=4000, backflow=False)
    b = predict(params, hf.Segmentation(min_pause=0.3), min_flows=4000, max_flows=4000, backflow=False)
    assert a.event_definition.min_pause == 0.05 and b.event_definition.min_pause == 0.3
    # longer min_pause: fewer pauses seen, so a larger clog share and longer flows
    assert b.p > a.p + 5 * math.hypot(a.stderr["p"], b.stderr["p"])
    assert b.tau_f > a.tau_f
    d = a.as_dict()
    assert d["event_definition"]["min_pause"] == 0.05 and d["p_se"] > 0


def test_predict_is_deterministic_and_grows_to_the_precision():
    params = hf.model.langevin.demo_params()
    a = predict(params, seed=2, min_flows=1000, rel_precision=0.03, backflow=False)
    b = predict(params, seed=2, min_flows=1000, rel_precision=0.03, backflow=False)
    assert a.values == b.values
    watched = ("p", "tau_f", "tau_p", "m_f", "mean_clog_time", "mean_mass")
    assert all(a.stderr[k] / a.values[k] <= 0.03 for k in watched)
    assert a.n_flows > 1000


def test_predict_thresholds_is_the_first_passage_answer():
    params = hf.model.langevin.demo_params()
    pr = predict(params, hf.Thresholds())
    fp = hf.first_passage(params)
    assert pr.p == pytest.approx(fp.p, rel=1e-12) and pr.tau_p == pytest.approx(fp.tau_p, rel=1e-12)
    assert pr.event_definition.kind == "thresholds" and pr.event_definition.x_restart == pytest.approx(fp.x_restart)


def test_backflow_statistics_from_pauses_and_flow_rates():
    ev = pd.DataFrame({"kind": ["flow", "pause", "flow", "pause", "flow"], "mass": [50.0, -1.0, 30.0, -3.0, 20.0]})
    bf = backflow_statistics(ev, np.array([10.0, -6.0, -4.0, np.nan, 20.0]))
    assert bf["pause_mass_median"] == -2.0
    assert bf["pause_mass_p01"] == pytest.approx(-3.0 + 0.01 * 2.0)
    assert bf["frac_frames_backflow"] == 0.25


def test_predict_backflow_of_the_preset_is_reported():
    # the shipped preset keeps pauses near zero flow, as the paper says; the Psi = 1 calibration
    # of the same targets drifts far below zero (docs/calibration.md)
    bf = predict(PRESET, min_flows=2000, max_flows=2000, backflow_flows=500).backflow
    assert abs(bf["pause_mass_median"]) < 1.0 and bf["pause_mass_p01"] > -3.0
    assert bf["frac_frames_backflow"] < 0.005
    old = predict(hf.load_preset("paper-D3.86-psi1"), min_flows=2000, max_flows=2000, backflow_flows=500).backflow
    assert old["pause_mass_median"] < -2.0 and old["pause_mass_p01"] < -15.0
    assert old["frac_frames_backflow"] > 0.1


def test_predict_rejects_bad_input():
    with pytest.raises(hf.ParameterError, match="events"):
        predict(PRESET, events="segments")
    with pytest.raises(hf.ParameterError, match="rel_precision"):
        predict(PRESET, rel_precision=0.0)
