"""Calibration by simulation: recover parameters whose segmented statistics are known."""
from __future__ import annotations

import pytest

from hopperflow import FourStateModel
from hopperflow.errors import ParameterError
from hopperflow.fit.simulation import refine_by_simulation
from hopperflow.model.langevin import simulate
from hopperflow.model.params import LangevinParams

TRUTH = LangevinParams(x0=117.7, tau0=0.01613, delta=64763.0, eps=548.0, r0=5.795, r1=7.192)


@pytest.mark.slow
def test_refinement_recovers_segmented_statistics():
    ref = FourStateModel.fit(simulate(TRUTH, 12000, seed=99).events)
    targets = {k: getattr(ref, k) for k in ("p", "tau_f", "tau_p", "m_f")}
    start = TRUTH.replace(x0=105.0, tau0=0.02, delta=TRUTH.delta_tilde * 105.0**2 / 0.02, eps=300.0, r0=4.0,
                          r1=TRUTH.r0 + TRUTH.r1 - 4.0)
    cal = refine_by_simulation(start, targets, n_flows=4000, seed=5, rtol=0.01, max_iter=12)
    assert cal.params.delta_tilde == pytest.approx(TRUTH.delta_tilde, rel=1e-12)
    assert cal.params.r0 + cal.params.r1 == pytest.approx(TRUTH.r0 + TRUTH.r1, rel=1e-12)
    for k in ("p", "tau_f", "tau_p", "m_f"):
        # independent validation ensemble against targets: combined Monte Carlo error, 4 sigma
        se = (cal.achieved[f"{k}_se"] ** 2 + ref.stderr[k] ** 2) ** 0.5
        assert abs(cal.achieved[k] - targets[k]) < 4 * se + 0.01 * targets[k], k
    # the statistics pin the parameters down: the truth is recovered
    assert cal.params.x0 == pytest.approx(TRUTH.x0, rel=0.05)
    assert cal.params.r0 == pytest.approx(TRUTH.r0, rel=0.25)


def test_bad_targets():
    with pytest.raises(ParameterError, match="lacks tau_p"):
        refine_by_simulation(TRUTH, {"p": 0.5, "tau_f": 1.0, "m_f": 3.0})
    with pytest.raises(ParameterError, match="targets.p"):
        refine_by_simulation(TRUTH, {"p": 1.5, "tau_f": 1.0, "tau_p": 1.0, "m_f": 3.0})


@pytest.mark.slow
def test_shipped_preset_reproduces_the_paper_statistics_by_simulation():
    from hopperflow import load_preset

    fit = FourStateModel.fit(simulate(load_preset("paper-D3.86"), 20000, seed=424242).events)
    targets = {"p": 0.595, "tau_f": 0.77, "tau_p": 1.26, "m_f": 69.4}
    for k, target in targets.items():
        est, se = getattr(fit, k), fit.stderr[k]
        # the 3% band, with the Monte Carlo error of this ensemble added
        assert abs(est / target - 1) < 0.03 + 3 * se / target, (k, est, se)
