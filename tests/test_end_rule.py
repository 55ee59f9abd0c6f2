"""The end rule: a flow is over when no grain passes for end_quiet, counted on the mass M itself.

The references are derived by hand from the rule, on series of whole grains (the mass steps of a
grain crossing the boundary), at the experiment's 130 fps: a recording stopped by the experiment's
rule, end_quiet after its last grain, ends in a clog; one stopped earlier is censored.
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

import hopperflow as hf
from hopperflow.events import segment

FPS = 130.0
L_END = 650  # end_quiet = 5 s at 130 fps


def _grains(n_grains, gap, *, lead=0):
    """M at frames 0..: one grain of 1 m_L every ``gap`` frames from frame ``lead + gap``."""
    m = np.zeros(lead + n_grains * gap + 1)
    for i in range(1, n_grains + 1):
        m[lead + i * gap:] += 1.0
    return m


def _recording(pieces, tail):
    """Flows of whole grains separated by quiet gaps, then ``tail`` quiet frames after the last grain.

    ``pieces``: list of (grains, quiet frames after the piece's last grain) with the last quiet
    given by ``tail``.  Returns M and the frame of each piece's last grain."""
    m = [np.zeros(1)]
    last = []
    level, k = 0.0, 0
    for i, (n, after) in enumerate(pieces):
        for _ in range(n):
            m.append(np.full(3, level))  # a grain every 4 frames: W = 32.5 m_L/s during flow
            level += 1.0
            m.append(np.array([level]))
            k += 4
        last.append(k)
        q = tail if i == len(pieces) - 1 else after
        m.append(np.full(q, level))
        k += q
    return np.concatenate(m), last


def test_recording_stopped_end_quiet_after_its_last_grain_is_a_clog():
    m, (q,) = _recording([(30, None)], tail=L_END)
    assert m.size - 1 == q + L_END and m[q] > m[q - 1] and np.all(m[q:] == m[q])
    ev = segment(m, fps=FPS)
    assert list(ev["kind"]) == ["flow"] and not ev["censored"].any()
    # the clog starts where its zero-flow run starts: W (a five-frame slope) is below w_zero from
    # two frames after the last grain on
    assert ev["duration"].iloc[0] == pytest.approx((q + 2) / FPS)
    assert ev["mass"].iloc[0] == pytest.approx(30.0)


def test_recording_stopped_a_frame_early_is_censored():
    m, (q,) = _recording([(30, None)], tail=L_END - 1)
    ev = segment(m, fps=FPS)
    assert list(ev["kind"]) == ["flow", "pause"]
    assert list(ev["censored"]) == [False, True]
    # the censored pause lasts from the zero-flow run's start to the last frame with a window
    assert ev["duration"].iloc[1] == pytest.approx((m.size - 2 - (q + 2)) / FPS)


def test_quiet_pause_of_4_9_s_then_a_restart_is_a_pause():
    quiet = int(round(4.9 * FPS))
    m, (q1, q2) = _recording([(20, quiet), (25, None)], tail=L_END)
    ev = segment(m, fps=FPS)
    assert list(ev["kind"]) == ["flow", "pause", "flow"] and not ev["censored"].any()
    # restart: W >= w_zero from the frame before the next grain's step (q1 + quiet + 3) on
    assert ev["start"].iloc[1] == pytest.approx((q1 + 2) / FPS)
    assert ev["start"].iloc[2] == pytest.approx((q1 + quiet + 2) / FPS)
    assert ev["mass"].tolist() == pytest.approx([20.0, 0.0, 25.0])
    # the same pause, 5 s long, is the clog: the restart after it is not analysed
    m, _ = _recording([(20, L_END), (25, None)], tail=L_END)
    ev = segment(m, fps=FPS)
    assert list(ev["kind"]) == ["flow"] and ev["mass"].iloc[0] == pytest.approx(20.0)


def test_jitter_below_quiet_mass_does_not_restart_the_clock():
    m, (q,) = _recording([(30, None)], tail=L_END)
    rng = np.random.default_rng(3)
    m[q + 1:] += rng.uniform(-0.03, 0.03, m.size - q - 1)  # grains resting on the boundary
    ev = segment(m, fps=FPS)
    assert list(ev["kind"]) == ["flow"] and not ev["censored"].any()


def test_a_single_grain_in_the_quiet_restarts_the_clock():
    # a grain 3 s into the quiet passes less than min_flow_mass: no restart, but a grain passed
    m, (q,) = _recording([(30, None)], tail=L_END)
    k = q + 390
    m[k:] += 0.49  # a small grain
    ev = segment(m, fps=FPS)
    assert list(ev["censored"]) == [False, True]
    # end_quiet after that grain, the flow is over
    m = np.r_[m, np.full(390, m[-1])]
    ev = segment(m, fps=FPS)
    assert list(ev["kind"]) == ["flow"] and not ev["censored"].any()
    with pytest.raises(hf.ParameterError, match="quiet_mass"):
        hf.Segmentation(quiet_mass=-1.0)
    # a quiet_mass above the grain's mass does not count it
    ev = segment(m[:q + L_END + 1], hf.Segmentation(quiet_mass=0.5))
    assert not ev["censored"].any()


def test_simulator_and_pipeline_apply_the_same_rule(tmp_path):
    # the simulator's online segmenter (with its shortcut after the clog) and segment() of its
    # stored series agree, for a definition whose end rule a pause often meets
    p = hf.load_preset("paper-D3.86")
    seg = hf.Segmentation(end_quiet=1.0, quiet_mass=0.1)
    fast = hf.simulate(p, 400, seed=5, segmentation=seg)
    slow = hf.simulate(p, 400, seed=5, segmentation=seg, series=tmp_path / "s.h5")
    pd.testing.assert_frame_equal(fast.events, slow.events)
    from hopperflow.io.series import open_series

    with open_series(tmp_path / "s.h5") as sf:
        again = sf.segment(segmentation=seg)
    pd.testing.assert_frame_equal(fast.events.reset_index(drop=True), again.reset_index(drop=True))
    assert not fast.events["censored"].any()


def test_threshold_equal_to_whole_grains_passes_their_float_sum():
    # M as a laboratory's cumulative sum: a restart of ten grains of 0.1 m_L falls a rounding
    # short of 1 m_L; min_flow_mass 1 must count them
    inc = np.r_[np.full(200, 0.5), np.zeros(100), np.full(10, 0.1), np.zeros(L_END + 5)]
    m = np.r_[0.0, np.cumsum(inc)]
    assert m[311] - m[301] < 1.0
    ev = segment(m, fps=FPS, min_flow_mass=1.0)
    assert list(ev["kind"]) == ["flow", "pause", "flow"]
    assert ev["mass"].iloc[2] == pytest.approx(1.0)


@pytest.mark.slow
def test_dem_sample_through_the_users_path_gives_the_engines_clogs(tmp_path):
    """analyze -> stats on the shipped virtual-hopper sample: every flow the engine ended in a clog
    (its recordings stop 5 s after the last grain) is a complete flow, and the pauses are those
    that label_stops finds for the engine's stop snapshots."""
    from hopperflow.dem.labels import label_stops
    from hopperflow.dem.sample import load_dem_sample

    s = load_dem_sample()
    src = hf.__path__[0] + "/data/dem/sample_mass.parquet"
    ev_path = tmp_path / "ev.parquet"
    run = [sys.executable, "-m", "hopperflow"]
    r = subprocess.run(run + ["analyze", src, "--out", str(ev_path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run(run + ["stats", str(ev_path), "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    g = json.loads(r.stdout)["groups"][0]
    flows = s["flows"]
    assert (flows["status"] == "clog").all()
    assert g["n_flows"] == len(flows) == 250
    assert g["n_complete"] == 250 and g["n_censored"] == 0
    lab = label_stops(s["snapshots"], s["mass"]).groupby("event_id").first()
    ev = pd.read_parquet(ev_path)
    assert int((ev["kind"] == "pause").sum()) == int((lab["outcome"] == "pause").sum())
    assert int((lab["outcome"] == "clog").sum()) == 250
    # the four-state law fits the pause counts (it did not when the clogs were censored pauses)
    assert g["comparison"]["pause_count"]["pvalue"] > 0.01
