"""Segmentation of mass series into events (hopperflow.events.segment, flow_rate)."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hopperflow.errors import ParameterError, SchemaError
from hopperflow.events import flow_rate, segment, validate_events
from hopperflow.summary import summarize_events

FPS = 100.0


def _mass(pieces):
    """Mass at frames from (rate m_L/s, frames) pieces: frame k has M = sum of rate/fps before it."""
    w = np.concatenate([np.full(n, r, float) for r, n in pieces])
    return np.r_[0.0, np.cumsum(w) / FPS]


def _expected(pieces, w_zero=4.0, min_pause=0.1, min_flow_mass=3.0, end_quiet=5.0):
    """Events of a piecewise-constant rate series, derived by hand from the definitions.

    With rate r >= 20 m_L/s (so 0.2 r >= w_zero) a flow that stops at frame s (M constant from s)
    has W >= w_zero up to frame s + 1 and the zero-flow run starts at s + 2; a flow that
    resumes at frame t0 has W = 0.2 r >= w_zero from frame t0 - 1 on, the restart frame."""
    bounds = []
    k = 0
    for r, n in pieces:
        bounds.append((r, k, k + n))
        k += n
    rows = []
    fs = 0
    for (r, a, b) in bounds:
        if r != 0:
            continue
        if a == 0:
            continue
        zero_start = a + 2
        if b == k:  # the trailing zero run: the clog (if long enough)
            assert (k + 1 - 2) - zero_start >= end_quiet * FPS
            rows.append(("flow", fs, zero_start - fs))
            break
        restart = b - 1
        if (restart - zero_start) >= min_pause * FPS:
            rows.append(("flow", fs, zero_start - fs))
            rows.append(("pause", zero_start, restart - zero_start))
            fs = restart
    m = _mass(pieces)
    out = []
    for kind, a, n in rows:
        out.append((kind, a / FPS, n / FPS, m[a + n] - m[a]))
    return out


def _rows(ev):
    return [(r.kind, r.start, r.duration, r.mass) for r in ev.itertuples()]


def _close(got, want):
    assert len(got) == len(want), (got, want)
    for g, w in zip(got, want):
        assert g[0] == w[0]
        np.testing.assert_allclose(g[1:], w[1:], rtol=0, atol=1e-9)


@pytest.mark.parametrize("pieces", [
    [(100, 100), (0, 100), (50, 50), (0, 700)],
    [(80, 30), (0, 300), (90, 200), (0, 40), (60, 77), (0, 650)],
    [(40, 500), (0, 600)],
])
def test_piecewise_series_match_hand_derived_events(pieces):
    ev = segment(_mass(pieces), fps=FPS)
    _close(_rows(ev), _expected(pieces))
    assert not ev["censored"].any()
    validate_events(ev)


def test_flow_rate_is_exact_for_a_parabola():
    t = np.arange(20) / FPS
    m = 3.0 + 70.0 * t - 40.0 * t**2
    w = flow_rate(m, FPS)
    np.testing.assert_allclose(w[2:-2], 70.0 - 80.0 * t[2:-2], rtol=1e-12)
    assert np.isnan(w[:2]).all() and np.isnan(w[-2:]).all()


def test_short_zero_interval_is_part_of_the_flow():
    # a zero-rate gap of 10 frames: zero run 10 - 3 = 7 frames < min_pause (10 frames)
    pieces = [(100, 100), (0, 10), (100, 100), (0, 700)]
    ev = segment(_mass(pieces), fps=FPS)
    assert list(ev["kind"]) == ["flow"]
    assert ev["duration"].iloc[0] == pytest.approx(2.12)
    # exactly at the threshold: a gap of 13 frames gives a 10-frame run = 0.1 s, a pause
    pieces = [(100, 100), (0, 13), (100, 100), (0, 700)]
    ev = segment(_mass(pieces), fps=FPS)
    assert list(ev["kind"]) == ["flow", "pause", "flow"]
    assert ev["duration"].iloc[1] == pytest.approx(0.10)


def test_spurt_below_min_flow_mass_does_not_end_a_pause():
    # a 2-frame spurt at 100 m_L/s passes 2 m_L < 3 m_L
    pieces = [(100, 100), (0, 100), (100, 2), (0, 100), (100, 100), (0, 700)]
    ev = segment(_mass(pieces), fps=FPS)
    assert list(ev["kind"]) == ["flow", "pause", "flow"]
    assert ev["duration"].iloc[1] == pytest.approx((100 + 2 + 100 - 3) / FPS)
    assert ev["mass"].iloc[1] == pytest.approx(2.0)  # the spurt belongs to the pause
    # with min_flow_mass = 1 the same spurt is a (short) flow
    ev = segment(_mass(pieces), fps=FPS, min_flow_mass=1.0)
    assert list(ev["kind"]) == ["flow", "pause", "flow", "pause", "flow"]
    # masses add up to the mass ejected before the clog in both cases
    total = _mass(pieces)[-1]
    assert ev["mass"].sum() == pytest.approx(total)


def test_end_of_flow_needs_end_quiet_seconds():
    # 4.9 s of zero flow at the end: the record stops before the flow is over -> censored pause
    pieces = [(100, 100), (0, 493)]
    ev = segment(_mass(pieces), fps=FPS)
    assert list(ev["kind"]) == ["flow", "pause"]
    assert list(ev["censored"]) == [False, True]
    # a record cut during flow: one censored flow segment
    ev = segment(_mass([(100, 100)]), fps=FPS)
    assert list(ev["kind"]) == ["flow"] and bool(ev["censored"].iloc[0])
    # a pause longer than end_quiet is the clog: the flow is over, frames after it are ignored
    pieces = [(100, 100), (0, 600), (100, 100), (0, 700)]
    ev = segment(_mass(pieces), fps=FPS, end_quiet=3.0)
    assert list(ev["kind"]) == ["flow"] and not ev["censored"].any()


def test_inputs_list_offsets_and_table_agree():
    a = _mass([(100, 100), (0, 100), (50, 50), (0, 700)])
    b = _mass([(60, 300), (0, 700)])
    ev_list = segment([a, b], fps=FPS, flow_id=[3, 9])
    ev_off = segment(np.r_[a, b], offsets=[0, a.size, a.size + b.size], fps=FPS, flow_id=[3, 9])
    table = pd.DataFrame({"flow_id": np.r_[np.full(a.size, 3), np.full(b.size, 9)],
                          "frame": np.r_[np.arange(a.size), np.arange(b.size)], "mass": np.r_[a, b]})
    ev_tab = segment(table.sample(frac=1.0, random_state=1), fps=FPS)
    pd.testing.assert_frame_equal(ev_list, ev_off)
    pd.testing.assert_frame_equal(ev_list, ev_tab)
    assert list(ev_list["flow_id"].unique()) == [3, 9]


def test_many_random_series_conserve_mass_and_validate():
    rng = np.random.default_rng(5)
    series = []
    for _ in range(200):
        pieces = []
        for _ in range(rng.integers(1, 5)):
            pieces.append((float(rng.uniform(20, 150)), int(rng.integers(5, 200))))
            pieces.append((0.0, int(rng.integers(1, 300))))
        pieces.append((float(rng.uniform(20, 150)), int(rng.integers(5, 200))))
        pieces.append((0.0, 650))
        m = _mass(pieces) + rng.normal(0, 0.01, size=sum(n for _, n in pieces) + 1)
        series.append(m)
    ev = segment(series, fps=FPS)
    validate_events(ev)
    assert ev["flow_id"].nunique() == 200 and not ev["censored"].any()
    for i, g in ev.groupby("flow_id"):
        clog_frame = int(round((g["start"].iloc[-1] + g["duration"].iloc[-1]) * FPS))
        assert g["mass"].sum() == pytest.approx(series[i][clog_frame] - series[i][0], abs=1e-9)
        np.testing.assert_allclose(g["start"].to_numpy()[1:],
                                   (g["start"] + g["duration"]).to_numpy()[:-1], atol=1e-12)


def test_summary_statistics_of_a_known_table():
    ev = segment([_mass([(100, 100), (0, 100), (50, 50), (0, 700)]), _mass([(60, 300), (0, 700)])], fps=FPS)
    s = summarize_events(ev)
    assert s["n_flows"] == 2 and s["n_pauses"] == 1
    assert s["p"] == pytest.approx(2 / 3)
    assert s["tau_f"] == pytest.approx((1.02 + 0.53 + 3.02) / 3)
    assert s["mean_clog_time"] == pytest.approx((1.02 + 0.97 + 0.53 + 3.02) / 2)


def test_bad_input_names_the_problem():
    m = _mass([(100, 100), (0, 700)])
    bad = m.copy()
    bad[17] = np.nan
    with pytest.raises(SchemaError, match="flow_id=0: mass at frame 17"):
        segment(bad, fps=FPS)
    with pytest.raises(ParameterError, match="w_zero"):
        segment(m, fps=FPS, w_zero=0.0)
    with pytest.raises(ParameterError, match="end_quiet"):
        segment(m, fps=FPS, min_pause=6.0)
    with pytest.raises(SchemaError, match="frames must be consecutive"):
        segment(pd.DataFrame({"flow_id": [0, 0, 0], "frame": [0, 1, 3], "mass": [0.0, 1.0, 2.0]}))
    with pytest.raises(SchemaError, match="missing column 'mass'"):
        segment(pd.DataFrame({"flow_id": [0]}))
    empty = segment([], fps=FPS)
    assert len(empty) == 0 and "censored" in empty.columns


def test_chunking_and_segment_buffer_overflow_do_not_change_the_result(monkeypatch):
    import hopperflow.events as E

    rng = np.random.default_rng(8)
    series = []
    for _ in range(10):
        pieces = []
        for _ in range(rng.integers(1, 6)):
            pieces += [(float(rng.uniform(30, 150)), int(rng.integers(20, 100))), (0.0, int(rng.integers(20, 200)))]
        pieces += [(80.0, 50), (0.0, 660)]
        series.append(_mass(pieces))
    ref = segment(series, fps=FPS)
    monkeypatch.setattr(E, "_SEG_ROWS", 2)
    monkeypatch.setattr(E, "_SEG_CHUNK", 3)
    pd.testing.assert_frame_equal(segment(series, fps=FPS), ref)
    assert ref.groupby("flow_id").size().max() > 2
