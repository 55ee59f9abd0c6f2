"""The shipped preset against the paper's targets, under the laboratory's segmentation.

The full validation (1,000,000 flows, every statistic within 0.25%) is
``benchmarks/validate_preset.py``; here the first 200,000 flows of that very ensemble (the same
seed: predict's rounds are consecutive flow ids) are held to the same 0.25% plus three of their
own standard errors, and they must agree with the 1,000,000-flow numbers the preset records.
"""
from __future__ import annotations

import tomllib
from importlib import resources

import pytest

import hopperflow as hf
from hopperflow.model.predict import predict

TARGETS = {"p": 0.595, "tau_f": 0.77, "tau_p": 1.26, "m_f": 69.4}


@pytest.mark.slow
def test_preset_reproduces_the_targets_on_200000_flows():
    text = (resources.files("hopperflow") / "data" / "presets" / "paper-D3.86.toml").read_text()
    meta = tomllib.loads(text)["meta"]
    rec = meta["simulated"]
    # the record itself: 1,000,000 flows within 0.25% of every target
    for k, t in TARGETS.items():
        assert abs(rec[k] / t - 1) <= 0.0025, k
    assert hf.Segmentation.from_dict(meta["event_definition"]) == hf.Segmentation()
    pr = predict(hf.load_preset("paper-D3.86"), hf.Segmentation(), seed=1_002_030, min_flows=200_000,
                 max_flows=200_000, backflow=False)
    for k, t in TARGETS.items():
        se = pr.stderr[k]
        assert abs(pr.values[k] - t) < 0.0025 * t + 3 * se, (k, pr.values[k], se)
        # a fifth of the recorded ensemble: within 3 standard errors of the difference
        assert abs(pr.values[k] - rec[k]) < 3 * (se**2 - rec[f"{k}_se"] ** 2) ** 0.5, (k, pr.values[k], rec[k])
