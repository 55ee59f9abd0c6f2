"""Tracks -> events -> statistics against the synthetic truth; CLI; bad input; plots."""
import json

import numpy as np
import pandas as pd
import pytest

from hopperflow.cli import main
from hopperflow.errors import DataFileError, SchemaError
from hopperflow.io.mass import read_mass, validate_mass
from hopperflow.pipeline import (PipelineWarning, analyze_tracks, first_motion, flow_rate_histogram,
                                 flow_statistics, synthetic_recording)

FRAMES = 3  # segment boundaries: five-frame window, +- 2 frames, +1 for the pause definition


@pytest.fixture(scope="module")
def noisy():
    return synthetic_recording(12, seed=31, jitter=0.05, dropout=0.05, relink=0.05, enter_beyond=0.05,
                               backflow=0.01, n_static=4)


def _compare(ev, truth, fps):
    assert ev.groupby("flow_id").size().to_dict() == truth.groupby("flow_id").size().to_dict()
    m = ev.merge(truth, on=["flow_id", "segment"], suffixes=("", "_t"))
    assert (m.kind == m.kind_t).all()
    assert (m.censored == m.censored_t).all()
    assert ((m.start - m.start_t).abs() * fps <= FRAMES + 1e-9).all()
    assert ((m.duration - m.duration_t).abs() * fps <= FRAMES + 1e-9).all()
    # W ~ 45 m_L/s: 3 frames of misplaced boundary are ~1 m_L
    assert ((m.mass - m.mass_t).abs() <= 1.5).all()


def test_events_match_truth(noisy):
    res = analyze_tracks(noisy.tracks, noisy.meta)
    _compare(res.events, noisy.events, noisy.meta.fps)
    assert res.report.skipped == {}
    assert res.report.counters["relinked"] > 0 and res.report.counters["entered_beyond"] > 0
    assert (res.events["outlet_width"] == round(noisy.meta.outlet_width_dl, 4)).all()
    # the start detection finds the first motion exactly on clean data and within 1 frame here
    st = res.mass.groupby("flow_id")["frame"].first()
    assert (np.abs(st - pd.Series(noisy.starts)) <= 1).all()


def test_y_up_and_pixel_scale_give_the_same_events():
    a = synthetic_recording(3, seed=5, n_static=0)
    b = synthetic_recording(3, seed=5, n_static=0, y_up=True, pixel_scale=0.25)
    ea = analyze_tracks(a.tracks, a.meta).events
    eb = analyze_tracks(b.tracks, b.meta).events
    pd.testing.assert_frame_equal(ea, eb, atol=1e-9)


def test_censored_flow():
    rec = synthetic_recording(schedules=[[(0, 60), (120, 400)], [(0, 90)]], cut={0: 250}, seed=4, n_static=0)
    ev = analyze_tracks(rec.tracks, rec.meta).events
    assert rec.events.censored.tolist() == [False, False, True, False]
    _compare(ev, rec.events, rec.meta.fps)


def test_given_starts_and_quiet_flow():
    rec = synthetic_recording(schedules=[[(0, 80)], [(0, 80)]], seed=6, n_static=3)
    tr = rec.tracks.copy()
    # flow 2: nothing ever moves (a failed start)
    still = tr[(tr.flow_id == 0) & (tr.frame < 30)].copy()
    still["flow_id"] = 2
    still["particle"] += 10_000
    tr = pd.concat([tr, still], ignore_index=True)
    with pytest.warns(PipelineWarning, match="flow 2 skipped: .*no motion found"):
        res = analyze_tracks(tr, rec.meta, starts={1: rec.starts[1]})
    assert sorted(res.events.flow_id.unique()) == [0, 1]
    assert res.report.skipped.keys() == {2}
    assert res.mass[res.mass.flow_id == 1]["frame"].iloc[0] == rec.starts[1]


def test_recording_without_flow_id_is_cut_into_flows():
    """Two flows in one recording, separated by 6.9 s of quiet: cut at the first motion after it."""
    rec = synthetic_recording(schedules=[[(0, 100), (200, 300), (1200, 1300)]], seed=3, n_static=3, jitter=0.03)
    tr = rec.tracks.drop(columns="flow_id")
    res = analyze_tracks(tr, rec.meta)
    ev = res.events
    assert ev.groupby("flow_id").size().tolist() == [3, 1]
    d = np.round(ev["duration"].to_numpy() * 130)
    assert np.abs(d - [100, 100, 100, 100]).max() <= 3
    st = res.mass.groupby("flow_id")["frame"].first().to_numpy()
    assert np.abs(st - (rec.starts[0] + np.array([0, 1200]))).max() <= 1
    assert any("holds 2 flows" in n for n in res.report.notes)
    # the same cut from given start frames, and no cut when asked not to
    given = analyze_tracks(tr, rec.meta, starts={0: [rec.starts[0], rec.starts[0] + 1200]}).events
    pd.testing.assert_frame_equal(given, ev, atol=1e-9)
    with pytest.warns(PipelineWarning, match=rf"flow 0: after its clog .*grains flow again from t = .*, frame {rec.starts[0] + 1200}\)"):
        assert analyze_tracks(tr, rec.meta, split=False).events["flow_id"].nunique() == 1


def test_first_motion_after_quiet_period():
    m = np.r_[np.full(40, 3.0), 3.0 + 0.4 * np.arange(1, 60)]
    assert first_motion(m, 130.0) == 39
    assert first_motion(np.zeros(50), 130.0) is None


def test_duplicate_rows_skip_only_their_flow():
    rec = synthetic_recording(schedules=[[(0, 80)], [(0, 80)]], seed=6, n_static=0)
    tr = rec.tracks.reset_index(drop=True)
    k = int(np.flatnonzero(tr.flow_id.to_numpy() == 1)[5])
    tr = pd.concat([tr.iloc[: k + 1], tr.iloc[[k]], tr.iloc[k + 1:]], ignore_index=True)
    with pytest.warns(PipelineWarning, match=rf"flow 1 skipped: tracks: row {k + 1}: column 'particle'.*twice"):
        res = analyze_tracks(tr, rec.meta)
    assert res.events.flow_id.unique().tolist() == [0]


def test_missing_frames_bridged_or_skipped():
    rec = synthetic_recording(schedules=[[(0, 80)], [(0, 80)]], seed=6, n_static=2)
    tr = rec.tracks
    f0 = rec.starts[0] + 30
    f1 = rec.starts[1] + 30
    tr = tr[~tr.frame.isin([f0, f0 + 1]) & ~tr.frame.between(f1, f1 + 20)]
    with pytest.warns(PipelineWarning, match="flow 1 skipped: .*21 consecutive frames are missing"):
        res = analyze_tracks(tr, rec.meta)
    assert res.report.counters["missing_frames"] == 2
    assert res.events.flow_id.unique().tolist() == [0]


def test_all_flows_bad_is_an_error():
    rec = synthetic_recording(schedules=[[(0, 80)]], seed=6, n_static=0)
    tr = rec.tracks.copy()
    tr["diameter"] = 30.0
    with pytest.raises(DataFileError, match="no flow could be analysed.*matches no grain class"), \
            pytest.warns(PipelineWarning):
        analyze_tracks(tr, rec.meta)


def test_chunked_file_equals_in_memory(noisy, tmp_path):
    path = tmp_path / "t.parquet"
    noisy.tracks.to_parquet(path)
    whole = analyze_tracks(path, noisy.meta).events
    by_flow = analyze_tracks(path, noisy.meta, chunk_rows=20_000, by="flow").events
    by_frame = analyze_tracks(path, noisy.meta, chunk_rows=20_000, by="frame").events
    pd.testing.assert_frame_equal(whole, by_flow)
    pd.testing.assert_frame_equal(whole, by_frame)


def test_statistics_per_outlet_size():
    a = analyze_tracks(*(lambda r: (r.tracks, r.meta))(synthetic_recording(3, seed=1, n_static=0))).events
    b = analyze_tracks(*(lambda r: (r.tracks, r.meta))(synthetic_recording(3, seed=2, n_static=0,
                                                                           outlet_width=40.0))).events
    b["flow_id"] += 100
    st = flow_statistics(pd.concat([a, b], ignore_index=True))
    assert [s.outlet_width for s in st] == pytest.approx([33.2 / 8.6, 40.0 / 8.6], abs=1e-4)
    assert [s.n_flows for s in st] == [3, 3]


def test_statistics_recover_four_state_parameters():
    """Many clean synthetic flows drawn from a four-state schedule: the fit recovers (p, tau_F, tau_P)."""
    p, tau_f, tau_p = 0.6, 0.8, 1.2
    rec = synthetic_recording(100, seed=12, p=p, tau_f=tau_f, tau_p=tau_p, n_static=0, tail=5.2, lead_in=0.1)
    ev = analyze_tracks(rec.tracks, rec.meta).events
    st = flow_statistics(ev)[0]
    tst = flow_statistics(rec.events)[0]
    # against the truth of the generated schedule: within 3 standard errors (plus the 3-frame slack)
    for name in ("p", "tau_f", "tau_p"):
        assert abs(getattr(st.fit, name) - getattr(tst.fit, name)) <= 0.02 + 0.25 * st.fit.stderr[name]
    assert abs(st.fit.p - p) < 3 * st.fit.stderr["p"]
    assert st.n_complete == 100
    assert st.share_paused["value"] == pytest.approx((rec.events.groupby("flow_id").size() > 1).mean())
    d = st.as_dict()
    assert set(d["parameters"]) == {"p", "tau_f", "tau_p", "m_f"}
    assert d["comparison"]["clog_time"]["n"] == 100


def test_flow_rate_histogram(noisy):
    res = analyze_tracks(noisy.tracks, noisy.meta)
    h, e = flow_rate_histogram(res.mass, noisy.meta.fps, events=res.events, bins=40)
    assert np.isclose((h * np.diff(e)).sum(), 1.0)
    centre = 0.5 * (e[1:] + e[:-1])
    # the steady rate: 60 grains/s of mean mass (0.487 + 0.740 + 1) / 3
    mode = centre[np.argmax(h[centre > 5]) + np.argmax(centre > 5)]
    assert 30 < mode < 60


def test_mass_table_validation():
    ok = pd.DataFrame({"flow_id": [0, 0], "frame": [3, 4], "t": [0.0, 0.01], "mass": [0.0, 1.0]})
    validate_mass(ok)
    with pytest.raises(SchemaError, match="row 1 .*consecutive"):
        validate_mass(ok.assign(frame=[3, 5]))
    with pytest.raises(SchemaError, match="row 1: column 'mass'"):
        validate_mass(ok.assign(mass=[0.0, np.nan]))


def test_cli_analyze_and_stats(tmp_path, capsys):
    rec = synthetic_recording(4, seed=9, n_static=2, jitter=0.03)
    rec.tracks.to_csv(tmp_path / "t.csv", index=False)
    cx, cy = rec.meta.outlet_center
    rc = main(["analyze", str(tmp_path / "t.csv"), "--outlet-center", str(cx), str(cy), "--outlet-width",
               str(rec.meta.outlet_width), "--out", str(tmp_path / "ev.parquet"), "--mass-out",
               str(tmp_path / "m.parquet"), "--json", "--no-progress"])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["n_flows_analysed"] == 4
    assert read_mass(tmp_path / "m.parquet")["flow_id"].nunique() == 4
    rc = main(["stats", str(tmp_path / "ev.parquet"), "--json", "--mass", str(tmp_path / "m.parquet"),
               "--plots", str(tmp_path / "plots"), "--fp-fit"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["groups"][0]["n_flows"] == 4
    # the steady rate of the synthetic hopper: 60 grains/s of mean mass (0.487 + 0.740 + 1) / 3 m_L
    assert out["fokker_planck"]["x0_mL_per_s"][0] == pytest.approx(60 * (0.4868 + 0.7404 + 1) / 3, rel=0.12)
    assert len(out["plots"]) == 3
    assert all((tmp_path / "plots" / p.split("/")[-1]).exists() for p in out["plots"])
    # bad input: exit 2, one line
    rc = main(["stats", str(tmp_path / "ev.parquet"), "--fp-fit"])
    assert rc == 2 and "needs '--mass" in capsys.readouterr().err
    rc = main(["analyze", str(tmp_path / "t.csv"), "--outlet-center", "9000", "0", "--outlet-width", "30",
               "--out", str(tmp_path / "x.parquet")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: parameter 'outlet_center'") and err.count("\n") == 1
    assert not (tmp_path / "x.parquet").exists()


def test_string_ids_and_trackpy_store_through_the_cli(tmp_path, capsys):
    rec = synthetic_recording(2, seed=13, n_static=2)
    tr = rec.tracks.copy()
    tr["particle"] = "g" + tr["particle"].astype(str)
    ref = analyze_tracks(rec.tracks, rec.meta).events
    pd.testing.assert_frame_equal(analyze_tracks(tr, rec.meta).events, ref)
    # a short (censored) flow written frame by frame as trackpy.PandasHDFStore does (slow to write and
    # read: one table per frame), read back in chunks of frames
    rec = synthetic_recording(schedules=[[(0, 60)]], lead_in=0.1, tail=0.4, seed=13, n_static=2, frame_offset=500)
    ref = analyze_tracks(rec.tracks, rec.meta).events.assign(flow_id=1)
    one = rec.tracks.drop(columns="flow_id")
    path = tmp_path / "tp.h5"
    with pd.HDFStore(path, "w") as st:
        for f, g in one.groupby("frame"):
            st.put(f"Frame_{f}", g, format="table", track_times=False)
    (tmp_path / "starts.csv").write_text(f"flow_id,start_frame\n0,{rec.starts[0]}\n")
    cx, cy = rec.meta.outlet_center
    rc = main(["analyze", str(path), "--outlet-center", str(cx), str(cy), "--outlet-width",
               str(rec.meta.outlet_width), "--out", str(tmp_path / "ev.csv"), "--chunk-rows", "3000", "--by", "frame",
               "--starts", str(tmp_path / "starts.csv"), "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    got = pd.read_csv(tmp_path / "ev.csv")
    want = ref[ref.flow_id == 1]
    np.testing.assert_allclose(got["duration"].to_numpy(), want["duration"].to_numpy())
    np.testing.assert_allclose(got["mass"].to_numpy(), want["mass"].to_numpy(), atol=1e-9)


def test_fig2_and_fig1b(noisy):
    from hopperflow.plots.fig1 import fig1b
    from hopperflow.plots.fig2 import fig2

    res = analyze_tracks(noisy.tracks, noisy.meta)
    assert len(fig2(res.events).axes) == 4
    assert len(fig1b(res.mass, fps=130.0, events=res.events).axes) == 2
