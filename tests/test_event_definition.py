"""One event definition everywhere: the Segmentation value, its records in files, the commands'
options, the closed chain analyze -> stats -> calibrate -> simulate -> stats."""
from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

import hopperflow as hf
from hopperflow.cli import cli, main
from hopperflow.segmentation import METADATA_KEY, check_same_definition, event_definition_from_dict


def _json(capsys, argv):
    code = main(argv)
    out = capsys.readouterr()
    assert code == 0, out.err
    return json.loads(out.out)


def test_segmentation_validates_and_round_trips():
    seg = hf.Segmentation(fps=100.0, min_pause=0.2, min_flow_mass=1.5)
    assert seg.frames_min_pause == 20 and seg.frames_end_quiet == 500
    assert event_definition_from_dict(seg.as_dict()) == seg
    assert event_definition_from_dict(json.dumps(seg.as_dict())) == seg
    thr = hf.Thresholds(x_restart=9.0, end_quiet=math.inf)
    assert event_definition_from_dict(thr.as_dict()) == thr
    for bad in (dict(fps=0), dict(w_zero=-1), dict(min_pause=-0.1), dict(min_flow_mass=float("nan")),
                dict(min_pause=1.0, end_quiet=1.0)):
        with pytest.raises(hf.ParameterError):
            hf.Segmentation(**bad)
    with pytest.raises(hf.ParameterError, match="unknown event-definition key"):
        hf.Segmentation.from_dict({"kind": "segmented", "min_pasue": 0.1})
    with pytest.raises(hf.ParameterError, match="different event definitions"):
        check_same_definition({"a": seg, "b": hf.Segmentation()})


def test_segment_and_simulate_record_the_definition_in_parquet(tmp_path):
    seg = hf.Segmentation(min_pause=0.15)
    res = hf.simulate(hf.model.langevin.demo_params(), 50, seed=1, segmentation=seg)
    assert hf.event_definition(res.events) == seg
    assert res.settings["event_definition"] == seg.as_dict()
    path = hf.write_events(res.events, tmp_path / "ev.parquet")
    raw = pq.read_schema(path).metadata[METADATA_KEY.encode()]
    assert json.loads(raw) == seg.as_dict()
    assert hf.event_definition(hf.read_events(path)) == seg
    # the single options and the value are one definition
    other = hf.simulate(hf.model.langevin.demo_params(), 50, seed=1, min_pause=0.15)
    pd.testing.assert_frame_equal(other.events, res.events)
    with pytest.raises(hf.ParameterError, match="conflict"):
        hf.simulate(hf.model.langevin.demo_params(), 5, seed=1, segmentation=seg, min_pause=0.3)


def test_every_command_names_the_segmentation_options_alike():
    names = {"--fps", "--w-zero", "--min-pause", "--min-flow-mass", "--end-quiet", "--quiet-mass"}
    for cmd in ("simulate", "analyze", "stats", "predict", "calibrate", "reproduce"):
        opts = {o for p in cli.commands[cmd].params for o in getattr(p, "opts", [])}
        assert names <= opts, (cmd, names - opts)
    for cmd in ("simulate", "predict", "calibrate"):
        opts = {o for p in cli.commands[cmd].params for o in getattr(p, "opts", [])}
        assert {"--definition", "--x-stop", "--x-restart"} <= opts


def test_stats_refuses_tables_of_different_definitions(capsys, tmp_path):
    p = hf.model.langevin.demo_params()
    a = hf.write_events(hf.simulate(p, 100, seed=1).events, tmp_path / "a.parquet")
    b = hf.write_events(hf.simulate(p, 100, seed=2, min_pause=0.3).events, tmp_path / "b.parquet")
    assert main(["stats", str(a), str(b)]) == 2
    err = capsys.readouterr().err
    assert "different event definitions" in err and err.count("\n") == 1
    assert main(["stats", str(a), "--min-pause", "0.2"]) == 2
    assert "different event definitions" in capsys.readouterr().err
    c = hf.write_events(hf.simulate(p, 100, seed=3).events, tmp_path / "c.parquet")
    out = _json(capsys, ["stats", str(a), str(c), "--json"])
    assert out["groups"][0]["n_flows"] == 200
    assert out["event_definition"]["min_pause"] == 0.1


def test_unreachable_target_names_the_statistic(tmp_path):
    from hopperflow.fit.simulation import calibrate_segmented

    # every segmented pause lasts at least min_pause
    with pytest.raises(hf.ParameterError, match=r"cannot reach tau_p = 0.05 s .* nearest reachable value .* 0.1 s"):
        calibrate_segmented(0.6, 0.8, 0.05, 70.0, delta_tilde=0.075, n_flows=2000, validation_flows=2000)
    # a clog share the hidden mode cannot give at this switching speed and noise: the iteration
    # stalls, and the message names the statistic left furthest off and its nearest value
    with pytest.raises(hf.ParameterError, match=r"cannot reach \w+ = .* nearest reachable value is"):
        calibrate_segmented(0.6, 0.8, 1.2, 70.0, delta_tilde=0.075, switching=0.05, n_flows=1500,
                            validation_flows=1500, max_iter=3)


def test_label_stops_by_the_segmentation():
    from hopperflow.dem.labels import label_stops

    fps = 130.0
    # flow 1 s at 60 m_L/s, a 0.5 s pause, flow 0.5 s, a 0.05 s gap (not a pause), flow 0.5 s, clog
    w = np.r_[np.full(130, 60.0), np.zeros(65), np.full(65, 60.0), np.zeros(6), np.full(65, 60.0), np.zeros(660)]
    m = np.r_[0.0, np.cumsum(w)[:-1] / fps]
    mass = pd.DataFrame({"flow_id": 0, "frame": np.arange(m.size), "mass": m})
    snaps = pd.DataFrame({"event_id": [0, 1, 2], "flow_id": 0, "frame": [132, 262, 333], "particle": 0,
                          "outcome": ["pause", "pause", "clog"], "duration": [0.5, 0.05, np.nan]})
    lab = label_stops(snaps, mass, hf.Segmentation())
    assert lab["event_id"].tolist() == [0, 2]
    assert lab["outcome"].tolist() == ["pause", "clog"]
    assert lab["duration"].iloc[0] == pytest.approx(0.5, abs=0.05)
    assert lab["engine_outcome"].tolist() == ["pause", "clog"]
    assert hf.event_definition(lab) == hf.Segmentation()


@pytest.mark.slow
def test_closed_chain_analyze_stats_calibrate_simulate_stats(capsys, tmp_path):
    """Synthetic laboratory data from known parameters: the chain closes on its own statistics."""
    truth = hf.model.langevin.demo_params()
    series = tmp_path / "lab.h5"
    hf.simulate(truth, 12_000, seed=2024, series=series)
    with hf.open_series(series) as sf:
        parts = []
        for ids, off, m, _, _ in sf.iter_chunks():
            n = np.diff(off)
            frame = np.arange(m.size) - np.repeat(off[:-1], n)
            parts.append(pd.DataFrame({"flow_id": np.repeat(ids, n), "frame": frame, "t": frame / sf.fps,
                                       "mass": np.asarray(m, float)}))
    mass = pd.concat(parts, ignore_index=True)
    mass_path = tmp_path / "mass.parquet"
    mass.to_parquet(mass_path)
    ev_path = tmp_path / "events.parquet"
    assert main(["analyze", str(mass_path), "--out", str(ev_path)]) == 0
    capsys.readouterr()
    measured = _json(capsys, ["stats", str(ev_path), "--json"])
    (tmp_path / "stats.json").write_text(json.dumps(measured))
    # the truth's structure (Psi = 1, its switching speed): the chain closes on the statistics alone
    switching = (truth.r0 + truth.r1) * measured["groups"][0]["parameters"]["tau_f"]["estimate"]
    cal = _json(capsys, ["calibrate", "--from-stats", str(tmp_path / "stats.json"), "--delta-tilde",
                         str(truth.delta_tilde), "--backstop", "0", "--switching", f"{switching:.4f}",
                         "--flows", "10000", "--validation-flows", "20000",
                         "--out", str(tmp_path / "cal.toml"), "--json"])
    assert cal["event_definition"]["kind"] == "segmented"
    assert main(["simulate", "--params", str(tmp_path / "cal.toml"), "--flows", "20000", "--seed", "99",
                 "--out", str(tmp_path / "sim.parquet")]) == 0
    capsys.readouterr()
    again = _json(capsys, ["stats", str(tmp_path / "sim.parquet"), "--json"])
    g0, g1 = measured["groups"][0]["parameters"], again["groups"][0]["parameters"]
    for k in ("p", "tau_f", "tau_p", "m_f"):
        se = math.hypot(g0[k]["stderr"], g1[k]["stderr"])
        # the calibration's own Monte Carlo error (10,000 flows per iteration) adds about one more se
        assert abs(g1[k]["estimate"] - g0[k]["estimate"]) < 4 * se, (k, g0[k], g1[k])


def test_shipped_dem_sample_relabelled_by_the_segmentation():
    from hopperflow.dem.labels import label_stops
    from hopperflow.dem.sample import load_dem_sample

    s = load_dem_sample()
    lab = label_stops(s["snapshots"], s["mass"]).groupby("event_id").first()
    engine = s["snapshots"].groupby("event_id").first()["outcome"]
    # a stop the engine calls a clog (no exit for 5 s) is the segmentation's clog too
    clogs = engine[engine == "clog"].index
    assert (lab.reindex(clogs)["outcome"].dropna() == "clog").all()
    assert lab.reindex(clogs)["outcome"].notna().mean() > 0.95
    # the rest moves only where the rules differ (restarts under min_flow_mass, gaps under min_pause)
    changed = (lab["outcome"] != lab["engine_outcome"]).mean()
    assert changed < 0.1
    pauses = lab[lab["outcome"] == "pause"]
    assert (pauses["duration"] >= 0.1 - 1e-9).all()
