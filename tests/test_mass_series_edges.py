"""Any mass series, honestly: nothing dropped without a word, thresholds that fit the data.

The series are built from whole grains (1 m_L steps) with known counts per flow, so the true
masses are the grain counts.
"""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

import hopperflow as hf
from hopperflow.cli import main
from hopperflow.pipeline.scale import auto_thresholds, flow_scale, threshold_warnings

FPS = 130.0


def _series(counts, *, rate, gap_s=6.0, seed=1, lead=40, regular=False):
    """One continuous recording: avalanches of ``counts`` grains at ``rate`` grains/s (exponential
    gaps of at least a frame, or equal ones with ``regular``), each followed by ``gap_s`` s
    without a grain."""
    rng = np.random.default_rng(seed)
    inc = [np.zeros(lead)]
    for n in counts:
        for _ in range(n):
            gap = FPS / rate if regular else rng.exponential(1.0 / rate) * FPS
            inc.append(np.zeros(max(1, int(round(gap)))))
            inc.append(np.ones(1))
        inc.append(np.zeros(int(gap_s * FPS)))
    m = np.r_[0.0, np.cumsum(np.concatenate(inc))]
    return pd.DataFrame({"flow_id": 0, "frame": np.arange(m.size), "t": np.arange(m.size) / FPS, "mass": m})


def _run(capsys, argv):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_motion_after_the_clog_is_named_and_exits_3(tmp_path, capsys):
    # three dense avalanches (a grain every 3 frames), 6 s apart: the default thresholds see them
    path = tmp_path / "mass.parquet"
    _series([30, 120, 15], rate=FPS / 3, regular=True).to_parquet(path)
    code, _, err = _run(capsys, ["analyze", str(path), "--out", str(tmp_path / "ev.parquet")])
    assert code == 3
    line = [ln for ln in err.splitlines() if "after its clog" in ln]
    assert len(line) == 1
    assert "flow 0" in line[0] and "--split" in line[0]
    # the part left out: 135 of the 165 grains, and the time after the clog
    assert "passes 135 m_L more" in line[0]
    ev = pd.read_parquet(tmp_path / "ev.parquet")
    assert ev["mass"].sum() == pytest.approx(30.0)
    # --strict makes it an error, one line
    code, _, err = _run(capsys, ["analyze", str(path), "--out", str(tmp_path / "ev2.parquet"), "--strict"])
    assert code == 2 and err.count("\n") == 1 and "after its clog" in err and "Traceback" not in err
    assert not (tmp_path / "ev2.parquet").exists()
    # with --split: three flows with their true masses, exit 0
    code, _, err = _run(capsys, ["analyze", str(path), "--out", str(tmp_path / "ev3.parquet"), "--split"])
    assert code == 0, err
    ev = pd.read_parquet(tmp_path / "ev3.parquet")
    assert ev.groupby("flow_id")["mass"].sum().round(9).tolist() == [30.0, 120.0, 15.0]
    assert not ev["censored"].any()


def test_library_reports_the_truncated_flow():
    from hopperflow.pipeline.analyze import analyze_mass

    mass = _series([30, 120], rate=FPS / 3, regular=True)
    with pytest.warns(hf.pipeline.report.PipelineWarning, match="after its clog"):
        res = analyze_mass(mass)
    assert list(res.report.truncated) == [0]
    assert res.report.as_dict()["n_flows_truncated"] == 1
    with pytest.raises(hf.DataFileError, match="after its clog"):
        analyze_mass(mass, strict=True)


def test_a_slow_trickle_needs_thresholds_that_fit_it(tmp_path, capsys):
    # about 6 grains/s, one grain per spike, three avalanches: 13, 51 and 4 grains
    path = tmp_path / "trickle.parquet"
    mass = _series([13, 51, 4], rate=6.0, seed=2)
    mass.to_parquet(path)
    sc = flow_scale(mass, FPS)
    assert sc.grain_mass_measured and sc.grain_mass == pytest.approx(1.0)
    assert 4.0 < sc.rate < 8.0  # m_L/s; a grain is 1 m_L, so grains/s too
    # the default thresholds: a warning that names the options
    code, _, err = _run(capsys, ["analyze", str(path), "--out", str(tmp_path / "ev.parquet"), "--split"])
    assert "--w-zero" in err and "--min-flow-mass" in err and "steady rate" in err
    ev = pd.read_parquet(tmp_path / "ev.parquet")
    assert ev.groupby("flow_id")["mass"].sum().round(9).tolist() != [13.0, 51.0, 4.0]
    # automatic thresholds: the true masses, and the resolved numbers in the table's definition
    out = tmp_path / "auto.parquet"
    code, stdout, err = _run(capsys, ["analyze", str(path), "--out", str(out), "--split", "--w-zero", "auto",
                                      "--min-flow-mass", "auto", "--json"])
    assert code == 0, err
    assert "--w-zero" not in err  # the thresholds now fit: no warning
    ev = pd.read_parquet(out)
    assert ev.groupby("flow_id")["mass"].sum().round(9).tolist() == [13.0, 51.0, 4.0]
    rep = json.loads(stdout)
    want = auto_thresholds(sc)
    assert rep["event_definition"]["w_zero"] == want["w_zero"] == round(0.1 * sc.rate, 4)
    assert rep["event_definition"]["min_flow_mass"] == want["min_flow_mass"] == 0.5
    d = hf.events.event_definition(ev)
    assert (d.w_zero, d.min_flow_mass) == (want["w_zero"], want["min_flow_mass"])
    # stats sees the numbers, not the word
    code, stdout, _ = _run(capsys, ["stats", str(out), "--json"])
    assert code == 0 and json.loads(stdout)["event_definition"]["w_zero"] == want["w_zero"]
    # 'auto' belongs to analyze only: other commands take numbers
    code, _, err = _run(capsys, ["stats", str(out), "--w-zero", "auto"])
    assert code == 2 and "auto" in err


def test_laboratory_rates_raise_no_warning():
    s = hf.dem.load_dem_sample()
    sc = flow_scale(s["mass"], FPS)
    assert 30.0 < sc.rate < 60.0 and not sc.grain_mass_measured
    assert threshold_warnings(sc, hf.Segmentation(), s["mass"]) == []


def test_outlet_width_of_a_mass_series_reaches_stats(tmp_path, capsys):
    path = tmp_path / "mass.parquet"
    _series([40], rate=FPS / 3, regular=True).to_parquet(path)
    ev = tmp_path / "ev.parquet"
    code, _, err = _run(capsys, ["analyze", str(path), "--out", str(ev), "--outlet-width", "3.6"])
    assert code == 0, err
    assert pd.read_parquet(ev)["outlet_width"].unique().tolist() == [3.6]
    code, stdout, _ = _run(capsys, ["stats", str(ev), "--json"])
    assert code == 0 and json.loads(stdout)["groups"][0]["outlet_width_dl"] == 3.6
