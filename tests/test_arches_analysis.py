"""Arch tables, density maps, feature comparisons, the synthetic generator and the classifiers."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from hopperflow.arches import Outlet, find_arches, synthetic_snapshots
from hopperflow.arches.classify import ClogPredictor, evaluate_classifiers, _auc
from hopperflow.arches.compare import attach_pause_durations, compare_features, contrast_features
from hopperflow.arches.density import ArchDensityMap
from hopperflow.arches.table import ARCH_COLUMNS, read_arch_table, write_arch_table
from hopperflow.errors import ParameterError, SchemaError

D = 3.86 * 8.6
S3 = math.sqrt(3.0)


@pytest.fixture(scope="module")
def labelled():
    snaps, truth = synthetic_snapshots(300, seed=5, pause_fraction=0.4, outlet_center=(120.0, 300.0))
    return find_arches(snaps, Outlet(center=(120.0, 300.0), width=D)), truth


# -- the arch table ---------------------------------------------------------------------------
def sym_frame(event_id, frame, dy=0.0):
    """The symmetric 5-grain arch of test_arches_detect in image coordinates (y down), unit disks."""
    bonds = np.radians([60, 30, -30, -60])
    u = np.concatenate([[-(0.5 + S3 / 2)], -(0.5 + S3 / 2) + np.cumsum(np.cos(bonds))])
    v = np.concatenate([[0.5], 0.5 + np.cumsum(np.sin(bonds))])
    return pd.DataFrame({"event_id": event_id, "frame": frame, "particle": np.arange(5) + 10, "x": u,
                         "y": -(v + dy), "diameter": 1.0})


def test_arch_table_rows_status_and_pass_through():
    ok = sym_frame(0, 4).assign(outcome="clog", flow_id=8, segment=3)
    later = sym_frame(0, 9, dy=30.0).assign(outcome="clog", flow_id=8, segment=3)  # lifted away later
    nan = sym_frame(1, 2).assign(outcome="pause", pause_duration=0.7, flow_id=9, segment=1)
    nan.loc[2, "x"] = np.nan
    snaps = pd.concat([later, ok, nan], ignore_index=True)
    o = Outlet(center=(0.0, 0.0), width=2.5)
    t = find_arches(snaps, o)
    assert list(t.columns[: len(ARCH_COLUMNS)]) == list(ARCH_COLUMNS)
    assert t["event_id"].tolist() == [0, 1] and t["frame"].tolist() == [4, 2]
    assert t["status"].tolist() == ["ok", "nan_position"]
    assert list(t.loc[0, "arch_particles"]) == [10, 11, 12, 13, 14]
    assert t.loc[0, "width"] == pytest.approx(1 + S3) and t.loc[0, "angle_min"] == pytest.approx(120.0)
    assert t.loc[0, "max_angle_particle"] == 11
    assert t.loc[1, "n_grains"] == 0 and np.isnan(t.loc[1, "width"]) and "particle 12" in t.loc[1, "detail"]
    assert t["outcome"].tolist() == ["clog", "pause"]
    assert t.loc[1, "pause_duration"] == 0.7
    assert t["flow_id"].tolist() == [8, 9] and t["segment"].tolist() == [3, 1]
    last = find_arches(snaps, o, frame="last")
    assert last["frame"].tolist() == [9, 2] and last["status"].tolist() == ["no_grains", "nan_position"]
    assert len(find_arches(snaps, o, frame="all")) == 3
    with pytest.raises(ParameterError, match="frame"):
        find_arches(snaps, o, frame="middle")


def test_arch_table_round_trip(tmp_path, labelled):
    table, _ = labelled
    for name in ("a.parquet", "a.csv"):
        write_arch_table(table.head(20), tmp_path / name)
        back = read_arch_table(tmp_path / name)
        assert back["arch_particles"].map(list).tolist() == table.head(20)["arch_particles"].map(list).tolist()
        np.testing.assert_allclose(back["width"], table.head(20)["width"])
    sync = synthetic_snapshots(2, seed=1)[0]
    sync.to_csv(tmp_path / "s.csv", index=False)
    with pytest.raises(SchemaError, match="snapshot table"):
        read_arch_table(tmp_path / "s.csv")


# -- synthetic stops ----------------------------------------------------------------------------
def test_synthetic_generator_is_seeded_and_its_arches_are_found(labelled):
    a, ta = synthetic_snapshots(5, seed=9)
    b, tb = synthetic_snapshots(5, seed=9)
    pd.testing.assert_frame_equal(a, b)
    table, truth = labelled
    assert (table["status"] == "ok").all()
    assert [list(p) for p in table["arch_particles"]] == [list(p) for p in truth["arch_particles"]]
    # the classes differ the known way: pauses wider, more irregular
    con = contrast_features(table).set_index("feature")
    assert con.loc["width", "difference"] < -3 * con.loc["width", "se"]
    assert con.loc["angle_std", "difference"] < -3 * con.loc["angle_std", "se"]
    assert con.loc["angle_min", "difference"] > 3 * con.loc["angle_min", "se"]


# -- density maps -------------------------------------------------------------------------------
def disk_table(rows):
    return pd.DataFrame({"status": "ok", "outcome": [r[0] for r in rows], "outlet_width": 2.0,
                         "arch_u": [[r[1]] for r in rows], "arch_v": [[r[2]] for r in rows],
                         "arch_diameter": [[r[3]] for r in rows]})


def test_density_map_exact_coverage():
    # in units of D = 2: a disk of diameter 1.0 has radius 0.25 D
    t = disk_table([("pause", -1.0, 1.0, 1.0), ("pause", 1.0, 1.0, 1.0), ("clog", 1.0, 1.0, 1.0)])
    m = ArchDensityMap(extent=(-1.0, 1.0, 0.0, 1.0), bins=(400, 200)).compute(t)
    cell = (2.0 / 400) * (1.0 / 200)
    area = math.pi * 0.25 ** 2
    assert m.n_pause == 2 and m.n_clog == 1
    # each pause disk covers half the pause arches: the pause map integrates to the mean area
    assert m.pause.sum() * cell == pytest.approx(area, rel=0.01)
    assert m.clog.sum() * cell == pytest.approx(area, rel=0.01)
    assert set(np.unique(m.pause)) == {0.0, 0.5}
    iu_left, iu_right, iv = 100, 300, 100  # cells at u = -0.5 D, +0.5 D and v = 0.5 D
    assert m.difference[iv, iu_left] == -0.5 and m.difference[iv, iu_right] == 0.5
    assert m.difference_se[iv, iu_right] == pytest.approx(math.sqrt(0.25 / 2))
    # accumulation over two calls equals one call with both
    m2 = ArchDensityMap(extent=(-1.0, 1.0, 0.0, 1.0), bins=(400, 200)).compute(t.iloc[:2])
    m2.compute(t.iloc[2:], reset=False)
    np.testing.assert_array_equal(m2.difference, m.difference)
    # in length units the same disk is centred at u = 1.0
    ml = ArchDensityMap(extent=(-2.0, 2.0, 0.0, 2.0), bins=(400, 200), scale="length").compute(t)
    assert ml.clog.sum() * (4.0 / 400) * (2.0 / 200) == pytest.approx(math.pi * 0.25, rel=0.01)


def test_density_map_guards():
    with pytest.raises(AttributeError, match="compute"):
        ArchDensityMap().pause
    with pytest.raises(ParameterError, match="extent"):
        ArchDensityMap(extent=(1.0, -1.0, 0.0, 1.0))
    with pytest.raises(SchemaError, match="arch_u"):
        ArchDensityMap().compute(pd.DataFrame({"status": [], "outcome": []}))


# -- comparisons --------------------------------------------------------------------------------
def test_compare_features_exact():
    t = pd.DataFrame({"status": ["ok"] * 6 + ["no_arch"], "outcome": ["pause"] * 4 + ["clog"] * 2 + ["clog"],
                      "width": [1.0, 2.0, 3.0, 6.0, 0.5, 1.5, 99.0],
                      "pause_duration": [0.1, 0.2, 1.0, 3.0, np.nan, np.nan, np.nan]})
    c = compare_features(t, features=["width"], pause_bins=[0.0, 0.5, 5.0])
    pause = c[c["group"] == "pause"].iloc[0]
    assert pause["n"] == 4 and pause["mean"] == 3.0
    assert pause["sem"] == pytest.approx(np.std([1, 2, 3, 6], ddof=1) / 2)
    clog = c[c["group"] == "clog"].iloc[0]
    assert clog["n"] == 2 and clog["mean"] == 1.0  # the no_arch row is left out
    bins = c[c["group"] == "pause_bin"]
    assert bins["n"].tolist() == [2, 2] and bins["mean"].tolist() == [1.5, 4.5]
    assert bins["duration_mean"].tolist() == pytest.approx([0.15, 2.0])
    con = contrast_features(t, features=["width"]).iloc[0]
    assert con["difference"] == -2.0
    assert con["se"] == pytest.approx(math.sqrt(np.var([1, 2, 3, 6], ddof=1) / 4 + np.var([0.5, 1.5], ddof=1) / 2))


def test_attach_pause_durations_from_events():
    arches = pd.DataFrame({"event_id": [0, 1], "status": "ok", "outcome": ["pause", "clog"], "flow_id": [4, 4],
                           "segment": [1, 3], "pause_duration": [np.nan, np.nan]})
    events = pd.DataFrame({"flow_id": 4, "segment": [0, 1, 2], "kind": ["flow", "pause", "flow"],
                           "start": [0.0, 1.0, 3.5], "duration": [1.0, 2.5, 0.4], "mass": [10.0, 0.0, 5.0]})
    out = attach_pause_durations(arches, events)
    assert out.loc[0, "pause_duration"] == 2.5 and np.isnan(out.loc[1, "pause_duration"])
    with pytest.raises(SchemaError, match="flow_id"):
        attach_pause_durations(arches.drop(columns=["flow_id"]), events)


# -- classifiers --------------------------------------------------------------------------------
def test_auc_matches_the_pair_count():
    y = np.array([0, 0, 1, 1, 0, 1])
    s = np.array([0.1, 0.4, 0.35, 0.8, 0.4, 0.4])
    pairs = [(1.0 if a > b else 0.5 if a == b else 0.0) for a in s[y == 1] for b in s[y == 0]]
    assert _auc(y, s) == pytest.approx(np.mean(pairs))


def test_classifiers_find_the_known_difference(labelled):
    table, _ = labelled
    rep = evaluate_classifiers(table, n_bootstrap=300, seed=1)
    for name in ("logistic", "svm"):
        r = rep[name]
        assert r.auc > 0.8 and r.auc_ci[0] > 0.7 and r.auc_ci[0] < r.auc < r.auc_ci[1]
        assert len(r.fold_auc) == 5 and len(r.scores) == 300
        # a wider arch and a larger angle spread point to a pause (negative weight towards a clog)
        assert r.weights["width"] < 0 and r.weights["angle_std"] < 0


def test_classifiers_are_at_chance_when_classes_do_not_differ():
    snaps, _ = synthetic_snapshots(300, seed=6, differ=False)
    table = find_arches(snaps, Outlet(center=(0.0, 0.0), width=D))
    rep = evaluate_classifiers(table, n_bootstrap=300, seed=1)
    n1 = int((table["outcome"] == "clog").sum())
    n0 = len(table) - n1
    se0 = math.sqrt((n0 + n1 + 1) / (12 * n0 * n1))  # Mann-Whitney standard error under the null
    for r in rep.values():
        assert abs(r.auc - 0.5) < 3.5 * se0
        assert r.auc_ci[0] < 0.5 + 2 * se0 and r.auc_ci[1] > 0.5 - 2 * se0


def test_early_warning_on_new_stops(labelled):
    table, _ = labelled
    snaps, _ = synthetic_snapshots(200, seed=77, outlet_center=(120.0, 300.0))
    new = find_arches(snaps, Outlet(center=(120.0, 300.0), width=D))
    new.loc[0, "status"] = "no_arch"  # a stop without an arch gets no probability
    model = ClogPredictor().fit(table)
    p = model.predict_proba(new)
    assert np.isnan(p[0]) and np.all((p[1:] > 0) & (p[1:] < 1))
    y = (new["outcome"].iloc[1:] == "clog").to_numpy(int)
    assert _auc(y, p[1:]) > 0.8
    assert model.weights["width"] < 0


def test_classifier_guards(labelled):
    table, _ = labelled
    with pytest.raises(ParameterError, match="n_splits"):
        evaluate_classifiers(table.head(6), n_bootstrap=100)
    with pytest.raises(SchemaError, match="nope"):
        evaluate_classifiers(table, features=["nope"])
    with pytest.raises(ParameterError, match="both pauses and clogs"):
        ClogPredictor().fit(table[table["outcome"] == "clog"])
    with pytest.raises(AttributeError, match="fit"):
        ClogPredictor().weights


def test_empty_and_unlabelled_tables():
    empty = find_arches(synthetic_snapshots(1, seed=1)[0].iloc[0:0], Outlet(center=(0.0, 0.0), width=D))
    assert len(empty) == 0 and list(empty.columns) == list(ARCH_COLUMNS)
    snaps, _ = synthetic_snapshots(6, seed=3)
    table = find_arches(snaps.drop(columns=["outcome", "pause_duration"]), Outlet(center=(0.0, 0.0), width=D))
    assert (table["status"] == "ok").all() and table["outcome"].isna().all()
    m = ArchDensityMap().compute(table)
    assert m.n_pause == 0 and m.n_clog == 0 and np.isnan(m.difference).all()
    c = compare_features(table)
    assert (c["n"] == 0).all() and c["mean"].isna().all()
    with pytest.raises(ParameterError, match="0 pauses and 0 clogs"):
        evaluate_classifiers(table, n_bootstrap=100)


def test_predictor_round_trips_through_json(labelled):
    import json

    table, _ = labelled
    model = ClogPredictor().fit(table)
    direct = model._pipe.predict_proba(table[model.features].to_numpy(float))[:, 1]
    np.testing.assert_allclose(model.predict_proba(table), direct, rtol=1e-12)
    again = ClogPredictor.from_dict(json.loads(json.dumps(model.to_dict())))
    np.testing.assert_allclose(again.predict_proba(table), direct, rtol=1e-12)
    pd.testing.assert_series_equal(again.weights, model.weights)
    with pytest.raises(ParameterError, match="not a ClogPredictor model"):
        ClogPredictor.from_dict({"features": ["width"]})


def test_duration_correlation(labelled):
    from hopperflow.arches import duration_correlation

    table, _ = labelled
    # synthetic pause durations are drawn independently of the arch: no correlation beyond noise
    c = duration_correlation(table).set_index("feature")
    n = int(c["n"].iloc[0])
    assert n > 80 and (c["rho"].abs() < 3.5 / math.sqrt(n - 1)).all()
    # a duration that grows with the width is found
    t = table.copy()
    t["pause_duration"] = np.where(t["outcome"] == "pause", t["width"] - t["width"].min(), np.nan)
    assert duration_correlation(t, features=["width"])["rho"].iloc[0] == pytest.approx(1.0)


def test_paper_comparison_signs_and_verdicts(labelled):
    from hopperflow.arches import PAPER_SIGNS, paper_comparison

    table, _ = labelled
    rows = paper_comparison(table).set_index("measure")
    assert set(rows.index) <= set(PAPER_SIGNS) and {"width", "height", "angle_min", "angle_std"} <= set(rows.index)
    for m, r in rows.iterrows():
        assert r["ci_lo"] <= r["difference"] <= r["ci_hi"]
        if r["ci_lo"] > 0:
            assert r["verdict"] == ("agree" if r["paper_sign"] > 0 else "disagree")
        elif r["ci_hi"] < 0:
            assert r["verdict"] == ("agree" if r["paper_sign"] < 0 else "disagree")
        else:
            assert r["verdict"] == "unresolved"
    # swapping the labels flips every difference and every resolved verdict
    # the synthetic pauses are built wider and more irregular, as the paper's (PAUSE_CLASS)
    assert rows.loc["width", "verdict"] == "agree" and rows.loc["angle_std", "verdict"] == "agree"
    flipped = table.assign(outcome=table["outcome"].map({"pause": "clog", "clog": "pause"}))
    rf = paper_comparison(flipped).set_index("measure")
    assert np.allclose(rf["difference"], -rows["difference"])
    for m in rows.index:
        if rows.loc[m, "verdict"] != "unresolved":
            assert rf.loc[m, "verdict"] != rows.loc[m, "verdict"]
