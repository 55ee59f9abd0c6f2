"""The plain numpy Euler-Maruyama reference (``hopperflow.model.reference``): slots refilled at
frame boundaries, the rebuilt series, the step count, censoring, and that refilling leaves the
distribution of the results alone.

Monte Carlo tolerances are 4 combined standard errors; seeds are fixed.
"""
from __future__ import annotations

from collections import defaultdict

import numpy as np
import pandas as pd
import pytest

from hopperflow.errors import ParameterError
from hopperflow.events import segment, validate_events
from hopperflow.segmentation import Segmentation
from hopperflow.summary import summarize_events
from hopperflow.model import reference as R
from hopperflow.model.langevin import demo_params, simulate_reference
from hopperflow.model.reference import _run, _Slots

P = demo_params()
DT = 1e-3  # 8 steps of 9.6e-4 s per frame at 130 fps
N_SUB = 8
KEYS = ("p", "tau_f", "tau_p", "mean_clog_time")


def _slots(params, n, batch, seed=0, t_max=600.0):
    rng = np.random.Generator(np.random.SFC64(seed))
    return _Slots(params, n, rng, dt=DT, fps=130.0, k_max=int(round(t_max * 130.0)), width=batch)


def test_every_flow_has_events_and_none_is_dropped():
    ev, steps = simulate_reference(P, 300, seed=1, dt=DT, batch=32, return_steps=True)
    validate_events(ev)
    assert sorted(ev["flow_id"].unique()) == list(range(300))
    assert not ev["censored"].any()  # every flow clogs well within t_max = 600 s
    assert (ev.groupby("flow_id")["segment"].min() == 0).all()
    assert steps > 300 * N_SUB * 130  # about 2 s per flow


@pytest.mark.parametrize("change", [{"eps": 0.0}, {"r0": 0.0}])
def test_without_the_hidden_mode_there_are_no_pauses(change):
    # eps = 0: a pause has no noise to end it, y = 1 at x <= 0 is absorbing too (and is absorbed,
    # not integrated to t_max); r0 = 0: y stays 0
    ev = simulate_reference(P.replace(**change), 300, seed=2, dt=DT, batch=64)
    assert (ev["kind"] == "flow").all()
    assert ev["flow_id"].nunique() == 300 and not ev["censored"].any()


def test_refilling_slots_does_not_change_the_distribution(monkeypatch):
    # batch 64: every slot runs ~47 flows one after the other; batch 4096 > n: every flow starts
    # at t = 0 and the arrays only shrink (random numbers drawn step by step, as at full width)
    many = summarize_events(simulate_reference(P, 3000, seed=3, dt=DT, batch=64))
    monkeypatch.setattr(R, "_BULK", 0)
    once = summarize_events(simulate_reference(P, 3000, seed=4, dt=DT, batch=4096))
    for key in KEYS:
        se = np.hypot(many[f"{key}_se"], once[f"{key}_se"])
        assert abs(many[key] - once[key]) < 4 * se, (key, many[key], once[key], se)
    # and both near the dt -> 0 values of docs/langevin.md (p 0.606, <T> 2.105 s; EM at dt = 1e-3
    # is ~2% low in <T>), within Monte Carlo error
    for s in (many, once):
        assert abs(s["p"] - 0.606) < 4 * s["p_se"] + 0.01
        assert abs(s["mean_clog_time"] - 2.105) < 4 * s["mean_clog_time_se"] + 0.06


def test_slots_stay_busy_until_the_last_flow_has_started():
    s = _slots(P, 400, 16, seed=5)
    widths, live = [], []
    while not s.done:
        started_all = s.next_id == s.n_flows
        s.frame()
        if not started_all:
            widths.append(s.w)
            live.append(s.n_active)
    assert set(widths[:-1]) == {16} and set(live[:-1]) == {16}  # refilled at every frame boundary
    assert len(s.epoch_k) > 2  # compacted in the end
    assert np.all(np.diff(s.t_k0) >= 0)  # flow ids in the order the flows started


@pytest.mark.parametrize("bulk", [True, False])
def test_rebuilt_series_are_the_masses_recorded_frame_by_frame(bulk, monkeypatch):
    if not bulk:  # random numbers drawn step by step, as at full width
        monkeypatch.setattr(R, "_BULK", 0)
    s = _slots(P, 200, 16, seed=6, t_max=3.0)
    assert s.bulk == bulk
    rec = defaultdict(list)
    record = s._record

    def spy():  # before the refill: traj[p] is the trajectory whose mass m[p] is
        record()
        for p in np.flatnonzero(s.traj >= 0):
            rec[int(s.traj[p])].append(float(s.m[p]))

    s._record = spy
    while not s.done:
        s.frame()
    assert len(s.epoch_k) > 2  # the rebuild goes through compacted epochs
    pad = 7
    mass, offsets = s.series(0, 200, pad)
    assert offsets[-1] == mass.size
    for j in range(200):
        got = mass[offsets[j]:offsets[j + 1]]
        want = np.r_[0.0, rec[j], np.full(pad if s.t_abs[j] else 0, rec[j][-1])]
        np.testing.assert_array_equal(got, want)
        assert len(rec[j]) == s.frames()[j]
        assert s.t_abs[j] or s.frames()[j] == 390  # not absorbed: it reached t_max = 3 s
    assert s.t_abs.any() and not s.t_abs.all()


def test_step_count_is_the_steps_of_live_trajectories():
    # r1 = 1e-9 1/s: y = 1 (start and rates, but for a chance of 1e-9), nothing is absorbed; every
    # flow runs to t_max = 1 s (130 frames) and slots are refilled at t_max: n * N_SUB * 130 steps
    q = P.replace(r1=1e-9)
    ev, steps = simulate_reference(q, 20, seed=7, dt=DT, t_max=1.0, batch=7, return_steps=True)
    assert not _run(q, 20, seed=7, dt=DT, fps=130.0, t_max=1.0, batch=7).t_abs.any()
    assert steps == 20 * N_SUB * 130
    assert ev.groupby("flow_id")["censored"].any().all() and ev["flow_id"].nunique() == 20
    # with absorption: each flow takes N_SUB steps in each recorded frame but its last, where it
    # took 1..N_SUB (the absorbing step included); idle and absorbed slots are not counted
    s = _run(P, 300, seed=8, dt=DT, fps=130.0, t_max=600.0, batch=16)
    frames = int(s.frames().sum())
    n_abs = int(s.t_abs.sum())
    assert n_abs == 300
    assert N_SUB * (frames - n_abs) + n_abs <= s.steps <= N_SUB * frames
    assert s.steps < N_SUB * frames  # some flow is absorbed before the end of its last frame
    _, steps = simulate_reference(P, 300, seed=8, dt=DT, batch=16, return_steps=True)
    assert steps == s.steps


def test_time_limit_censors_and_never_drops():
    n, t_max = 400, 1.0
    ev = simulate_reference(P, n, seed=9, dt=DT, t_max=t_max, batch=50)
    s = _run(P, n, seed=9, dt=DT, fps=130.0, t_max=t_max, batch=50)
    assert ev["flow_id"].nunique() == n
    cens = ev.groupby("flow_id")["censored"].any()
    # t_max < end_quiet: a flow is complete exactly when it was absorbed
    np.testing.assert_array_equal(cens.to_numpy(), ~s.t_abs)
    assert 0 < cens.sum() < n
    last = ev[ev["censored"]]
    ends = last["start"] + last["duration"]
    assert ((ends > t_max - 3 / 130) & (ends <= t_max + 1e-9)).all()


def test_callable_psi_is_the_named_family():
    named = P.replace(psi="exponential", psi_params={"a": 0.4})
    call = P.replace(psi=lambda x: np.exp(0.4 * (x / 90.0 - 1.0)), psi_params={})
    a = simulate_reference(named, 60, seed=10, dt=DT, batch=16)
    b = simulate_reference(call, 60, seed=10, dt=DT, batch=16)
    pd.testing.assert_frame_equal(a, b)
    c = simulate_reference(P, 60, seed=10, dt=DT, batch=16)
    assert not a.equals(c)


def test_results_depend_only_on_seed_and_batch():
    a = simulate_reference(P, 50, seed=11, dt=DT, batch=8)
    b = simulate_reference(P, 50, seed=11, dt=DT, batch=8)
    pd.testing.assert_frame_equal(a, b)
    gen = simulate_reference(P, 50, seed=np.random.Generator(np.random.SFC64(11)), dt=DT, batch=8)
    pd.testing.assert_frame_equal(a, gen)


@pytest.mark.parametrize("bad", [{"batch": 0}, {"dt": 0.0}, {"t_max": -1.0}])
def test_bad_arguments_are_refused(bad):
    kw = dict(seed=0, dt=DT) | bad
    with pytest.raises(ParameterError):
        simulate_reference(P, 5, **kw)


def test_segmenting_in_chunks_is_segmenting_at_once(monkeypatch):
    monkeypatch.setattr(R, "_SEG_TRAJ", 7)
    ev = simulate_reference(P, 30, seed=12, dt=DT, batch=8)
    s = _run(P, 30, seed=12, dt=DT, fps=130.0, t_max=600.0, batch=8)
    mass, offsets = s.series(0, 30, Segmentation(130.0, 4.0, 0.1, 3.0, 5.0).frames_end_quiet + 8)
    pd.testing.assert_frame_equal(ev, segment(mass, offsets=offsets))
