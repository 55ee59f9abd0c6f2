"""`stats`: the corrected block, the threshold-sensitivity report; `analyze` on a mass series with a quiet lead."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from hopperflow import FourStateModel, Segmentation
from hopperflow.cli import main
from hopperflow.pipeline.synthetic import fourstate_mass_series
from hopperflow.io.events import read_events, write_events
from hopperflow.io.mass import write_mass
from hopperflow.pipeline.analyze import analyze_mass, mass_to_events
from hopperflow.pipeline.stats import flow_statistics, threshold_sensitivity

TRUTH = FourStateModel(0.595, 0.77, 1.26, 69.4)
FPS = 130.0


def _table(mass, offsets, lead=0):
    """Mass series table flow_id, frame, t, mass, optionally with a quiet lead of ``lead`` frames."""
    n = offsets.size - 1
    fid = np.repeat(np.arange(n), np.diff(offsets))
    frame = np.arange(mass.size) - offsets[fid]
    df = pd.DataFrame({"flow_id": fid, "frame": frame + lead, "mass": mass})
    if lead:
        quiet = pd.DataFrame({"flow_id": np.repeat(np.arange(n), lead), "frame": np.tile(np.arange(lead), n),
                              "mass": np.random.default_rng(3).normal(0.0, 0.01, n * lead)})
        df = pd.concat([quiet, df]).sort_values(["flow_id", "frame"], kind="stable").reset_index(drop=True)
    df["t"] = df["frame"] / FPS
    return df[["flow_id", "frame", "t", "mass"]]


@pytest.fixture(scope="module")
def mass_table():
    m, off = fourstate_mass_series(TRUTH, 4000, seed=99)
    return _table(m, off)


def test_flow_statistics_corrected_block(mass_table):
    ev = mass_to_events(mass_table)
    (st,) = flow_statistics(ev, by=None, segmentation="recorded")
    assert st.corrected is not None and st.corrected.segmentation == Segmentation()
    d = st.as_dict()
    assert list(d).index("corrected") == list(d).index("parameters") + 1
    for name in ("p", "tau_f", "tau_p", "m_f"):
        block = d["corrected"][name]
        assert set(block) >= {"estimate", "stderr", "ci"}
        assert abs(block["estimate"] - getattr(TRUTH, name)) < 4 * block["stderr"]
        assert block["ci"][0] < block["estimate"] < block["ci"][1]
    # without a segmentation nothing changes
    (plain,) = flow_statistics(ev, by=None)
    assert plain.corrected is None and "corrected" not in plain.as_dict()


def test_stats_json_has_a_corrected_block_per_group(tmp_path, mass_table, capsys):
    ev = mass_to_events(mass_table)
    ev["outlet_width"] = np.where(ev["flow_id"] % 2 == 0, 3.6, 3.86)
    path = tmp_path / "ev.parquet"
    write_events(ev, path)
    assert main(["stats", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["event_definition"]["kind"] == "segmented" and out["event_definition"]["min_pause"] == 0.1
    assert [g["outlet_width_dl"] for g in out["groups"]] == [3.6, 3.86]
    for g in out["groups"]:
        for name in ("p", "tau_f", "tau_p", "m_f"):
            c = g["corrected"][name]
            assert c["stderr"] > 0 and len(c["ci"]) == 2
            assert abs(c["estimate"] - getattr(TRUTH, name)) < 4 * c["stderr"]
        assert g["parameters"]["p"]["estimate"] > g["corrected"]["p"]["estimate"]
    # a CSV table records no definition: the command's options state it
    csv = tmp_path / "ev.csv"
    ev.to_csv(csv, index=False)
    assert main(["stats", str(csv), "--json", "--min-pause", "0.1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert "min_pause 0.1 s" in out["groups"][0]["corrected"]["detection"]["segmentation"]
    # the text table shows both
    assert main(["stats", str(path)]) == 0
    assert "p corrected" in capsys.readouterr().out


def test_sensitivity_needs_the_mass_series(tmp_path, mass_table, capsys):
    path = tmp_path / "ev.parquet"
    write_events(mass_to_events(mass_table), path)
    assert main(["stats", str(path), "--sensitivity"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--mass" in err
    assert main(["stats", str(path), "--sensitivity-min-pause", "0.1"]) == 2
    assert "--sensitivity" in capsys.readouterr().err
    assert main(["stats", str(path), "--sensitivity", "--mass", str(path), "--sensitivity-min-pause", "a,b"]) == 2


def test_sensitivity_report_cli_and_figure(tmp_path, mass_table, capsys):
    ev = mass_to_events(mass_table)
    evp, mp = tmp_path / "ev.parquet", tmp_path / "mass.parquet"
    write_events(ev, evp)
    write_mass(mass_table, mp)
    plots = tmp_path / "plots"
    assert main(["stats", str(evp), "--mass", str(mp), "--sensitivity", "--json", "--plots", str(plots),
                 "--sensitivity-min-pause", "0.05,0.2", "--sensitivity-min-flow-mass", "1,10"]) == 0
    out = json.loads(capsys.readouterr().out)
    sens = out["sensitivity"]
    rows = pd.DataFrame(sens["rows"])
    assert sorted(rows.loc[rows.threshold == "min_pause", "value"].unique()) == [0.05, 0.1, 0.2]
    assert sorted(rows.loc[rows.threshold == "min_flow_mass", "value"].unique()) == [1.0, 3.0, 10.0]
    assert rows["reference"].sum() == 2 * 4  # the reference setting in each of the two scans
    spread = pd.DataFrame(sens["spread"])
    mp_spread = spread[spread.threshold == "min_pause"].set_index("quantity")
    for q in ("p", "tau_f", "tau_p", "m_f"):
        # segmented estimates move by several SE over 0.05-0.2 s, corrected ones by less than one
        assert mp_spread.loc[q, "segmented_range_se"] > 2.5, q
        assert mp_spread.loc[q, "corrected_range_se"] < 1.0, q
    assert str(plots / "sensitivity_all.png") in out["plots"] and (plots / "sensitivity_all.png").stat().st_size > 0
    assert out["groups"][0]["corrected"]["p"]["estimate"] == pytest.approx(
        rows[(rows.reference) & (rows.quantity == "p")]["corrected"].iloc[0])
    # the text table
    assert main(["stats", str(evp), "--mass", str(mp), "--sensitivity", "--sensitivity-min-pause", "0.2",
                 "--sensitivity-min-flow-mass", "3"]) == 0
    text = capsys.readouterr().out
    assert "threshold sensitivity" in text and "segmented moves" in text and "0.1*" in text


def test_threshold_sensitivity_skips_impossible_settings(mass_table):
    rep = threshold_sensitivity(mass_table, Segmentation(end_quiet=2.0), min_pause=[2.5], min_flow_mass=[3.0])
    assert any("min_pause = 2.5" in n for n in rep.notes)
    assert set(rep.table["value"]) == {0.1, 3.0}
    with pytest.raises(Exception, match="Segmentation"):
        threshold_sensitivity(mass_table, object())


@pytest.mark.filterwarnings("ignore:flow .* skipped")
def test_analyze_mass_series_with_a_quiet_lead(tmp_path, capsys):
    """A 0.3 s quiet lead: the start is found as for tracks; no zero-mass 'flow' and lead 'pause'."""
    m, off = fourstate_mass_series(TRUTH, 300, seed=5)
    plain = mass_to_events(_table(m, off))
    lead = _table(m, off, lead=39)
    # segmented as it is, every flow would begin with a two-frame zero-mass flow and a 0.28 s pause
    raw = mass_to_events(lead)
    first = raw[raw["segment"] == 0]
    assert (first["mass"].abs() < 0.5).mean() > 0.95
    res = analyze_mass(lead)
    ev = res.events
    flows = ev[ev["kind"] == "flow"]
    assert (flows["mass"] > 0.05).all()
    skipped = set(res.report.skipped)  # flows whose only motion is too small to see (first flow < 0.1 m_L)
    assert len(skipped) <= 3
    keep = plain[~plain["flow_id"].isin(skipped)].reset_index(drop=True)
    assert ev["kind"].tolist() == keep["kind"].tolist()
    np.testing.assert_allclose(ev["mass"], keep["mass"], atol=0.1)
    np.testing.assert_allclose(ev["duration"], keep["duration"], atol=1.5 / FPS)
    # an already trimmed series is left as it is (except where the first motion is a sub-grain
    # spurt: frames 0 and 1 have no W of their own, so a re-trim looks past it)
    again = analyze_mass(res.mass).events
    big = ev.loc[(ev["segment"] == 0) & (ev["mass"] >= 3.0), "flow_id"]
    assert big.size > 280
    pd.testing.assert_frame_equal(again[again["flow_id"].isin(big)].reset_index(drop=True),
                                  ev[ev["flow_id"].isin(big)].reset_index(drop=True), check_like=True)
    # the command
    src = tmp_path / "lead.parquet"
    lead.to_parquet(src)
    out = tmp_path / "ev.parquet"
    # flows that never move are skipped: the exit status says so (3)
    assert main(["analyze", str(src), "--out", str(out), "--mass-out", str(tmp_path / "m.parquet"), "--json"]) == \
        (3 if skipped else 0)
    rep = json.loads(capsys.readouterr().out)
    assert rep["input"] == "mass series" and rep["n_flows_analysed"] == 300 - len(skipped)
    got = read_events(out)
    assert (got.loc[got["kind"] == "flow", "mass"] > 0.05).all()
    assert got["kind"].tolist() == keep["kind"].tolist()
