"""Tests of the theory commands: hopperflow qsd, predict, calibrate."""
from __future__ import annotations

import json

import pytest

from hopperflow.cli import main
from hopperflow.model.first_passage import first_passage
from hopperflow.model.fokker_planck import quasi_stationary
from hopperflow.model.params import LangevinParams
from hopperflow.model.presets import load_preset


def _json(capsys, argv):
    code = main(argv)
    out = capsys.readouterr()
    assert code == 0, out.err
    return json.loads(out.out)


def test_qsd_json(capsys, tmp_path):
    out = _json(capsys, ["qsd", "--preset", "paper-D3.86", "--n", "1000", "--json", "--density", str(tmp_path / "d.csv")])
    par = load_preset("paper-D3.86")
    assert out["eigenvalue"] < 0
    assert out["eigenvalue"] == pytest.approx(quasi_stationary(par, n=1000).eigenvalue, rel=1e-9)
    assert out["mean_clog_time"] == pytest.approx(first_passage(par, n=1000).mean_clog_time, rel=1e-9)
    import pandas as pd

    df = pd.read_csv(tmp_path / "d.csv")
    assert list(df.columns) == ["x", "p0", "p1", "p"]


def test_predict_json_keys_and_values(capsys, tmp_path):
    par = LangevinParams(x0=90.0, tau0=0.027, delta=22000.0, eps=300.0, r0=1.0, r1=3.0)
    path = par.to_toml(tmp_path / "p.toml")
    out = _json(capsys, ["predict", "--params", str(path), "--json", "--n", "800", "--definition", "thresholds"])
    assert {"p", "tau_f", "tau_p", "m_f", "mean_clog_time"} <= set(out)
    assert out["event_definition"]["kind"] == "thresholds"
    fp = first_passage(par, n=800)
    for k in ("p", "tau_f", "tau_p", "m_f", "mean_clog_time"):
        assert out[k] == pytest.approx(getattr(fp, k), rel=1e-12)
    table = main(["predict", "--preset", "paper-D3.86", "--n", "500", "--definition", "thresholds"])
    assert table == 0 and "tau_f" in capsys.readouterr().out


def test_calibrate_writes_params_usable_by_predict(capsys, tmp_path):
    out_path = tmp_path / "cal.toml"
    res = _json(capsys, ["calibrate", "--p", "0.6", "--tau-f", "0.8", "--tau-p", "1.2", "--m-f", "70",
                         "--outlet", "3.86", "--n-trajectories", "20000", "--n", "500", "--out", str(out_path), "--json",
                         "--definition", "thresholds"])
    assert res["delta_tilde"] == pytest.approx(1 / (0.89 * 3.86**2), rel=1e-9)
    assert set(res["std"]) == {"x0", "tau0", "delta", "eps", "r0", "r1"}
    pred = _json(capsys, ["predict", "--params", str(out_path), "--json", "--n", "1000", "--definition", "thresholds"])
    for k, v in {"p": 0.6, "tau_f": 0.8, "tau_p": 1.2, "m_f": 70.0}.items():
        assert pred[k] == pytest.approx(v, rel=0.01)


def test_cli_bad_input_exits_2(capsys, tmp_path):
    assert main(["qsd", "--preset", "nope"]) == 2
    assert "unknown preset" in capsys.readouterr().err
    assert main(["predict"]) == 2
    assert main(["calibrate", "--p", "1.2", "--tau-f", "0.8", "--tau-p", "1.2", "--m-f", "70", "--delta-tilde", "0.07",
                 "--out", str(tmp_path / "x.toml")]) == 2
    assert "'p'" in capsys.readouterr().err
    bad = tmp_path / "h.csv"
    bad.write_text("a,b\n1,2\n")
    assert main(["calibrate", "--p", "0.6", "--tau-f", "0.8", "--tau-p", "1.2", "--m-f", "70", "--delta-tilde", "0.07",
                 "--histogram", str(bad), "--out", str(tmp_path / "x.toml")]) == 2
    assert "lo, hi, count" in capsys.readouterr().err
    assert not (tmp_path / "x.toml").exists()
    no_qsd = LangevinParams(x0=90.0, tau0=0.027, delta=22000.0, eps=300.0, r0=0.0, r1=0.0)
    path = no_qsd.to_toml(tmp_path / "n.toml")
    assert main(["qsd", "--params", str(path), "--json"]) == 2
    assert "no quasi-stationary state" in capsys.readouterr().err
